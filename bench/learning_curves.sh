#!/usr/bin/env bash
# Learning curves of candidate `small` configurations (issue "the benchmark shows the paper's
# effects", item 1): trains each run of a curves sweep with the release binary, validating on the
# source every few steps, then prints the curves as Markdown (bench/learning_curves.py) and draws
# them (`sweep report`: one val-<row>-*.png per row, a line per seed).
#
#   bench/learning_curves.sh [SWEEP_FILE] [RUN_DIR]
#
# Defaults: bench/learning_curves.yaml, /tmp/learning-curves. Rerunning resumes; a changed sweep
# file needs a new RUN_DIR. The mIoU figures do not depend on the machine's load (training is
# deterministic); the wall times the sweep's log prints do.
set -euo pipefail
cd "$(dirname "$0")/.."
sweep_file=${1:-bench/learning_curves.yaml}
run_dir=${2:-/tmp/learning-curves}
cargo build --release --locked --bin sweep
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
start=$(date +%s)
target/release/sweep run "$sweep_file" --run-dir "$run_dir"
echo "wall: $(( $(date +%s) - start )) s; load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
target/release/sweep export "$run_dir" --out "$run_dir/export"
target/release/sweep report "$run_dir" >/dev/null
python3 bench/learning_curves.py "$run_dir/export" ${CURVES_EVERY:+--every "$CURVES_EVERY"}
echo "charts: $run_dir/report/val-*.png"
