"""Compares two `sweep export` folders of tests/gpu/tiny.yaml, the CPU's and a GPU's: the same
runs, every training-curve value within a relative tolerance, every per-class IoU and mIoU within
an absolute one. Exits 1 naming the first difference.

The GPU sums in another order than the CPU (f32; GPU/CPU parity of the ops is `gpu_parity` in
the trainer's tests, within 2e-4); the differences grow through the optimiser's steps (on lavapipe
5.5e-4 relative at step 3), and a voxel whose two top logits are that close may flip its
prediction, which moves an IoU by a fraction of a point (2.1e-4 measured).
"""

import csv
import math
import sys
from pathlib import Path

CURVE_TOLERANCE = 5e-3  # relative
IOU_TOLERANCE = 0.005  # absolute, IoU in [0, 1]


def rows(folder, name):
    with open(Path(folder) / f"{name}.csv", newline="") as f:
        return list(csv.DictReader(f))


def main(cpu, gpu):
    failures = []
    runs = [(r["run"], r["status"]) for r in rows(cpu, "runs")]
    if runs != [(r["run"], r["status"]) for r in rows(gpu, "runs")] or not runs:
        failures.append(f"runs differ: {runs} vs {[(r['run'], r['status']) for r in rows(gpu, 'runs')]}")
    curve = lambda f: {(r["run"], r["step"], r["name"]): float(r["value"]) for r in rows(f, "curves")}  # noqa: E731
    a, b = curve(cpu), curve(gpu)
    # The trainer reports curve points at most every so often by the clock, so a slower device
    # reports more of them: the common steps are compared, and both must have the first and last.
    common = a.keys() & b.keys()
    steps = lambda c: {(run, int(step)) for run, step, _ in c}  # noqa: E731
    for run, last in {(run, max(s for r, s in steps(a) if r == run)) for run, _ in steps(a)}:
        for step in (1, last):
            if (run, step) not in steps(common):
                failures.append(f"curve of {run}: step {step} is not in both exports")
    worst = 0.0
    for key in sorted(common):
        rel = abs(a[key] - b[key]) / max(1.0, abs(a[key]))
        worst = max(worst, rel)
        if not rel <= CURVE_TOLERANCE:
            failures.append(f"curve {key}: CPU {a[key]} vs GPU {b[key]}")
    score = lambda f: {(r["run"], r["target"], r["checkpoint"]): r for r in rows(f, "scores")}  # noqa: E731
    sa, sb = score(cpu), score(gpu)
    if sa.keys() != sb.keys() or not sa:
        failures.append(f"scores differ in what was scored: {sorted(sa.keys() ^ sb.keys())}")
    worst_iou = 0.0
    for key in sorted(sa.keys() & sb.keys()):
        for col in [c for c in sa[key] if c == "miou" or c.startswith("iou_")]:
            x, y = sa[key][col], sb[key][col]
            if (x == "") != (y == ""):
                failures.append(f"score {key} {col}: CPU {x!r} vs GPU {y!r}")
                continue
            if x == "":
                continue
            d = abs(float(x) - float(y))
            worst_iou = max(worst_iou, d) if not math.isnan(d) else math.inf
            if not d <= IOU_TOLERANCE:
                failures.append(f"score {key} {col}: CPU {x} vs GPU {y}")
        if sa[key]["points"] != sb[key]["points"]:
            failures.append(f"score {key}: scored {sa[key]['points']} vs {sb[key]['points']} points")
    print(f"gpu test: {len(common)} common curve values, worst relative difference {worst:.1e} (tolerance {CURVE_TOLERANCE:g}); "
          f"{len(sa)} scores, worst IoU difference {worst_iou:.1e} (tolerance {IOU_TOLERANCE:g})")
    for f in failures[:20]:
        print(f"gpu test: FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
