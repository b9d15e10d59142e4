#!/usr/bin/env python3
"""The learning curves of a sweep, from `sweep export`'s CSV files, as Markdown tables.

    python3 bench/learning_curves.py RUN_DIR/export [--every N]

Per run (id, label, noise ratio and seed; `sweep expand FILE` gives each id's settings): its source-validation mIoU (%) at each validated step, the peak (step
and value), the last value, and the drop from the peak to the last; then the mean training loss
terms over the last tenth of its steps. Standard library only. `bench/learning_curves.sh` runs
the sweep these tables come from.
"""

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("export", type=Path, help="the folder `sweep export` wrote")
    ap.add_argument("--every", type=int, default=1, help="show every N-th validated step")
    args = ap.parse_args()

    runs = {r["run"]: r for r in read(args.export / "runs.csv")}
    curves = defaultdict(list)
    for v in read(args.export / "validation.csv"):
        curves[v["run"]].append((int(v["step"]), 100.0 * float(v["miou"])))
    if not curves:
        sys.exit(f"{args.export / 'validation.csv'}: no validation scores (eval_every: 0?)")
    losses = defaultdict(lambda: defaultdict(list))
    for c in read(args.export / "curves.csv"):
        losses[c["run"]][c["name"]].append((int(c["step"]), float(c["value"])))

    def name(r):
        noise = float(runs[r]["noise_ratio"])
        return f"{r[:8]} | {runs[r]['label']} | {noise:.0%} | {runs[r]['seed']}"

    order = sorted(
        curves,
        key=lambda r: (runs[r]["label"], float(runs[r]["noise_ratio"]), int(runs[r]["seed"])),
    )
    steps = sorted({s for r in order for s, _ in curves[r]})
    shown = steps[args.every - 1 :: args.every]
    if steps[-1] not in shown:
        shown.append(steps[-1])

    print("Source-validation mIoU (%) against step\n")
    print("| id | run | noise | seed | " + " | ".join(map(str, shown)) + " | peak (step) | last | drop |")
    print("|---|---|---|---|" + "---|" * len(shown) + "---|---|---|")
    for r in order:
        by_step = dict(curves[r])
        peak_step, peak = max(curves[r], key=lambda p: (p[1], -p[0]))
        last_step = max(by_step)
        cells = [f"{by_step[s]:.1f}" if s in by_step else "" for s in shown]
        drop = peak - by_step[last_step]
        print(
            f"| {name(r)} | "
            + " | ".join(cells)
            + f" | {peak:.1f} ({peak_step}) | {by_step[last_step]:.1f} | {drop:.1f} |"
        )

    print("\nMean training loss terms over the last tenth of the steps\n")
    names = sorted({n for r in order for n in losses[r]} - {"lr"})
    print("| id | run | noise | seed | " + " | ".join(names) + " |")
    print("|---|---|---|---|" + "---|" * len(names))
    for r in order:
        cells = []
        for n in names:
            points = sorted(losses[r].get(n, []))
            if not points:
                cells.append("")
                continue
            cut = points[-1][0] * 0.9
            tail = [v for s, v in points if s >= cut]
            cells.append(f"{sum(tail) / len(tail):.3f}")
        print(f"| {name(r)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
