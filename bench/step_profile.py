#!/usr/bin/env python3
"""Where one MinkUNet training step spends its time, ours beside spconv's, at one thread.

Ours: `perf record --call-graph dwarf` of `bench_step --no-conv` (the `--perf` file from
`bench/step_profile.sh`), each sample put in the first category its call stack matches, leaf
first, counting only samples inside the timed steps (`timed_step`: no set-up, no warm-up);
the share is of those. spconv's: `torch.profiler` over the same step (after a warm-up), self
CPU time per operator, grouped the same way; spconv's gathers and scatter-adds run inside its
conv functions' own C++ (`SubMConvFunction` and the like), so they count as one category there.
The profiler slows the step (shares, not seconds, compare). Both on the scan and sizes of `sparse_compare.py`.

Usage (bench/step_profile.sh runs both):
  python3 bench/step_profile.py ours PERF_SCRIPT.txt
  bench/.venv/bin/python bench/step_profile.py spconv SIZE STEPS
"""

import sys
from collections import Counter

# (category, substrings of a frame): the first frame from the leaf that holds one decides.
OURS = [
    ("GEMM", ["gemm_f32::", "gemm_common::", "raw::gemm", "matmul_gemm"]),
    ("gather rows", ["raw::gather", "raw::copy_rows"]),
    ("scatter-add rows", ["raw::scatter_add", "raw::add_rows"]),
    ("batch norm", ["norm_fused::", "norm::SparseBatchNorm"]),
    ("page clearing, allocation", ["clear_page", "_mi_", "mi_", "memset"]),
    ("index lists", ["raw::rows", "DeviceMap"]),
    ("element-wise (ReLU, residual add, loss)", ["burn_flex::ops::unary", "burn_flex::ops::binary", "burn_flex::ops::activation", "burn_flex::zip", "burn_flex::ops::float", "scalar_op", "exp"]),
    ("concatenation, slicing", ["burn_flex::ops::cat", "select", "slice", "gather_scatter"]),
    ("SGD", ["optim"]),
    ("autodiff bookkeeping", ["burn_autodiff::"]),
]

SPCONV = [
    ("GEMM", ["aten::mm", "aten::addmm", "aten::matmul", "aten::bmm"]),
    ("gather + scatter-add rows (in spconv's conv functions)", ["ConvFunction"]),
    ("gather rows", ["index_select", "gather"]),
    ("scatter-add rows", ["index_add", "scatter_add", "scatter"]),
    ("batch norm", ["batch_norm"]),
    ("page clearing, allocation", ["aten::empty", "aten::zeros", "aten::zero_", "aten::fill_", "resize_"]),
    ("index lists", ["get_indice_pairs", "indice"]),
    ("element-wise (ReLU, residual add, loss)", ["relu", "threshold", "aten::add", "aten::mul", "log_softmax", "nll_loss", "cross_entropy", "aten::sub", "aten::div"]),
    ("concatenation, slicing", ["aten::cat", "aten::slice", "aten::select", "aten::index", "aten::copy_", "aten::clone", "contiguous"]),
    ("SGD", ["sgd", "aten::add_", "aten::mul_", "_foreach"]),
]


def category(frames, rules):
    for f in frames:
        for name, keys in rules:
            if any(k in f for k in keys):
                return name
    return "other"


def print_shares(title, counts, total):
    print(title)
    for name, v in sorted(counts.items(), key=lambda kv: -kv[1]):
        print(f"  {100 * v / total:5.1f} %  {name}")


def ours(path):
    """Samples of a `perf script -F ip,sym` dump: blank-line separated stacks, leaf first."""
    stacks, cur = [], []
    for line in open(path, errors="replace"):
        if not line.strip():
            if cur:
                stacks.append(cur)
            cur = []
        elif line.startswith((" ", "\t")):
            parts = line.split(None, 1)
            cur.append(parts[1] if len(parts) > 1 else "")
    if cur:
        stacks.append(cur)
    step = [s for s in stacks if any("bench_step::timed_step" in f for f in s)]
    if not step:
        sys.exit(f"{path}: no samples inside bench_step::timed_step (was bench_step built with debug line tables?)")
    fwd, bwd = Counter(), Counter()
    for s in step:
        backward = any("backward_impl" in f for f in s)
        (bwd if backward else fwd)[category(s, OURS)] += 1
    total = len(step)
    both = fwd + bwd
    print(f"ours: {total} samples in the timed steps ({100 * sum(bwd.values()) / total:.0f} % in the backward)")
    print_shares("whole step:", both, total)
    print_shares("forward + loss + SGD:", fwd, total)
    print_shares("backward:", bwd, total)


def spconv(size, steps):
    import torch
    import torch.nn.functional as F
    from torch.profiler import ProfilerActivity, profile

    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    import sparse_compare as sc

    torch.set_num_threads(1)
    sp, why = sc.make_spconv()
    if sp is None:
        sys.exit(f"spconv: {why}")
    spc, algo = sp
    depth, width = sc.SIZES[size]
    idx = torch.from_numpy(sc.read("scan0.coords.i32", "<i4", 4).copy())
    labels = torch.from_numpy(sc.read("scan0.labels.u8", "u1").astype("int64"))
    valid = torch.nonzero((labels > 0) & (labels <= sc.NUM_CLASSES)).squeeze(1)
    targets = labels[valid] - 1
    torch.manual_seed(0)
    net = sc.build_minkunet(spc, algo, depth, width)
    opt = torch.optim.SGD(net.parameters(), lr=sc.LR, momentum=0.9, weight_decay=1e-4)
    feats = torch.ones(len(idx), 1)
    cached = sc.last_subm_maps(net, spc, feats, idx)

    def step():
        opt.zero_grad(set_to_none=True)
        t = spc.SparseConvTensor(feats, idx, sc.SHAPE, 1, indice_dict=dict(cached))
        F.cross_entropy(net(t)[valid], targets).backward()
        opt.step()

    step()  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    counts = Counter()
    for e in prof.key_averages():
        counts[category([e.key], SPCONV)] += e.self_cpu_time_total
    total = sum(counts.values())
    print(f"spconv ({size}, {steps} steps): {total / 1e6 / steps:.3f} s of operator self time per profiled step")
    print_shares("whole step:", counts, total)
    top = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:12]
    print("top operators by self time:")
    for e in top:
        print(f"  {100 * e.self_cpu_time_total / total:5.1f} %  {e.key}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "ours":
        ours(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "spconv":
        spconv(sys.argv[2], int(sys.argv[3]))
    else:
        sys.exit(__doc__)
