#!/usr/bin/env python3
"""Outside reference for the evaluator's scoring.

Reads an export written by the evaluator crate (``evaluator::export``):

    OUT/sequences/<seq>/labels/NNNNNN.label       ground truth
    OUT/sequences/<seq>/predictions/NNNNNN.label  predictions
    OUT/scores.json                               the crate's own numbers

Label files are SemanticKITTI's format: one little-endian uint32 per point, the semantic id in
the low 16 bits (here the project's common classes: 0 ignore, 1..10 car .. vegetation), the
instance id in the high 16 bits. The scoring protocol is re-implemented here from its
description (the paper's evaluation section, the semantic-kitti-api's iouEval): points whose
ground truth is ignore are dropped; IoU_c = TP / (TP + FP + FN) from a confusion matrix over the
whole split, an included class with an empty union scores 0; mIoU is the mean over the included
classes. Under the SemanticPOSS rule, vegetation predictions become terrain first and only car,
bicycle, pedestrian, drivable-surface and terrain are included.

Every number is computed twice, independently: from scikit-learn's ``confusion_matrix`` with
numpy, and from scikit-learn's ``jaccard_score`` on the point arrays. The script exits non-zero
unless both agree with each other and with scores.json to 1e-6 (the confusion counts exactly).
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from sklearn.metrics import confusion_matrix, jaccard_score

CLASSES = list(range(1, 11))
THINGS = {1, 2, 3, 4, 5, 6}
RULES = {
    "all_classes": {"included": CLASSES, "merge": None},
    # SemanticPOSS's "plants" covers vegetation and terrain.
    "poss": {"included": [1, 2, 6, 7, 9], "merge": (10, 9)},
}
TOL = 1e-6


class ExportError(Exception):
    """A malformed export."""


def read_label(path):
    """The semantic ids of a .label file (the low 16 bits of each little-endian uint32)."""
    raw = np.fromfile(path, dtype="<u4")
    if raw.nbytes != path.stat().st_size:
        raise ExportError(f"{path}: {path.stat().st_size} bytes is not a whole number of uint32")
    return (raw & 0xFFFF).astype(np.int64)


def load(root):
    """Ground truth and predictions of every scan, concatenated, and the number of scans."""
    seq_root = root / "sequences"
    if not seq_root.is_dir():
        raise ExportError(f"{seq_root}: missing")
    truth, pred, scans = [], [], 0
    for seq in sorted(p for p in seq_root.iterdir() if p.is_dir()):
        label_files = sorted((seq / "labels").glob("*.label"))
        pred_files = sorted((seq / "predictions").glob("*.label"))
        names = [p.name for p in label_files]
        if names != [p.name for p in pred_files]:
            raise ExportError(f"{seq}: labels/ and predictions/ hold different files")
        for lf, pf in zip(label_files, pred_files):
            t, p = read_label(lf), read_label(pf)
            if t.shape != p.shape:
                raise ExportError(f"{pf}: {p.size} predictions for {t.size} labels in {lf}")
            if t.size and (t.min() < 0 or t.max() > 10):
                raise ExportError(f"{lf}: ground truth outside 0..10")
            if p.size and (p.min() < 1 or p.max() > 10):
                raise ExportError(f"{pf}: predictions outside 1..10")
            truth.append(t)
            pred.append(p)
            scans += 1
    if not truth:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 0
    return np.concatenate(truth), np.concatenate(pred), scans


def scored(truth, pred):
    keep = truth != 0
    return truth[keep], pred[keep]


def matrix(truth, pred):
    """10×10 counts, rows ground truth 1..10, columns prediction 1..10, ignore dropped."""
    t, p = scored(truth, pred)
    if t.size == 0:
        return np.zeros((10, 10), np.int64)
    return confusion_matrix(t, p, labels=CLASSES).astype(np.int64)


def mean_or_none(values):
    return float(np.mean(values)) if values else None


def summarise(iou, included):
    values = [iou[c] for c in included]
    return {
        "iou": [iou.get(c) for c in CLASSES],
        "miou": float(np.mean(values)),
        "things": mean_or_none([iou[c] for c in included if c in THINGS]),
        "stuff": mean_or_none([iou[c] for c in included if c not in THINGS]),
    }


def scores_from_matrix(cm, rule):
    """The iouEval way: merge columns, then TP, FP, FN per class from the matrix."""
    cm = cm.copy()
    if rule["merge"]:
        src, dst = rule["merge"]
        cm[:, dst - 1] += cm[:, src - 1]
        cm[:, src - 1] = 0
    tp = np.diag(cm).astype(np.float64)
    fp = cm.sum(axis=0) - tp
    fn = cm.sum(axis=1) - tp
    iou = {}
    for c in rule["included"]:
        union = tp[c - 1] + fp[c - 1] + fn[c - 1]
        iou[c] = float(tp[c - 1] / union) if union > 0 else 0.0
    out = summarise(iou, rule["included"])
    out["points"] = int(cm.sum())
    return out


def scores_from_points(truth, pred, rule):
    """The second way: merge the predicted points, then scikit-learn's per-class Jaccard."""
    t, p = scored(truth, pred)
    p = p.copy()
    if rule["merge"]:
        src, dst = rule["merge"]
        p[p == src] = dst
    if t.size == 0:
        iou = {c: 0.0 for c in rule["included"]}
    else:
        values = jaccard_score(t, p, labels=rule["included"], average=None, zero_division=0)
        iou = {c: float(v) for c, v in zip(rule["included"], values)}
    out = summarise(iou, rule["included"])
    out["points"] = int(t.size)
    return out


