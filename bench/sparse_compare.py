#!/usr/bin/env python3
"""Sparse convolution and the MinkUNet training step: the Rust `trainer` crate against PyTorch and
spconv 2.x on this CPU, on the same voxels.

Work compared:
  * conv: one 3^3 submanifold layer on 20,000 voxels of a synthetic KITTI scan (186,976 pairs),
    32->32 and 64->64 channels, forward and forward + backward (loss sum(y * r), dense random r);
  * step: one MinkUNet training step (forward, cross-entropy over labelled voxels, backward, SGD
    with momentum 0.9 and weight decay 1e-4) on the whole scan at 0.2 m (30,539 voxels), at the
    `small` size (MinkUNet18, width 0.5) and the `paper` size (MinkUNet34, width 1.0).

Implementations:
  * rust      : `trainer/examples/bench_step.rs`, run by this script once per thread count
                (RAYON_NUM_THREADS); fused = the model's conv op with its hand-written backward,
                composed = burn tensor ops differentiated by burn;
  * torch     : plain PyTorch gather-GEMM-scatter (index_select, per-offset mm, index_add_) over a
                kernel map built here with torch.searchsorted; backward by autograd;
  * torch-fn  : the same forward as a torch.autograd.Function with the hand-written backward the
                Rust fused op uses (one dX accumulator, dW_k = x[in_k]^T g[out_k]);
  * spconv    : spconv 2.3.8 SubMConv3d (CPU, ConvAlgo.Native: its own gather / torch.mm /
                scatter_add); for the step a MinkUNet of the same layer list from SubMConv3d,
                SparseConv3d, SparseInverseConv3d, BatchNorm1d, ReLU (1x1x1 convs as nn.Linear).

Kernel maps are built outside the timed work everywhere: Rust builds them on its loader thread,
and spconv reuses the submanifold maps of a first forward (its stride-2 maps cannot be reused:
spconv rebuilds them in every step; their cost is measured and printed apart).

Checks before timing: every forward equals Rust's output on the Rust bench's inputs (same
coordinates, features and weights), and the backward of torch-fn and spconv equals autograd's;
the spconv network has the Rust network's parameter count.

spconv 2.3.8's CPU backward asks torch.cuda for a stream it then does not use: with no CUDA driver
that raises, so the script replaces `spconv.pytorch.ops.get_current_stream` by a function
returning 0 (the CPU stream). spconv is run at 1 thread unless --spconv-threads says otherwise
(at 2 threads its CPU path has given wrong results on this machine; the check reports it).

Usage:
  cargo build --release -p trainer --example bench_step
  bench/.venv/bin/python bench/sparse_compare.py [--threads 1 2] [--repeat 10]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

# BENCH_CLOCK=cpu: time the process's CPU time (all threads) instead of wall time, here and in
# the Rust binary (which reads the same variable), for runs on a shared, overloaded box.
CLOCK = os.environ.get("BENCH_CLOCK", "wall")
clock = time.process_time if CLOCK == "cpu" else time.perf_counter

# OpenMP spin-waiting makes 2-thread torch slower than 1 thread on a busy 2-core box (see
# voxel_compare.py's results); must be set before torch starts OpenMP.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch import nn  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from voxel_compare import pack, torch_submanifold  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
RUST_BIN = ROOT / "target" / "release" / "examples" / "bench_step"
CHANNELS = [32, 64]
SHAPE = [512, 512, 32]  # the 500 x 500 x 30 grid padded to a multiple of 16 (stride 16)
LR = 0.01
NUM_CLASSES = 10
SIZES = {"small": ("MinkUNet18", 0.5), "paper": ("MinkUNet34", 1.0)}
LAYERS = {"MinkUNet14": [1] * 8, "MinkUNet18": [2] * 8, "MinkUNet34": [2, 3, 4, 6, 2, 2, 2, 2]}
PLANES = [32, 64, 128, 256, 256, 128, 96, 96]


def read(name, dtype, cols=None):
    a = np.fromfile(OUT / name, dtype=dtype)
    return a.reshape(-1, cols) if cols else a


def timed(fn, repeat):
    """Wall times of `repeat` runs after one warm-up."""
    fn()
    times = []
    for _ in range(repeat):
        t = clock()
        fn()
        times.append(clock() - t)
    return times


def rel_err(got, want):
    got, want = torch.as_tensor(got).double(), torch.as_tensor(want).double()
    return float((got - want).abs().max() / want.abs().max().clamp(min=1e-30))


# ---------------------------------------------------------------- spconv


def make_spconv():
    try:
        import spconv.pytorch as spconv
        from spconv.core import ConvAlgo
        from spconv.pytorch import ops
    except Exception as e:  # noqa: BLE001 - any import failure means "not available"
        return None, f"spconv not importable: {e}"
    if not torch.cuda.is_available():
        # The CPU branch of ops.indice_conv_backward fetches a CUDA stream it never uses.
        ops.get_current_stream = lambda: 0
    return (spconv, ConvAlgo.Native), None


def spconv_weight(w):
    """Rust [27, Cin, Cout] (offsets lexicographic in dx, dy, dz) -> spconv KRSC [Cout, 3, 3, 3, Cin]."""
    k, cin, cout = w.shape
    return w.reshape(3, 3, 3, cin, cout).permute(4, 0, 1, 2, 3).contiguous()


# ---------------------------------------------------------------- one layer


def torch_conv(x, w, pairs, centre):
    """out[o_k] += x[i_k] @ W_k: index_select, mm, index_add_ (autograd-differentiable)."""
    out = x @ w[centre]
    for k, (i, o) in enumerate(pairs):
        if k != centre and len(i):
            out = out.index_add(0, o, x.index_select(0, i) @ w[k])
    return out


class FusedConv(torch.autograd.Function):
    """The Rust fused op's backward: dX in one accumulator, dW_k = x[i_k]^T g[o_k]."""

    @staticmethod
    def forward(ctx, x, w, pairs, centre):
        ctx.save_for_backward(x, w)
        ctx.pairs, ctx.centre = pairs, centre
        out = x @ w[centre]
        for k, (i, o) in enumerate(pairs):
            if k != centre and len(i):
                out.index_add_(0, o, x.index_select(0, i) @ w[k])
        return out

    @staticmethod
    def backward(ctx, g):
        x, w = ctx.saved_tensors
        gw = torch.zeros_like(w)
        gw[ctx.centre] = x.T @ g
        gx = g @ w[ctx.centre].T
        for k, (i, o) in enumerate(ctx.pairs):
            if k != ctx.centre and len(i):
                gy = g.index_select(0, o)
                gw[k] = x.index_select(0, i).T @ gy
                gx.index_add_(0, i, gy @ w[k].T)
        return gx, gw, None, None


