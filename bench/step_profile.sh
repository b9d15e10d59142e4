#!/usr/bin/env bash
# Where the training step's time goes, ours beside spconv's, at one thread (bench/step_profile.py).
# Needs Debian's linux-perf, the release bench_step example (it also writes the scan spconv reads)
# and, for spconv's side, bench/.venv (bench/README.md).
#   bench/step_profile.sh [small|paper] [STEPS]
set -euo pipefail
size=${1:-small}
steps=${2:-6}
root=$(cd "$(dirname "$0")/.." && pwd)
bin=$root/target/release/examples/bench_step
out=$root/bench/out
mkdir -p "$out"
[ -x "$bin" ] || { echo "build it first: cargo build --release --locked -p trainer --example bench_step" >&2; exit 2; }
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
RAYON_NUM_THREADS=1 perf record -q -F 499 --call-graph dwarf,32768 -o "$out/step_profile.$size.perf" \
    "$bin" --out "$out/step.rust.t1.json" --no-conv --sizes "$size" --step-repeat "$steps" \
    --paper-repeat "$steps" 2>&1 | grep '^step'
perf script -i "$out/step_profile.$size.perf" -F ip,sym 2>/dev/null > "$out/step_profile.$size.txt"
python3 "$root/bench/step_profile.py" ours "$out/step_profile.$size.txt"
if [ -x "$root/bench/.venv/bin/python" ]; then
    "$root/bench/.venv/bin/python" "$root/bench/step_profile.py" spconv "$size" "$steps"
else
    echo "spconv: bench/.venv missing (bench/README.md); its side left out"
fi
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