def compare(name, ours, theirs, problems):
    """Appends to `problems` every field of `ours` that `theirs` does not match."""
    for key in ("miou", "things", "stuff", "points"):
        a, b = ours[key], theirs.get(key)
        if (a is None) != (b is None) or (a is not None and abs(a - b) > TOL):
            problems.append(f"{name}.{key}: reference {a}, evaluator {b}")
    theirs_iou = theirs.get("iou", [])
    if len(theirs_iou) != len(CLASSES):
        problems.append(f"{name}.iou: {len(theirs_iou)} entries, expected {len(CLASSES)}")
        return
    for c, a, b in zip(CLASSES, ours["iou"], theirs_iou):
        if (a is None) != (b is None) or (a is not None and abs(a - b) > TOL):
            problems.append(f"{name}.iou[class {c}]: reference {a}, evaluator {b}")


def check(root):
    """Every problem found comparing the export's files with its scores.json."""
    truth, pred, scans = load(root)
    claimed = json.loads((root / "scores.json").read_text())
    problems = []
    if claimed.get("scans") != scans:
        problems.append(f"scans: {scans} exported, scores.json says {claimed.get('scans')}")
    if claimed.get("points") != int(truth.size):
        problems.append(f"points: {truth.size} exported, scores.json says {claimed.get('points')}")
    cm = matrix(truth, pred)
    if np.array(claimed.get("confusion"), dtype=np.int64).tolist() != cm.tolist():
        problems.append("confusion matrix differs from the label files")
    results = {}
    for name, rule in RULES.items():
        a = scores_from_matrix(cm, rule)
        b = scores_from_points(truth, pred, rule)
        compare(f"{name} (matrix vs jaccard_score)", a, b, problems)
        compare(name, a, claimed.get("rules", {}).get(name, {}), problems)
        results[name] = a
    return results, scans, int(truth.size), problems


def self_test():
    """The reader and both scorers on a hand-computed export, before trusting them."""
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        for kind, words in (
            # Instance ids in the high bits must not change the class.
            ("labels", [1 | (5 << 16), 1, 0, 9 | (3 << 16), 7, 10]),
            ("predictions", [1, 2, 3, 10, 7, 9]),
        ):
            (root / "sequences/00" / kind).mkdir(parents=True)
            np.array(words, dtype="<u4").tofile(root / "sequences/00" / kind / "000000.label")
        truth, pred, scans = load(root)
        assert scans == 1 and truth.tolist() == [1, 1, 0, 9, 7, 10], truth
        cm = matrix(truth, pred)
        assert cm.sum() == 5 and cm[0, 1] == 1 and cm[8, 9] == 1 and cm[9, 8] == 1
        ways = (lambda r: scores_from_matrix(cm, r), lambda r: scores_from_points(truth, pred, r))
        for way in ways:
            full = way(RULES["all_classes"])
            # car 1/2, drivable 1, terrain and vegetation 0, the rest empty: 0.
            assert abs(full["miou"] - 1.5 / 10) < 1e-12, full
            poss = way(RULES["poss"])
            # car 1/2, bicycle 0 (one FP), pedestrian 0, drivable 1, terrain 1/2 (the merged TP
            # and the vegetation point predicted terrain as FP).
            assert poss["iou"][8] == 0.5 and poss["iou"][9] is None and poss["iou"][3] is None
            assert abs(poss["miou"] - 2.0 / 5) < 1e-12, poss
            assert abs(poss["things"] - 0.5 / 3) < 1e-12 and abs(poss["stuff"] - 1.5 / 2) < 1e-12


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export", type=Path, help="directory written by evaluator::export")
    args = ap.parse_args()
    self_test()
    try:
        results, scans, points, problems = check(args.export)
    except (ExportError, OSError, ValueError) as e:
        print(f"reference: bad export: {e}", file=sys.stderr)
        return 2
    for name, r in results.items():
        included = [f"{v:.4f}" for v in r["iou"] if v is not None]
        print(f"{name:12s} mIoU {r['miou']:.6f}  points {r['points']}  IoU {' '.join(included)}")
    if problems:
        for p in problems:
            print(f"MISMATCH {p}", file=sys.stderr)
        print(f"reference: {len(problems)} mismatches over {scans} scans", file=sys.stderr)
        return 1
    print(f"reference: {scans} scans, {points} points: every number agrees to {TOL}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