def conv_bench(args, sp, threads, rust):
    coords = torch.from_numpy(read("subm20k.coords.i32", "<i4", 4).astype(np.int64))
    pairs = torch_submanifold(pack(coords), 3)
    npairs = sum(len(i) for i, _ in pairs)
    if npairs != rust["conv"]["pairs"]:
        sys.exit(f"torch map has {npairs} pairs, Rust's {rust['conv']['pairs']}")
    centre = len(pairs) // 2
    idx32 = coords.to(torch.int32)
    rows = []
    for ch in CHANNELS:
        n = len(coords)
        x = torch.from_numpy(read(f"subm20k_c{ch}.x.f32", "<f4", ch))
        w = torch.from_numpy(read(f"subm20k_c{ch}.w.f32", "<f4", ch * ch)).reshape(27, ch, ch)
        y_rust = torch.from_numpy(read(f"subm20k_c{ch}.y.f32", "<f4", ch))
        r = torch.from_numpy(np.random.default_rng(9).uniform(-1, 1, (n, ch)).astype(np.float32))
        flops = 2 * npairs * ch * ch

        def fb_torch(fn):
            xg, wg = x.clone().requires_grad_(), w.clone().requires_grad_()
            fn(xg, wg).backward(r)
            return xg.grad, wg.grad

        impls = {
            "torch": (lambda: torch_conv(x, w, pairs, centre), lambda: fb_torch(lambda a, b: torch_conv(a, b, pairs, centre))),
            "torch-fn": (
                lambda: FusedConv.apply(x, w, pairs, centre),
                lambda: fb_torch(lambda a, b: FusedConv.apply(a, b, pairs, centre)),
            ),
        }
        if sp is not None and threads in args.spconv_threads:
            spconv, algo = sp
            conv = spconv.SubMConv3d(ch, ch, 3, padding=1, bias=False, indice_key="s", algo=algo)
            with torch.no_grad():
                conv.weight.copy_(spconv_weight(w))
            first = conv(spconv.SparseConvTensor(x, idx32, SHAPE, 1))
            cached = first.indice_dict

            def sp_fwd(feats=x):
                t = spconv.SparseConvTensor(feats, idx32, SHAPE, 1, indice_dict=dict(cached))
                return conv(t).features

            def sp_fb():
                conv.weight.grad = None
                xg = x.clone().requires_grad_()
                sp_fwd(xg).backward(r)
                # Back to the Rust layout for the check.
                return xg.grad, conv.weight.grad.permute(1, 2, 3, 4, 0).reshape(27, ch, ch)

            impls["spconv"] = (lambda: sp_fwd().detach(), sp_fb)

        with torch.no_grad():
            checks = {name: rel_err(f(), y_rust) for name, (f, _) in impls.items()}
        gx_ref, gw_ref = impls["torch"][1]()
        for name, (_, fb) in impls.items():
            if name != "torch":
                gx, gw = fb()
                checks[name] = max(checks[name], rel_err(gx, gx_ref), rel_err(gw, gw_ref))
        for name, (fwd, fb) in impls.items():
            ok = checks[name] < 1e-4
            print(f"  c{ch} {name}: max relative difference {checks[name]:.1e} {'ok' if ok else 'MISMATCH'}")
            with torch.no_grad():
                tf = timed(fwd, args.repeat)
            tfb = timed(fb, args.repeat)
            rows.append((threads, ch, name, ok, tf, tfb, flops))
        rc = rust["conv"]["cases"][f"c{ch}"]
        # Rust checks its composed forward against its fused one (the fused one was checked above).
        composed_ok = rc["fused_vs_composed_max_abs_diff"] <= 1e-4 * rc["max_abs_output"]
        for name, ok in [("fused", True), ("composed", composed_ok)]:
            rows.append(
                (threads, ch, f"rust-{name}", ok, rc[f"{name}_forward"]["samples_s"], rc[f"{name}_forward_backward"]["samples_s"], flops)
            )
    return rows


