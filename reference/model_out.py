#!/usr/bin/env python3
"""Outside readers of what a trained run leaves behind, each checked against numbers computed
here from the files alone (reference/run.sh runs it after a smoke run on a SemanticKITTI layout).

1. model.safetensors (`sweep checkpoint export`), read by Hugging Face's `safetensors` with
   numpy: every tensor is float32 and finite, and the names and shapes are exactly those this
   script derives from the run spec in the file's metadata and the MinkUNet layer list of
   README's "Taking the model out" (stem 5^3, four stride-2 stages of BasicBlocks, four
   transposed stages with skip concatenation, 1x1x1 head).
2. The predictions of `sweep predict` (SemanticKITTI `.label` files of raw ids): read with numpy
   beside the dataset's own ground-truth files, both mapped to the common classes by this
   script's copy of the SemanticKITTI table (shared/spec/datasets.md), scored with score.py's
   confusion-matrix IoU, and compared with predict.json's mIoU to 1e-9.
3. The TensorBoard event files under the run directory, read by TensorBoard's own
   EventMultiplexer: every training-curve point, validation score and target score of
   `sweep export --format jsonl` (read from the store, not from these files) is there with the
   same step and value (float32), and nothing else is.

Usage: model_out.py RUN_DIR MODEL.safetensors PREDICT_DIR KITTI_ROOT EXPORT_DIR
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

import score

LAYERS = {"minkunet14": [1] * 8, "minkunet18": [2] * 8, "minkunet34": [2, 3, 4, 6, 2, 2, 2, 2]}
PLANES = [32, 64, 128, 256, 256, 128, 96, 96]
STEM = 32
KITTI = {10: 1, 252: 1, 11: 2, 15: 3, 18: 4, 258: 4, 13: 5, 16: 5, 20: 5, 256: 5, 257: 5, 259: 5,
         30: 6, 254: 6, 40: 7, 44: 7, 60: 7, 48: 8, 72: 9, 70: 10, 71: 10}


def fail(message):
    print(f"model_out: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def expected_tensors(model):
    """name -> shape of the exported MinkUNet of a run spec's `model`."""
    width = model["width"]
    scale = lambda c: max(1, math.floor(c * width + 0.5))  # noqa: E731 - Rust's round()
    stem, planes, layers = scale(STEM), [scale(p) for p in PLANES], LAYERS[model["arch"]]
    out = {}

    def conv_bn(name, k, cin, cout):
        out[f"{name}.conv.weight"] = (k, cin, cout)
        for stat in ("gamma", "beta", "running_mean", "running_var"):
            out[f"{name}.bn.{stat}"] = (cout,)

    def stage(name, cin, cout, blocks):
        for b in range(blocks):
            inp = cin if b == 0 else cout
            conv_bn(f"{name}.blocks.{b}.a", 27, inp, cout)
            conv_bn(f"{name}.blocks.{b}.b", 27, cout, cout)
            if inp != cout:
                conv_bn(f"{name}.blocks.{b}.proj", 1, inp, cout)

    conv_bn("stem", 125, 1, stem)
    inp = stem
    for l in range(4):
        conv_bn(f"down.{l}", 8, inp, inp)
        stage(f"encoder.{l}", inp, planes[l], layers[l])
        inp = planes[l]
    for j, skip in enumerate([planes[2], planes[1], planes[0], stem]):
        s = 4 + j
        conv_bn(f"up.{j}", 8, inp, planes[s])
        stage(f"decoder.{j}", planes[s] + skip, planes[s], layers[s])
        inp = planes[s]
    out["head.weight"] = (1, inp, 10)
    out["head.bias"] = (10,)
    return out


def check_safetensors(path):
    with safe_open(str(path), framework="np") as f:
        meta = f.metadata() or {}
    for key in ("dglss.run_spec", "dglss.step", "dglss.checkpoint", "dglss.classes"):
        if key not in meta:
            fail(f"{path}: no {key} in the metadata")
    spec = json.loads(meta["dglss.run_spec"])
    classes = meta["dglss.classes"].split(",")
    if len(classes) != 10 or classes[0] != "car" or classes[-1] != "vegetation":
        fail(f"{path}: dglss.classes {classes}")
    tensors = load_file(str(path))
    want = expected_tensors(spec["model"])
    got = {name: tuple(t.shape) for name, t in tensors.items()}
    if got != want:
        missing = sorted(set(want) - set(got))[:5]
        extra = sorted(set(got) - set(want))[:5]
        wrong = sorted(n for n in set(got) & set(want) if got[n] != want[n])[:5]
        fail(f"{path}: names/shapes differ: missing {missing}, extra {extra}, wrong shape {wrong}")
    for name, t in tensors.items():
        if t.dtype != np.float32 or not np.all(np.isfinite(t)):
            fail(f"{path}: {name} is {t.dtype} or not finite")
    values = sum(t.size for t in tensors.values())
    print(f"model_out: {path.name}: {len(tensors)} tensors, {values:,} float32 values, names and "
          f"shapes as derived for {spec['model']['arch']} width {spec['model']['width']}; "
          f"step {meta['dglss.step']} ({meta['dglss.checkpoint']})")
    return spec


def kitti_common(raw):
    table = np.zeros(1 << 16, np.int64)
    for k, v in KITTI.items():
        table[k] = v
    return table[raw & 0xFFFF]


