#!/usr/bin/env python3
"""The speed ratios of several `sparse_compare.py` runs: each run's ratio (its medians), and the
median of those ratios, with every run's load average. Standard library only.

A ratio is another implementation's time over Rust's (above 1: Rust is faster), for the one
3^3 layer (forward; forward + backward) against Rust's fused op, and for the training step
(whole step; forward + loss; backward) against Rust's step. Runs taken one after another
interleave the implementations: Rust, then PyTorch and spconv, then Rust again.

Usage:
  for i in 1 2 3; do
    BENCH_CLOCK=cpu bench/.venv/bin/python bench/sparse_compare.py --threads 1 2 \\
        --spconv-threads 1 2 --json bench/out/sparse_compare.run$i.json
  done
  python3 bench/sparse_ratios.py bench/out/sparse_compare.run*.json
"""

import json
import statistics
import sys
from collections import defaultdict


def conv_ratios(run):
    """{(threads, channels, impl): (forward ratio, forward + backward ratio)} of one run."""
    med = {
        (c["threads"], c["channels"], c["impl"]): (
            statistics.median(c["forward_s"]),
            statistics.median(c["forward_backward_s"]),
        )
        for c in run["conv"]
        if c["ok"]
    }
    out = {}
    for (t, ch, name), (f, b) in med.items():
        base = med.get((t, ch, "rust-fused"))
        if name != "rust-fused" and base:
            out[(t, ch, name)] = (f / base[0], b / base[1])
    return out


def step_ratios(run):
    """{(threads, size, impl): (step, forward + loss, backward ratios)} of one run; a run whose
    check failed (spconv's wrong results at 2 threads) is left out."""
    keys = ("step_s", "forward_loss_s", "backward_s")
    med = {(s["threads"], s["size"], s["impl"]): [statistics.median(s[k]) for k in keys] for s in run["step"] if s["ok"]}
    out = {}
    for (t, size, name), v in med.items():
        base = med.get((t, size, "rust"))
        if name != "rust" and base:
            out[(t, size, name)] = tuple(a / b for a, b in zip(v, base))
    return out


def seconds(run):
    """{(threads, size, impl): median step seconds} of one run."""
    return {(s["threads"], s["size"], s["impl"]): statistics.median(s["step_s"]) for s in run["step"] if s["ok"]}


def table(title, head, per_run, n_runs):
    print(title)
    print(head)
    print("-" * len(head))
    for key in sorted(per_run):
        runs = per_run[key]
        cols = list(zip(*runs))
        med = " / ".join(f"{statistics.median(c):.2f}" for c in cols)
        each = "  ".join(" / ".join(f"{v:.2f}" for v in r) for r in runs)
        label = " ".join(str(k) for k in key)
        print(f"{label:<22} {med:<20} ({len(runs)} of {n_runs} runs: {each})")
    print()


def main(paths):
    if not paths:
        sys.exit(__doc__)
    runs = []
    for p in paths:
        try:
            runs.append((p, json.load(open(p))))
        except (OSError, json.JSONDecodeError) as e:
            sys.exit(f"{p}: {e}")
    for p, r in runs:
        print(f"{p}: clock {r['clock']}, load average {r['load_start']} at the start, {r['load_end']} at the end")
    print()
    conv, step, secs = defaultdict(list), defaultdict(list), defaultdict(list)
    for _, r in runs:
        for k, v in conv_ratios(r).items():
            conv[k].append(v)
        for k, v in step_ratios(r).items():
            step[k].append(v)
        for k, v in seconds(r).items():
            secs[k].append((v,))
    gemm = defaultdict(list)
    for _, r in runs:
        peaks = r["dense_sgemm_peak_gflops"]
        rust = {(s["threads"], s["size"]): statistics.median(s["step_s"]) for s in r["step"] if s["impl"] == "rust"}
        for g in r.get("rust_step_gemm_flops", []):
            key = (g["threads"], g["size"])
            at_peak = g["flops"] / (peaks[str(g["threads"])] * 1e9)
            gemm[(*key, "rust")].append((at_peak / rust[key],))
    n = len(runs)
    table("One 3^3 layer: time over Rust fused's (median of the runs' medians; above 1: Rust is faster)",
          f"{'threads channels impl':<22} {'fwd / fwd+bwd':<20} each run", conv, n)
    table("Training step: time over Rust's (median of the runs' medians; above 1: Rust is faster)",
          f"{'threads size impl':<22} {'step / fwd / bwd':<20} each run", step, n)
    table("Training step: seconds (median of the runs' medians)", f"{'threads size impl':<22} {'s':<20} each run", secs, n)
    if gemm:
        table("Rust step's GEMMs at the run's dense SGEMM peak, as a share of the step", f"{'threads size impl':<22} {'share':<20} each run", gemm, n)


if __name__ == "__main__":
    main(sys.argv[1:])