# ---------------------------------------------------------------- MinkUNet in spconv


def build_minkunet(spconv, algo, depth, width, in_ch=1, classes=NUM_CLASSES):
    """MinkUNet of trainer/src/model/minkunet.rs's layer list (stem 5^3 -> 32w, four stride-2
    stages of BasicBlocks, four transposed stages with skip concatenation, 1x1x1 head)."""
    s = lambda c: max(1, int(c * width + 0.5))  # noqa: E731 - Rust's round(), half away from 0
    stem_ch, planes, layers = s(32), [s(p) for p in PLANES], LAYERS[depth]

    def subm(cin, cout, k, key):
        return spconv.SubMConv3d(cin, cout, k, padding=k // 2, bias=False, indice_key=key, algo=algo)

    class Block(nn.Module):
        def __init__(self, cin, cout, key):
            super().__init__()
            self.a, self.bn_a = subm(cin, cout, 3, key), nn.BatchNorm1d(cout)
            self.b, self.bn_b = subm(cout, cout, 3, key), nn.BatchNorm1d(cout)
            self.proj = nn.Sequential(nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout)) if cin != cout else None

        def forward(self, x):
            h = self.a(x)
            h = self.b(h.replace_feature(F.relu(self.bn_a(h.features))))
            short = x.features if self.proj is None else self.proj(x.features)
            return h.replace_feature(F.relu(self.bn_b(h.features) + short))

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.stem, self.stem_bn = subm(in_ch, stem_ch, 5, "stem"), nn.BatchNorm1d(stem_ch)
            self.down, self.down_bn, self.enc = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
            inp = stem_ch
            for l in range(4):
                self.down.append(spconv.SparseConv3d(inp, inp, 2, stride=2, bias=False, indice_key=f"down{l}", algo=algo))
                self.down_bn.append(nn.BatchNorm1d(inp))
                self.enc.append(nn.Sequential(*[Block(inp if b == 0 else planes[l], planes[l], f"subm{l + 1}") for b in range(layers[l])]))
                inp = planes[l]
            self.up, self.up_bn, self.dec = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
            for j, skip in enumerate([planes[2], planes[1], planes[0], stem_ch]):
                o, l = planes[4 + j], 3 - j
                self.up.append(spconv.SparseInverseConv3d(inp, o, 2, bias=False, indice_key=f"down{l}", algo=algo))
                self.up_bn.append(nn.BatchNorm1d(o))
                self.dec.append(nn.Sequential(*[Block(o + skip if b == 0 else o, o, f"subm{l}") for b in range(layers[4 + j])]))
                inp = o
            self.head = nn.Linear(inp, classes, bias=True)

        def forward(self, x):
            bnrelu = lambda t, bn: t.replace_feature(F.relu(bn(t.features)))  # noqa: E731
            x = bnrelu(self.stem(x), self.stem_bn)
            skips = [x]
            for l in range(4):
                x = self.enc[l](bnrelu(self.down[l](x), self.down_bn[l]))
                skips.append(x)
            skips.pop()
            for j in range(4):
                y = bnrelu(self.up[j](x), self.up_bn[j])
                skip = skips.pop()
                x = self.dec[j](y.replace_feature(torch.cat([y.features, skip.features], 1)))
            return self.head(x.features)

    return Net()