def check_predictions(pred_dir, kitti_root):
    scores = json.loads((pred_dir / "predict.json").read_text())
    if scores["labels"] != "raw":
        fail(f"{pred_dir}: predictions hold {scores['labels']} ids, this check reads raw ones")
    truth, pred, scans = [], [], 0
    for pf in sorted((pred_dir / "sequences").glob("*/predictions/*.label")):
        seq = pf.parent.parent.name
        lf = kitti_root / "sequences" / seq / "labels" / pf.name
        t, p = np.fromfile(lf, "<u4"), np.fromfile(pf, "<u4")
        if t.shape != p.shape:
            fail(f"{pf}: {p.size} predictions for the {t.size} points of {lf}")
        if not np.all(np.isin(p & 0xFFFF, list(KITTI))):
            fail(f"{pf}: a prediction that is not a SemanticKITTI class id")
        truth.append(kitti_common(t))
        pred.append(kitti_common(p))
        scans += 1
    if scans != scores["scans"]:
        fail(f"{pred_dir}: {scans} prediction files, predict.json says {scores['scans']} scans")
    cm = score.matrix(np.concatenate(truth), np.concatenate(pred))
    ours = score.scores_from_matrix(cm, score.RULES["all_classes"])
    if abs(ours["miou"] - scores["miou"]) > 1e-9 or ours["points"] != scores["scored_points"]:
        fail(f"{pred_dir}: mIoU {ours['miou']} over {ours['points']} points here, "
             f"predict.json {scores['miou']} over {scores['scored_points']}")
    print(f"model_out: sweep predict: {scans} scans, mIoU {100 * ours['miou']:.4f} % over "
          f"{ours['points']:,} points from the raw .label files = predict.json")


def f32(x):
    return float(np.float32(x))


def check_tensorboard(run_dir, export_dir):
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    lines = lambda name: [json.loads(l) for l in (export_dir / name).read_text().splitlines() if l]  # noqa: E731
    runs = {r["run"]: r for r in lines("runs.jsonl")}
    folder = {}
    for r in runs.values():
        folder[r["run"]] = f"{r['label'].replace('/', '_')}/seed{r['seed']}"
    expected = {}
    for c in lines("curves.jsonl"):
        tag = "train/lr" if c["name"] == "lr" else f"train/loss/{c['name']}"
        expected.setdefault(folder[c["run"]], {})[(tag, c["step"])] = f32(c["value"])
    for v in lines("validation.jsonl"):
        expected.setdefault(folder[v["run"]], {})[("val/miou", v["step"])] = f32(100 * v["miou"])
    for s in lines("scores.jsonl"):
        r = runs[s["run"]]
        step = r["final_step"] if s["checkpoint"] == "final" else r["best_step"]
        tag = f"eval/{s['checkpoint']}/{s['target']}"
        expected.setdefault(folder[s["run"]], {})[(tag, step)] = f32(100 * s["miou"])
    mux = EventMultiplexer(size_guidance={"scalars": 0})
    mux.AddRunsFromDirectory(str(run_dir / "tensorboard"))
    mux.Reload()
    if sorted(mux.Runs()) != sorted(expected):
        fail(f"TensorBoard runs {sorted(mux.Runs())}, the export's {sorted(expected)}")
    points = 0
    for run, want_run in expected.items():
        got = {}
        for tag in mux.Runs()[run]["scalars"]:
            for e in mux.Scalars(run, tag):
                if (tag, e.step) in got:
                    fail(f"{run}: {tag} step {e.step} twice")
                got[(tag, e.step)] = e.value
        means = {k: v for k, v in got.items() if k[0].endswith("/AM") or k[0].endswith("/HM")}
        for key in means:
            del got[key]
        if set(got) != set(want_run):
            fail(f"{run}: tags/steps differ: only in TensorBoard {sorted(set(got) - set(want_run))[:5]}, "
                 f"only in the export {sorted(set(want_run) - set(got))[:5]}")
        for key, value in want_run.items():
            if got[key] != value and not (math.isnan(got[key]) and math.isnan(value)):
                fail(f"{run}: {key[0]} at step {key[1]}: {got[key]} in TensorBoard, {value} in the export")
        for (tag, step), value in means.items():
            kind = tag.split("/")[1]
            per_target = [v for (t, s), v in want_run.items() if t.startswith(f"eval/{kind}/") and s == step]
            mean = np.mean(per_target) if tag.endswith("AM") else len(per_target) / np.sum(1 / np.array(per_target))
            if abs(value - mean) > 1e-3 * max(1.0, abs(mean)):
                fail(f"{run}: {tag} {value}, the mean of the targets' {per_target} is {mean}")
        points += len(want_run) + len(means)
    print(f"model_out: TensorBoard: {len(expected)} runs, {points} scalars, all equal to the store's export")


def main():
    if len(sys.argv) != 6:
        fail(__doc__.strip().splitlines()[-1])
    run_dir, model, pred_dir, kitti_root, export_dir = map(Path, sys.argv[1:])
    check_safetensors(model)
    check_predictions(pred_dir, kitti_root)
    check_tensorboard(run_dir, export_dir)
    print("model_out: all outside checks passed")


if __name__ == "__main__":
    main()
