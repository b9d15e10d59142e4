#!/usr/bin/env python3
"""A network exported by `sweep checkpoint export`, loaded into spconv's MinkUNet (the one
bench/sparse_compare.py times), reproduces the Rust logits on one scan.

  sweep checkpoint export RUN --run-dir DIR --out model.safetensors
  cargo build --workspace --examples
  target/debug/examples/export_logits model.safetensors bench/out/logits
  bench/.venv/bin/python bench/spconv_logits.py model.safetensors bench/out/logits

The SafeTensors file is read with `safetensors.numpy` and mapped by name onto spconv 2.x
modules: a convolution's `[K, C_in, C_out]` (offsets lexicographic in dx, dy, dz) becomes
spconv's `[C_out, k, k, k, C_in]`; 1x1x1 convolutions become `nn.Linear` weights (`W[0]^T`);
batch norm takes gamma, beta and the running statistics (evaluation mode, eps 1e-5). The voxel
coordinates are shifted by a multiple of 16 to be non-negative, which keeps every stride-2
parent (floor division) the same. Exits 1 unless the largest absolute difference of the logits
is at most --tol (1e-4).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import load_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sparse_compare import build_minkunet, make_spconv  # noqa: E402

ARCH = {"minkunet14": "MinkUNet14", "minkunet18": "MinkUNet18", "minkunet34": "MinkUNet34"}


def conv_weight(w):
    """[K, C_in, C_out] -> spconv [C_out, k, k, k, C_in]."""
    k = round(w.shape[0] ** (1 / 3))
    assert k**3 == w.shape[0], w.shape
    return torch.from_numpy(w).reshape(k, k, k, w.shape[1], w.shape[2]).permute(4, 0, 1, 2, 3).contiguous()


def load(net, tensors):
    """Copies every tensor into `net`; returns the names used (all of them, or it raises)."""
    used = set()

    def take(name):
        used.add(name)
        return tensors[name]

    def bn(module, prefix):
        module.weight.data = torch.from_numpy(take(f"{prefix}.gamma"))
        module.bias.data = torch.from_numpy(take(f"{prefix}.beta"))
        module.running_mean.data = torch.from_numpy(take(f"{prefix}.running_mean"))
        module.running_var.data = torch.from_numpy(take(f"{prefix}.running_var"))

    def conv(module, name):
        w = conv_weight(take(name))
        assert tuple(module.weight.shape) == tuple(w.shape), (name, module.weight.shape, w.shape)
        module.weight.data = w

    def blocks(stage, prefix):
        for b, block in enumerate(stage):
            p = f"{prefix}.blocks.{b}"
            conv(block.a, f"{p}.a.conv.weight")
            bn(block.bn_a, f"{p}.a.bn")
            conv(block.b, f"{p}.b.conv.weight")
            bn(block.bn_b, f"{p}.b.bn")
            if block.proj is not None:
                block.proj[0].weight.data = torch.from_numpy(take(f"{p}.proj.conv.weight")[0].T.copy())
                bn(block.proj[1], f"{p}.proj.bn")

    conv(net.stem, "stem.conv.weight")
    bn(net.stem_bn, "stem.bn")
    for l in range(4):
        conv(net.down[l], f"down.{l}.conv.weight")
        bn(net.down_bn[l], f"down.{l}.bn")
        blocks(net.enc[l], f"encoder.{l}")
        conv(net.up[l], f"up.{l}.conv.weight")
        bn(net.up_bn[l], f"up.{l}.bn")
        blocks(net.dec[l], f"decoder.{l}")
    net.head.weight.data = torch.from_numpy(take("head.weight")[0].T.copy())
    net.head.bias.data = torch.from_numpy(take("head.bias"))
    unused = sorted(set(tensors) - used)
    if unused:
        raise SystemExit(f"spconv_logits: tensors the spconv network has no place for: {unused[:5]}")
    return used


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("logits_dir")
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args()
    torch.set_num_threads(1)  # spconv's CPU path at 2 threads has given wrong results here
    with safe_open(args.model, framework="np") as f:
        spec = json.loads(f.metadata()["dglss.run_spec"])
    tensors = load_file(args.model)
    sp, why = make_spconv()
    if sp is None:
        raise SystemExit(f"spconv_logits: {why}")
    spconv, algo = sp
    model = spec["model"]
    net = build_minkunet(spconv, algo, ARCH[model["arch"]], model["width"])
    used = load(net, tensors)
    net.eval()
    d = Path(args.logits_dir)
    coords = np.fromfile(d / "coords.i32", "<i4").reshape(-1, 4).copy()
    want = np.fromfile(d / "logits.f32", "<f4").reshape(len(coords), -1)
    low = (coords[:, 1:].min(axis=0) // 16) * 16
    coords[:, 1:] -= low
    shape = [int(-(-(m + 1) // 16) * 16) for m in coords[:, 1:].max(axis=0)]
    x = spconv.SparseConvTensor(torch.ones(len(coords), 1), torch.from_numpy(coords), shape, 1)
    with torch.no_grad():
        got = net(x).numpy()
    diff = np.abs(got - want)
    worst = float(diff.max())
    agree = float((got.argmax(1) == want.argmax(1)).mean())
    print(f"spconv_logits: {len(used)} tensors of {args.model} loaded into spconv's {ARCH[model['arch']]} "
          f"width {model['width']}; {len(coords):,} voxels; logits max |diff| {worst:.2e} "
          f"(max |logit| {float(np.abs(want).max()):.2f}), argmax agrees on {100 * agree:.3f} % of voxels")
    if not worst <= args.tol:
        raise SystemExit(f"spconv_logits: FAIL: max |diff| {worst:.2e} > {args.tol:.0e}")


if __name__ == "__main__":
    main()