def param_count(net):
    """Parameters plus BN running mean and variance: burn's `num_params` of the same network."""
    stats = sum(m.running_mean.numel() + m.running_var.numel() for m in net.modules() if isinstance(m, nn.BatchNorm1d))
    return sum(p.numel() for p in net.parameters()) + stats


def last_subm_maps(net, spconv, feats, idx):
    """The submanifold maps of one forward: the `indice_dict` entries of the last decoder stage's
    output (every conv adds its map to the dict it passes on)."""
    hold = {}
    handle = net.dec[3].register_forward_hook(lambda _m, _i, out: hold.update(out.indice_dict))
    with torch.no_grad():
        net(spconv.SparseConvTensor(feats, idx, SHAPE, 1))
    handle.remove()
    return {k: v for k, v in hold.items() if v.is_subm}


def spconv_map_times(sp, idx, repeat):
    """Times of spconv building (a) the four stride-2 maps, which every step rebuilds, and
    (b) every map of the network (5^3 stem, 3^3 at strides 1-16, stride-2 maps)."""
    spconv, algo = sp
    ops = spconv.ops

    def build(with_subm):
        ind, shape = idx, SHAPE
        if with_subm:
            ops.get_indice_pairs(ind, 1, shape, algo, [5] * 3, [1] * 3, [2] * 3, [1] * 3, [0] * 3, True)
        for l in range(5):
            if with_subm:
                ops.get_indice_pairs(ind, 1, shape, algo, [3] * 3, [1] * 3, [1] * 3, [1] * 3, [0] * 3, True)
            if l < 4:
                ind = ops.get_indice_pairs(ind, 1, shape, algo, [2] * 3, [2] * 3, [0] * 3, [1] * 3, [0] * 3, False)[0]
                shape = [s // 2 for s in shape]

    return timed(lambda: build(False), repeat), timed(lambda: build(True), repeat)


def step_bench(sp, size, rust_step, repeat):
    """Times `repeat` training steps (after a warm-up); returns (params ok, samples of step,
    forward + loss, backward, SGD; losses)."""
    spconv, algo = sp
    depth, width = SIZES[size]
    idx = torch.from_numpy(read("scan0.coords.i32", "<i4", 4).copy())
    labels = torch.from_numpy(read("scan0.labels.u8", "u1").astype(np.int64))
    valid = torch.nonzero((labels > 0) & (labels <= NUM_CLASSES)).squeeze(1)
    targets = labels[valid] - 1
    torch.manual_seed(0)
    net = build_minkunet(spconv, algo, depth, width)
    count, want = param_count(net), rust_step["params_and_bn_stats"]
    ok = count == want
    print(f"  {size} ({depth}, width {width}): {count:,} parameters + BN statistics, Rust {want:,}: {'ok' if ok else 'MISMATCH'}")
    opt = torch.optim.SGD(net.parameters(), lr=LR, momentum=0.9, weight_decay=1e-4)
    feats = torch.ones(len(idx), 1)
    cached = last_subm_maps(net, spconv, feats, idx)
    # The same network's logits at 1 thread and at this thread count (spconv's CPU path has given
    # wrong results at 2 threads): batch-norm in eval mode, so both see the same statistics.
    net.eval()
    with torch.no_grad():
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        ref = net(spconv.SparseConvTensor(feats, idx, SHAPE, 1, indice_dict=dict(cached)))
        torch.set_num_threads(threads)
        got = net(spconv.SparseConvTensor(feats, idx, SHAPE, 1, indice_dict=dict(cached)))
    net.train()
    if threads != 1:
        err = rel_err(got, ref)
        print(f"  {size}: logits at {threads} threads vs 1 thread: max relative difference {err:.1e}")
        ok = ok and err < 1e-4
    parts = []
    for i in range(repeat + 1):
        t0 = clock()
        opt.zero_grad(set_to_none=True)
        t = spconv.SparseConvTensor(feats, idx, SHAPE, 1, indice_dict=dict(cached))
        loss = F.cross_entropy(net(t)[valid], targets)
        value = loss.item()
        t1 = clock()
        loss.backward()
        t2 = clock()
        opt.step()
        t3 = clock()
        if i > 0:  # step 0 is the warm-up
            parts.append((t3 - t0, t1 - t0, t2 - t1, t3 - t2, value))
        print(f"    step {i}: {t3 - t0:.3f} s, loss {value:.4f}", flush=True)
    col = lambda k: [p[k] for p in parts]  # noqa: E731
    return ok, col(0), col(1), col(2), col(3), col(4)


# ---------------------------------------------------------------- driver


STATS = {"median": statistics.median, "min": min}


def report(stat, args, rust, peaks, conv_rows, step_rows, maps_rows, gemm_rows):
    """Prints the conv, step and map tables with `stat` (median or min) of each sample list."""
    pick = STATS[stat]
    print()
    conv = rust["conv"]
    print(f"[{stat}] One 3^3 submanifold layer, {conv['voxels']:,} voxels, {conv['pairs']:,} pairs; ms, {stat} of {args.repeat} runs")
    print("GFLOP/s = 2*pairs*Cin*Cout / time (x3 for forward + backward), % of the dense SGEMM peak at that thread count;")
    print("t/t_rust-fused: forward / forward+backward time over Rust fused's (above 1: Rust fused is faster)")
    head = f"{'thr':>3} {'C':>3} {'impl':<14} {'check':<5} {'fwd ms':>8} {'GFLOP/s':>8} {'%peak':>6} {'fwd+bwd ms':>10} {'GFLOP/s':>8} {'%peak':>6} {'t/t_rust-fused':>14}"
    print(head)
    print("-" * len(head))
    fused = {(t, c): (pick(f), pick(b)) for t, c, name, _, f, b, _ in conv_rows if name == "rust-fused"}
    for t, c, name, ok, f, b, flops in sorted(conv_rows, key=lambda r: (r[0], r[1], r[2] != "rust-fused")):
        f, b = pick(f), pick(b)
        gf, gb = flops / f / 1e9, 3 * flops / b / 1e9
        rf, rb = fused[(t, c)]
        print(
            f"{t:>3} {c:>3} {name:<14} {'ok' if ok else 'DIFF':<5} {1e3 * f:>8.1f} {gf:>8.1f} {100 * gf / peaks[t]:>5.0f}% "
            f"{1e3 * b:>10.1f} {gb:>8.1f} {100 * gb / peaks[t]:>5.0f}% {f / rf:>6.2f} / {b / rb:.2f}"
        )
    print()
    print(f"[{stat}] MinkUNet training step (forward + CE + backward + SGD) on one scan; seconds; t/t_rust above 1: Rust is faster")
    head = f"{'thr':>3} {'size':<6} {'impl':<7} {'check':<6} {'step s':>7} {'fwd+loss':>8} {'bwd':>7} {'sgd':>6} {'t/t_rust':>8}"
    print(head)
    print("-" * len(head))
    rust_step = {(t, sz): pick(st) for t, sz, name, _, st, *_ in step_rows if name == "rust"}
    for t, sz, name, ok, *parts in step_rows:
        st, fw, bw, sg = (pick(p) for p in parts)
        print(f"{t:>3} {sz:<6} {name:<7} {'ok' if ok else 'DIFF':<6} {st:>7.3f} {fw:>8.3f} {bw:>7.3f} {sg:>6.3f} {st / rust_step[(t, sz)]:>8.2f}")
    for t, sz, flops in gemm_rows:
        at_peak = flops / (peaks[t] * 1e9)
        print(
            f"rust step's GEMMs ({t} thread(s), {sz}): {flops / 1e9:.2f} GFLOP; at the dense peak they would take {at_peak:.3f} s, "
            f"{100 * at_peak / rust_step[(t, sz)]:.0f} % of the step"
        )
    for t, rust_maps, down, every in maps_rows:
        print(
            f"kernel maps, not in the step times ({t} thread(s)): Rust all maps {1e3 * rust_maps:.1f} ms (one build); spconv all maps "
            f"{1e3 * pick(every):.1f} ms, of which the stride-2 maps it rebuilds inside every step {1e3 * pick(down):.1f} ms"
        )


def dense_peak(repeat):
    """GFLOP/s of one dense 2048^3 SGEMM (torch.mm, best of `repeat`) at the current thread count."""
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    return 2 * 2048**3 / min(timed(lambda: torch.mm(a, b), repeat)) / 1e9


def run_rust(args, threads):
    out = OUT / f"step.rust.t{threads}.json"
    cmd = [
        str(args.rust_bin), "--out", str(out), "--repeat", str(args.repeat), "--step-repeat",
        str(args.step_repeat), "--paper-repeat", str(args.paper_repeat), "--sizes", ",".join(args.sizes),
    ]
    if args.no_rust_run:
        print(f"rust: reading {out} (not run)")
    else:
        if not args.rust_bin.exists():
            sys.exit(f"{args.rust_bin} missing: cargo build --release -p trainer --example bench_step")
        print(f"rust: RAYON_NUM_THREADS={threads} {' '.join(cmd)}", flush=True)
        subprocess.run(cmd, env={**os.environ, "RAYON_NUM_THREADS": str(threads)}, check=True)
    return json.loads(out.read_text())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--spconv-threads", type=int, nargs="*", default=[1], help="thread counts at which spconv runs (checked first)")
    ap.add_argument("--repeat", type=int, default=10, help="timed runs of each conv case")
    ap.add_argument("--step-repeat", type=int, default=5, help="timed training steps, small size")
    ap.add_argument("--paper-repeat", type=int, default=3, help="timed training steps, paper size")
    ap.add_argument("--sizes", nargs="*", default=["small", "paper"], choices=list(SIZES))
    ap.add_argument("--rust-bin", type=Path, default=RUST_BIN)
    ap.add_argument("--no-rust-run", action="store_true", help="read bench/out/step.rust.t{T}.json instead")
    ap.add_argument("--no-spconv", action="store_true")
    ap.add_argument("--stats", nargs="+", default=["median", "min"], choices=list(STATS), help="tables to print")
    ap.add_argument("--json", type=Path, default=OUT / "sparse_compare.json", help="where to write every number")
    args = ap.parse_args()

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"torch {torch.__version__}; cpus {os.cpu_count()}; load {load}; OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}; clock {CLOCK}")
    sp, why = (None, "disabled by --no-spconv") if args.no_spconv else make_spconv()
    if sp is None:
        print(f"spconv: {why}")
    conv_rows, step_rows, maps_rows, gemm_rows, peaks = [], [], [], [], {}
    for t in args.threads:
        rust = run_rust(args, t)
        torch.set_num_threads(t)
        peaks[t] = dense_peak(5)
        print(f"threads = {t}: dense SGEMM peak (torch.mm 2048^3) {peaks[t]:.1f} GFLOP/s")
        conv_rows += conv_bench(args, sp, t, rust)
        for size in args.sizes:
            rs = rust["step"][size]
            s = lambda k: rs[k]["samples_s"]  # noqa: E731
            step_rows.append((t, size, "rust", True, s("step"), s("forward_loss"), s("backward"), s("sgd")))
            if "gemm_flops" in rs:
                gemm_rows.append((t, size, rs["gemm_flops"]))
            if sp is not None and t in args.spconv_threads:
                repeat = args.paper_repeat if size == "paper" else args.step_repeat
                ok, *times, _losses = step_bench(sp, size, rs, repeat)
                step_rows.append((t, size, "spconv", ok, *times))
        if sp is not None and t in args.spconv_threads and args.sizes:
            idx = torch.from_numpy(read("scan0.coords.i32", "<i4", 4).copy())
            down, every = spconv_map_times(sp, idx, 5)
            maps_rows.append((t, rust["step"][args.sizes[0]]["maps_build_s"], down, every))

    for stat in args.stats:
        report(stat, args, rust, peaks, conv_rows, step_rows, maps_rows, gemm_rows)
    load_end = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average at the start {load}, at the end {load_end}")
    keys_conv = ["threads", "channels", "impl", "ok", "forward_s", "forward_backward_s", "flops_forward"]
    keys_step = ["threads", "size", "impl", "ok", "step_s", "forward_loss_s", "backward_s", "sgd_s"]
    keys_maps = ["threads", "rust_all_maps_s", "spconv_down_maps_s", "spconv_all_maps_s"]
    record = {
        "argv": sys.argv,
        "torch": torch.__version__,
        "omp_wait_policy": os.environ["OMP_WAIT_POLICY"],
        "clock": CLOCK,
        "load_start": load,
        "load_end": load_end,
        "dense_sgemm_peak_gflops": peaks,
        "conv": [dict(zip(keys_conv, r)) for r in conv_rows],
        "step": [dict(zip(keys_step, r)) for r in step_rows],
        "maps": [dict(zip(keys_maps, r)) for r in maps_rows],
        "rust_step_gemm_flops": [dict(zip(["threads", "size", "flops"], r)) for r in gemm_rows],
    }
    args.json.write_text(json.dumps(record, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
