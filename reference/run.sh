#!/usr/bin/env bash
# Outside reference check of the evaluator's scoring: a real inference run on synthetic-KITTI
# scans is exported as SemanticKITTI .label files with the crate's own scores
# (evaluator/examples/export_reference.rs), then reference/score.py recomputes every number with
# numpy and scikit-learn and fails unless all agree to 1e-6.
#
# Then the trained model out of the tool (reference/model_out.py): a smoke run on a SemanticKITTI
# layout written by `sweep data synth`, its network exported as SafeTensors and read by Python's
# `safetensors`, its predictions on the layout (`sweep predict`) scored from the raw .label files,
# and its TensorBoard files read by TensorBoard's own reader against `sweep export`.
#
# Usage: reference/run.sh [SCANS]   (default 3; REFERENCE_OUT=DIR keeps the export and fig3.png)
#
# The venv (reference/.venv, gitignored) is created and filled from requirements.txt on the
# first run, and again only when requirements.txt changes; later runs reuse it.
set -euo pipefail
cd "$(dirname "$0")/.."

venv=reference/.venv
req=reference/requirements.txt
stamp="$venv/.requirements"
if ! cmp -s "$req" "$stamp" 2>/dev/null \
    || ! "$venv/bin/python" -c 'import numpy, sklearn, safetensors, tensorboard' 2>/dev/null; then
    echo "== reference: installing $req into $venv"
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check --no-input -r "$req"
    cp "$req" "$stamp"
fi

if [[ -n "${REFERENCE_OUT:-}" ]]; then
    out="$REFERENCE_OUT"
    rm -rf "$out/sequences" "$out/scores.json"
else
    out="$(mktemp -d)"
    trap 'rm -rf "$out"' EXIT
fi

echo "== reference: export from a real inference run"
# Built with the whole workspace selected, as `cargo test --workspace` builds it: a `-p evaluator`
# selection resolves other features and would compile the dependencies again.
cargo build --quiet --locked --workspace --examples
target_dir="$(cargo metadata --format-version 1 --no-deps --locked \
    | "$venv/bin/python" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')"
"$target_dir/debug/examples/export_reference" "$out" "${1:-3}"
echo "== reference: independent scoring"
"$venv/bin/python" reference/score.py "$out"

echo "== reference: a smoke run on a SemanticKITTI layout, and its model out of the tool"
sweep="$target_dir/debug/sweep"
work="$out/model"
kitti="$work/data/semantickitti"
mkdir -p "$work"
for split in "train 8" "val 4"; do
    set -- $split
    "$sweep" -q data synth --domain synthetic-kitti --split "$1" --count "$2" --seed 3 --out "$kitti"
done
cat > "$work/model.yaml" <<'EOF'
name: model-out
profile: smoke
source: semantickitti
targets: [semantickitti]
axes:
  - cases:
      - {label: "10% DGLSS", method: dglss, noise.ratio: 0.1, eval_every: 10}
report: {layout: table2}
EOF
"$sweep" -q run "$work/model.yaml" --run-dir "$work/run" --data-root "$work/data" > /dev/null
"$sweep" -q checkpoint export "10% DGLSS" --run-dir "$work/run" --out "$work/model.safetensors"
"$sweep" -q predict --checkpoint "$work/model.safetensors" --dataset semantickitti --path "$kitti" \
    --out "$work/predictions"
"$sweep" -q export "$work/run" --format jsonl --out "$work/export"
"$venv/bin/python" reference/model_out.py "$work/run" "$work/model.safetensors" \
    "$work/predictions" "$kitti" "$work/export"
