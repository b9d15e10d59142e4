#!/usr/bin/env bash
# The prepared check for a machine with a real GPU (issue "GPU and cluster", item 4), in one call:
#   1. the devices: nvidia-smi and Vulkan's view of them;
#   2. for each GPU feature (`gpu`: WGSL kernels, the path CI runs on lavapipe; `gpu-spirv`:
#      SPIR-V kernels), the GPU/CPU parity tests (trainer's `gpu_parity`, `--gpus all`'s count)
#      and the training step at the small and paper sizes on the GPU (`bench_step --device`);
#   3. the same step on this machine's CPU, 1 thread and all of them, for the ratio;
#   4. the end-to-end sweep of tests/gpu/run.sh on the GPU against the CPU.
# Each part runs even when an earlier one fails; the summary says which passed. Everything goes
# to OUT (default bench/out/gpu): logs, the step JSON files, summary.txt.
#
# Not here: PyTorch and spconv on the same GPU. They need CUDA wheels from PyPI, and the machines
# this was prepared for reach no network; bench/sparse_compare.py is the CPU comparison.
#
# Usage: bench/gpu_check.sh [DEVICE]   (default vulkan:0; e.g. vulkan:auto)
#   SIZES=small,paper   the step sizes (bench_step --sizes; '' times none)
#   FEATURES="gpu gpu-spirv"  the GPU features to check, in order
#   STEP_REPEAT=5       timed steps at the small size (bench_step --step-repeat; paper: 3)
#   PART_TIMEOUT=3600   seconds any one part may take before it is stopped and marked FAILED
#                       (a cold release build of the parity tests took 2,659 s on 2 cores; a
#                       training step on a software Vulkan device can take minutes)
set -uo pipefail
cd "$(dirname "$0")/.."
device="${1:-vulkan:0}"
sizes="${SIZES-small,paper}"
features="${FEATURES:-gpu gpu-spirv}"
step_repeat="${STEP_REPEAT:-5}"
part_timeout="${PART_TIMEOUT:-3600}"
out="${OUT:-bench/out/gpu}"
mkdir -p "$out"
summary="$out/summary.txt"
: >"$summary"
say() { echo "gpu check: $*" | tee -a "$summary"; }
part() { # NAME COMMAND...: runs it with its log in $out/NAME.log, says ok or FAILED and the time
    local name="$1" start rc elapsed
    shift
    start=$(date +%s)
    timeout --kill-after=30 "$part_timeout" "$@" >"$out/$name.log" 2>&1
    rc=$?
    elapsed=$(( $(date +%s) - start ))
    # 124: stopped by timeout's TERM; 137 past the bound: it needed the KILL (137 before the
    # bound is a kill from elsewhere, e.g. the OOM killer, and is reported as an exit code).
    if [ $rc = 0 ]; then
        say "$name: ok ($elapsed s)"
    elif [ $rc = 124 ] || { [ $rc = 137 ] && [ "$elapsed" -ge "$part_timeout" ]; }; then
        say "$name: FAILED (stopped after PART_TIMEOUT=$part_timeout s; see $out/$name.log)"
    else
        say "$name: FAILED (exit $rc, $elapsed s; see $out/$name.log)"
    fi
    return $rc
}

say "$(date -u +%FT%TZ) on $(hostname), device $device, load average $(cut -d' ' -f1-3 /proc/loadavg)"
{ nvidia-smi -L; nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv; } \
    >"$out/devices.log" 2>&1 || echo "nvidia-smi: not available" >>"$out/devices.log"
vulkaninfo --summary >>"$out/devices.log" 2>&1 || echo "vulkaninfo: not available" >>"$out/devices.log"
gpus=$(nvidia-smi -L 2>/dev/null | grep -c '^GPU ' || true)
say "GPUs nvidia-smi lists: ${gpus:-0} ($out/devices.log)"

built=""
for feature in $features; do
    part "parity.$feature" env SWEEP_TEST_DEVICE="$device" SWEEP_TEST_GPUS="${gpus:-0}" \
        cargo test --release --locked -p trainer --features "$feature" --lib -- gpu_parity device
    # A part that needs a build runs only when the build passed, so no stale binary is timed.
    part "build.$feature" cargo build --release --locked -p trainer --features "$feature" \
        --example bench_step || { say "step.$feature: skipped (build.$feature failed)"; continue; }
    built=1
    part "step.$feature" target/release/examples/bench_step --no-conv --sizes "$sizes" --step-repeat "$step_repeat" --device "$device" \
        --out "$out/step.$feature.json"
done
# The CPU beside it, from the last build that passed (the step's CPU path does not depend on
# the feature).
if [ -n "$built" ]; then
    part step.cpu.t1 env RAYON_NUM_THREADS=1 target/release/examples/bench_step --no-conv --sizes "$sizes" --step-repeat "$step_repeat" \
        --out "$out/step.cpu.t1.json"
    part step.cpu.all target/release/examples/bench_step --no-conv --sizes "$sizes" --step-repeat "$step_repeat" --out "$out/step.cpu.all.json"
else
    say "step.cpu.t1, step.cpu.all: skipped (no bench_step build passed)"
fi
if part build.sweep cargo build --release --locked --bin sweep; then
    part sweep.e2e tests/gpu/run.sh target/release/sweep "$device"
else
    say "sweep.e2e: skipped (build.sweep failed)"
fi

python3 - "$out" <<'PY' | tee -a "$summary"
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
for f in sorted(out.glob("step.*.json")):
    d = json.loads(f.read_text())
    for size, s in d["step"].items():
        print(f"gpu check: {f.stem} {size}: step {s['step']['median_s']:.3f} s median "
              f"(forward {s['forward_loss']['median_s']:.3f}, backward {s['backward']['median_s']:.3f}, "
              f"sgd {s['sgd']['median_s']:.3f}), device {d.get('step_device')}, threads {d['threads']}")
PY
say "done: $summary"
