#!/usr/bin/env bash
# Does a second local trainer shorten a sweep on this box? Runs one sweep (default: the
# ablation) with `--trainers 1` and `--trainers 2`, alternating, REPEAT times each (default 1),
# each in a fresh run directory, and prints per run the wall time, the CPU time, the cores kept
# busy (CPU / wall), the peak RSS and the load average before it started. Then checks that the
# number of trainers changed nothing the sweep reports (report.json, .csv, .md of every run equal
# to the first's): runs are seeded per run, so which trainer trains one must not matter.
# Exits 1 on a difference or a failed run.
#
# Usage: bench/local_trainers.sh SWEEP_BINARY [SWEEP_FILE] [REPEAT] [--set KEY=VALUE ...]
# e.g.   cargo build --release --locked -p coordinator --no-default-features --bin sweep
#        bench/local_trainers.sh target/release/sweep sweeps/ablation.yaml 1 --set seeds=1
# (the arguments after REPEAT go to every `sweep run`; session 15 measured the one-seed ablation)
set -euo pipefail

bin="$(realpath "$1")"
sweep="$(realpath "${2:-$(dirname "$0")/../sweeps/ablation.yaml}")"
repeat="${3:-1}"
shift $(( $# < 3 ? $# : 3 ))
work="${KEEP:-$(mktemp -d)}"   # KEEP=DIR keeps the run directories
mkdir -p "$work"
[ -n "${KEEP:-}" ] || trap 'rm -rf "$work"' EXIT

printf '%-10s %-3s %9s %9s %6s %9s %s\n' trainers rep "wall (s)" "cpu (s)" cores "RSS (MiB)" "load before"
for rep in $(seq 1 "$repeat"); do
    for n in 1 2; do
        dir="$work/t$n-$rep"
        load="$(cut -d' ' -f1-3 /proc/loadavg)"
        /usr/bin/time -f '%e %U %S %M' -o "$dir.time" \
            "$bin" run "$sweep" "$@" --trainers "$n" --run-dir "$dir" --quiet >"$dir.out" 2>"$dir.err" || {
            tail -n 20 "$dir.err"
            echo "local_trainers: the run with --trainers $n failed"
            exit 1
        }
        read -r wall user sys rss <"$dir.time"
        awk -v n="$n" -v r="$rep" -v w="$wall" -v u="$user" -v s="$sys" -v m="$rss" -v l="$load" \
            'BEGIN { printf "%-10s %-3s %9.0f %9.0f %6.2f %9.0f %s\n", n, r, w, u + s, (u + s) / w, m / 1024, l }'
    done
done

status=0
first="$work/t1-1/report"
for dir in "$work"/t*-*/; do
    for f in report.json report.csv report.md; do
        cmp -s "$first/$f" "$dir/report/$f" || {
            echo "DIFFERENT: $(basename "$dir") $f"
            diff -u "$first/$f" "$dir/report/$f" | head -n 20
            status=1
        }
    done
done
[ "$status" = 0 ] && echo "same reports: every run's report.json, .csv and .md equal t1-1's"
exit "$status"
