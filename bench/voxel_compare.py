#!/usr/bin/env python3
"""Voxelisation + MinkUNet kernel maps: the Rust `trainer` crate against what a user would
otherwise run on this CPU, on the same 120k-point KITTI-like cloud.

Work per scan (all three implementations do the same):
  * voxelise at 0.2 m over the SemanticKITTI volume (clamp, floor, unique voxels, point->voxel
    map, per-voxel counts, per-voxel label = the common label or IGNORE when points disagree);
  * submanifold 5^3 map at stride 1 (stem), 3^3 maps at strides 1, 2, 4, 8, 16;
  * stride-2 2^3 down-sampling maps 1->2->4->8->16 with their output coordinates (the up maps are
    their transposes: no extra work in any implementation).

Implementations:
  * rust    : `cargo bench -p lidar --bench voxel` (criterion medians, single thread);
  * torch   : torch.unique + scatter_reduce voxelisation, kernel maps by a sort-join
              (torch.searchsorted on sorted packed keys, one search per kernel offset);
  * spconv  : spconv 2.x CPU: `PointToVoxel` voxelisation (+ torch scatter for labels) and
              `ops.get_indice_pairs` index generation (subm and stride-2 conv).

The Rust bench writes the cloud (bench/out/kitti_like_120k.{bin,label}) and its result sizes
(kitti_like_120k.rust.json); this script checks that torch and spconv produce the same sizes
and the same pairs (an order-independent checksum over coordinate pairs) next to its timings.

Usage:
  cargo bench -p lidar --bench voxel
  bench/.venv/bin/python bench/voxel_compare.py [--threads 1 2] [--repeat 15]
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
VOXEL = 0.2
VMIN = np.array([-50.0, -50.0, -4.0], dtype=np.float32)
VMAX = np.array([50.0, 50.0, 2.0], dtype=np.float32)
DIMS = np.array([500, 500, 30])
DEPTH = 4
BIAS = 1 << 15


def load_cloud(stem):
    pts = np.fromfile(OUT / f"{stem}.bin", dtype="<f4").reshape(-1, 4)[:, :3].copy()
    labels = np.fromfile(OUT / f"{stem}.label", dtype="<u4").astype(np.int64)
    if len(pts) != len(labels):
        sys.exit(f"{stem}: {len(pts)} points but {len(labels)} labels")
    return pts, labels


# ---------------------------------------------------------------- torch


def torch_voxelize(xyz, labels):
    """Clamp, floor (truncation: the quotient is >= 0 after the clamp, as in Rust), unique."""
    lo, hi = torch.from_numpy(VMIN), torch.from_numpy(VMAX)
    c = ((torch.clamp(xyz, lo, hi) - lo) / torch.tensor(VOXEL, dtype=torch.float32)).to(torch.int64)
    c = torch.minimum(c, torch.from_numpy(DIMS - 1))
    lin = (c[:, 0] * DIMS[1] + c[:, 1]) * DIMS[2] + c[:, 2]
    uniq, inv, counts = torch.unique(lin, sorted=True, return_inverse=True, return_counts=True)
    m = len(uniq)
    lab_lo = torch.full((m,), 255, dtype=torch.int64).scatter_reduce(0, inv, labels, "amin")
    lab_hi = torch.zeros(m, dtype=torch.int64).scatter_reduce(0, inv, labels, "amax")
    vlab = torch.where(lab_lo == lab_hi, lab_lo, torch.zeros_like(lab_lo))
    z = uniq % DIMS[2]
    y = (uniq // DIMS[2]) % DIMS[1]
    x = uniq // (DIMS[1] * DIMS[2])
    coords = torch.stack([torch.zeros_like(x), x, y, z], 1)
    return coords, inv, counts, vlab


def pack(c):
    """(b, x, y, z) -> int64 key, 16 bits per field with a bias: sorted keys = sorted coords."""
    return (c[:, 0] << 48) | ((c[:, 1] + BIAS) << 32) | ((c[:, 2] + BIAS) << 16) | (c[:, 3] + BIAS)


def cube(k):
    r = k // 2
    return [(dx, dy, dz) for dx in range(-r, r + 1) for dy in range(-r, r + 1) for dz in range(-r, r + 1)]


def torch_submanifold(keys, kernel):
    """One searchsorted per offset over the sorted keys; returns per-offset (in, out) pairs."""
    n = len(keys)
    rows = torch.arange(n)
    pairs = []
    for dx, dy, dz in cube(kernel):
        q = keys + ((dx << 32) + (dy << 16) + dz)
        idx = torch.searchsorted(keys, q).clamp_(max=n - 1)
        hit = keys[idx] == q
        pairs.append((idx[hit], rows[hit]))
    return pairs


def torch_downsample(coords):
    parent = torch.cat([coords[:, :1], torch.div(coords[:, 1:], 2, rounding_mode="floor")], 1)
    uniq, inv = torch.unique(pack(parent), sorted=True, return_inverse=True)
    k = ((coords[:, 1] & 1) << 2) | ((coords[:, 2] & 1) << 1) | (coords[:, 3] & 1)
    order = torch.argsort(k, stable=True)
    per = torch.bincount(k, minlength=8).tolist()
    ins = torch.split(order, per)
    pairs = [(i, inv[i]) for i in ins]
    out = torch.stack(
        [uniq >> 48, ((uniq >> 32) & 0xFFFF) - BIAS, ((uniq >> 16) & 0xFFFF) - BIAS, (uniq & 0xFFFF) - BIAS], 1
    )
    return out, pairs


def torch_pipeline(xyz, labels):
    coords, inv, counts, vlab = torch_voxelize(xyz, labels)
    stem = torch_submanifold(pack(coords), 5)
    subm, down, levels = [], [], [coords]
    for level in range(DEPTH + 1):
        subm.append(torch_submanifold(pack(levels[-1]), 3))
        if level < DEPTH:
            out, pairs = torch_downsample(levels[-1])
            down.append(pairs)
            levels.append(out)
    return vlab, levels, stem, subm, down


def torch_summary(result):
    vlab, levels, stem, subm, down = result
    keys = [pack(c).numpy().astype(np.uint64) for c in levels]
    cat = lambda ps: (torch.cat([i for i, _ in ps]).numpy(), torch.cat([o for _, o in ps]).numpy())  # noqa: E731
    return {
        "voxels": len(levels[0]),
        "ignore_label_voxels": int((vlab == 0).sum()),
        "level_voxels": [len(c) for c in levels],
        "stem5_pairs": sum(len(i) for i, _ in stem),
        "subm3_pairs": [sum(len(i) for i, _ in s) for s in subm],
        "down_pairs": [sum(len(i) for i, _ in d) for d in down],
        "stem5_hash": pair_hash(keys[0][cat(stem)[0]], keys[0][cat(stem)[1]]),
        "subm3_hash": [pair_hash(keys[l][cat(s)[0]], keys[l][cat(s)[1]]) for l, s in enumerate(subm)],
        "down_hash": [pair_hash(keys[l][cat(d)[0]], keys[l + 1][cat(d)[1]]) for l, d in enumerate(down)],
    }


M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def mix64(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def pair_hash(kin, kout):
    """Same checksum as the Rust bench: wrapping sum of mix64(key(in) * phi ^ key(out))."""
    with np.errstate(over="ignore"):
        h = mix64((kin.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ kout.astype(np.uint64))
        return str(int(np.sum(h, dtype=np.uint64)))


# ---------------------------------------------------------------- spconv


def spconv_pipeline(xyz_np, labels, p2v, ops, algo):
    # PointToVoxel drops out-of-range points; clamp first (the project clamps), a hair inside the
    # upper faces so they land in the last voxel as in Rust.
    c = np.clip(xyz_np, VMIN, VMAX - 1e-4)
    voxels, indices, num_per_voxel, pc_voxel_id = p2v.generate_voxel_with_id(torch.from_numpy(c), empty_mean=False)
    m = len(indices)
    lab_lo = torch.full((m,), 255, dtype=torch.int64).scatter_reduce(0, pc_voxel_id, labels, "amin")
    lab_hi = torch.zeros(m, dtype=torch.int64).scatter_reduce(0, pc_voxel_id, labels, "amax")
    vlab = torch.where(lab_lo == lab_hi, lab_lo, torch.zeros_like(lab_lo))
    # PointToVoxel gives (z, y, x); spconv convs take (batch, spatial...) in any fixed axis order.
    ind = torch.cat([torch.zeros((m, 1), dtype=torch.int32), indices.flip(1).to(torch.int32)], 1)
    shape = [512, 512, 32]  # padded to a multiple of 16 so no level drops a border voxel
    stem = ops.get_indice_pairs(ind, 1, shape, algo, [5, 5, 5], [1, 1, 1], [2, 2, 2], [1, 1, 1], [0, 0, 0], subm=True)
    levels, subm, down = [ind], [], []
    for level in range(DEPTH + 1):
        subm.append(
            ops.get_indice_pairs(levels[-1], 1, shape, algo, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0], subm=True)
        )
        if level < DEPTH:
            d = ops.get_indice_pairs(levels[-1], 1, shape, algo, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [0, 0, 0])
            down.append(d)
            levels.append(d[0])
            shape = [s // 2 for s in shape]
    return vlab, levels, stem, subm, down


def spconv_summary(result):
    vlab, levels, stem, subm, down = result
    keys = [pack(c.to(torch.int64)).numpy().astype(np.uint64) for c in levels]

    def flat(r):
        pair, num = r[1], r[2].tolist()
        ins = np.concatenate([pair[0, k, : num[k]].numpy() for k in range(len(num))]).astype(np.int64)
        outs = np.concatenate([pair[1, k, : num[k]].numpy() for k in range(len(num))]).astype(np.int64)
        return ins, outs

    def subm_hash(r, k):
        # spconv stores only half of a submanifold kernel (the rest is its mirror) and leaves the
        # centre implicit: the full set is stored + swapped + diagonal.
        i, o = flat(r)
        h = [int(pair_hash(k[i], k[o])), int(pair_hash(k[o], k[i])), int(pair_hash(k, k))]
        return str(sum(h) % (1 << 64))

    full = lambda r, n: 2 * int(r[2].sum()) + n  # noqa: E731
    return {
        "voxels": len(levels[0]),
        "ignore_label_voxels": int((vlab == 0).sum()),
        "level_voxels": [len(c) for c in levels],
        "stem5_pairs": full(stem, len(levels[0])),
        "subm3_pairs": [full(s, len(levels[i])) for i, s in enumerate(subm)],
        "down_pairs": [int(d[2].sum()) for d in down],
        "stem5_hash": subm_hash(stem, keys[0]),
        "subm3_hash": [subm_hash(s, keys[l]) for l, s in enumerate(subm)],
        "down_hash": [pair_hash(keys[l][flat(d)[0]], keys[l + 1][flat(d)[1]]) for l, d in enumerate(down)],
    }


def make_spconv():
    try:
        from spconv.core import ConvAlgo
        from spconv.pytorch import ops
        from spconv.pytorch.utils import PointToVoxel
    except Exception as e:  # noqa: BLE001 - any import failure means "not available"
        return None, f"spconv not importable: {e}"
    p2v = PointToVoxel(
        vsize_xyz=[VOXEL] * 3,
        coors_range_xyz=[*VMIN.tolist(), *VMAX.tolist()],
        num_point_features=3,
        max_num_voxels=200_000,
        max_num_points_per_voxel=1,  # features are unused; pc_voxel_id maps every point
    )
    return (p2v, ops, ConvAlgo.Native), None


# ---------------------------------------------------------------- driver


def timed(fn, repeat):
    fn()  # warm-up (allocator, lazy init)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def rust_median(crit_dir, name):
    f = crit_dir / "kitti_like_120k" / name / "new" / "estimates.json"
    if not f.exists():
        return None
    return json.loads(f.read_text())["median"]["point_estimate"] / 1e9


def check(name, got, want):
    bad = {k: (got[k], want[k]) for k in got if k in want and got[k] != want[k]}
    if bad:
        print(f"  {name}: MISMATCH with Rust: {bad}")
        return False
    print(
        f"  {name}: every size and pair checksum equals Rust's "
        f"({got['voxels']} voxels, {got['stem5_pairs']} stem pairs)"
    )
    return True


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cloud", default="kitti_like_120k")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--criterion-dir", type=Path, default=ROOT / "target" / "criterion")
    ap.add_argument("--no-spconv", action="store_true")
    args = ap.parse_args()

    pts, labels_np = load_cloud(args.cloud)
    want = json.loads((OUT / f"{args.cloud}.rust.json").read_text())
    n = len(pts)
    xyz, labels = torch.from_numpy(pts), torch.from_numpy(labels_np)
    rust_total = rust_median(args.criterion_dir, "voxelize_and_unet_maps")
    rust_vox = rust_median(args.criterion_dir, "voxelize")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"cloud {args.cloud}: {n} points; torch {torch.__version__}; cpus {os.cpu_count()}; load {load}")

    sp, why = (None, "disabled by --no-spconv") if args.no_spconv else make_spconv()
    rows = []
    for t in args.threads:
        torch.set_num_threads(t)
        print(f"threads = {t}")
        ok = check("torch", torch_summary(torch_pipeline(xyz, labels)), want)
        tt = timed(lambda: torch_pipeline(xyz, labels), args.repeat)
        tv = timed(lambda: torch_voxelize(xyz, labels), args.repeat)
        rows.append((t, "torch", ok, tv, tt))
        if sp is not None:
            p2v, ops, algo = sp
            run = lambda: spconv_pipeline(pts, labels, p2v, ops, algo)  # noqa: E731
            ok = check("spconv", spconv_summary(run()), want)
            st = timed(run, args.repeat)
            rows.append((t, "spconv", ok, None, st))
    if sp is None:
        print(f"spconv: {why}")

    print()
    print(f"points/s (median of {args.repeat} runs; Rust: criterion median, always 1 thread)")
    head = f"{'threads':>7}  {'impl':<7} {'sizes':<6} {'voxelise pts/s':>15} {'vox+maps pts/s':>15} {'Rust faster':>11}"
    print(head)
    print("-" * len(head))
    if rust_total:
        print(f"{'1':>7}  {'rust':<7} {'ref':<6} {n / rust_vox:>15,.0f} {n / rust_total:>15,.0f} {'1.00x':>11}")
    for t, name, ok, tv, tt in rows:
        vox = f"{n / tv:,.0f}" if tv else "-"
        ratio = f"{tt / rust_total:.2f}x" if rust_total else "-"
        print(f"{t:>7}  {name:<7} {'ok' if ok else 'DIFF':<6} {vox:>15} {n / tt:>15,.0f} {ratio:>11}")
    if not rust_total:
        print("(no Rust numbers: run `cargo bench -p lidar --bench voxel` first)")


if __name__ == "__main__":
    main()
