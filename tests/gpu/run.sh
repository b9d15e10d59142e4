#!/usr/bin/env bash
# The GPU build end to end: tests/gpu/tiny.yaml runs with its local trainer and evaluator on a
# Vulkan device (CI: Mesa's lavapipe) and again on the CPU, with the same binary; the training
# losses at every step and every per-class IoU must agree within tolerance (tests/gpu/compare.py).
#
# Usage: tests/gpu/run.sh SWEEP_BINARY [DEVICE]   (a binary with the default gpu feature; DEVICE
# default vulkan:auto; KEEP=1 keeps the run folders)
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="$(realpath "$1")"
device="${2:-vulkan:auto}"
work="$(mktemp -d /tmp/sweep-gpu.XXXXXX)"
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$work"' EXIT
cd "$work"
for where in cpu "$device"; do
    dir="$work/${where//:/-}"
    start=$(date +%s)
    # Bounded: a device that hangs fails the test instead of the CI run.
    if ! timeout 900 "$bin" run "$repo/tests/gpu/tiny.yaml" --run-dir "$dir" --device "$where" -q \
        >"$dir.log" 2>&1; then
        echo "gpu test: the sweep on --device $where failed:" >&2
        tail -n 40 "$dir.log" >&2
        exit 1
    fi
    "$bin" export "$dir" --out "$dir/export" -q
    echo "gpu test: --device $where: $(( $(date +%s) - start )) s"
done
python3 "$repo/tests/gpu/compare.py" "$work/cpu/export" "$work/${device//:/-}/export"
