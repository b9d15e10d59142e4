#!/usr/bin/env bash
# Do two builds of `sweep` give the same results? Runs one sweep (default: the smoke sweep) with
# each binary in a fresh run directory of its own, then compares what a refactoring must not
# change: every number of the report (report.json, .csv, .md: every mIoU, AM and HM digit), the
# stored confusion matrices, and every checkpoint tensor by tensor (bench/checkpoint_diff.py: the
# header, every model and optimiser tensor's bytes, the method state). Whole-file hashes cannot
# be compared: burn gives each parameter a random id that its records store, so two runs of the
# same binary write different bytes. Prints the differences; exits 1 on any.
#
# Usage: bench/same_results.sh OLD_SWEEP_BINARY NEW_SWEEP_BINARY [SWEEP_FILE]
# e.g.   git worktree add /tmp/old HEAD~1 && (cd /tmp/old && cargo build --bin sweep)
#        cargo build --bin sweep
#        bench/same_results.sh /tmp/old/target/debug/sweep target/debug/sweep
set -euo pipefail

old="$(realpath "$1")"
new="$(realpath "$2")"
sweep="$(realpath "${3:-$(dirname "$0")/../sweeps/smoke.yaml}")"
work="${KEEP:-$(mktemp -d)}"   # KEEP=DIR keeps both run directories for a closer look
mkdir -p "$work"
[ -n "${KEEP:-}" ] || trap 'rm -rf "$work"' EXIT

for side in old new; do
    bin="${!side}"
    echo "== $side: $bin run $(basename "$sweep")"
    start=$(date +%s)
    "$bin" run "$sweep" --run-dir "$work/$side" >"$work/$side.out" 2>"$work/$side.err" || {
        tail -n 20 "$work/$side.err"
        echo "same_results: the $side binary failed"
        exit 1
    }
    echo "   $(( $(date +%s) - start )) s"
done

status=0
compare() { # NAME FILE-OR-COMMAND-OUTPUT...
    if diff -u "$work/old.$1" "$work/new.$1" >"$work/$1.diff"; then
        echo "same: $1"
    else
        echo "DIFFERENT: $1"
        head -n 40 "$work/$1.diff"
        status=1
    fi
}
for side in old new; do
    dir="$work/$side"
    for f in report.json report.csv report.md; do
        cp "$dir/report/$f" "$work/$side.$f"
    done
    # The confusion matrices as stored (run, target, counts), independent of the report code.
    python3 - "$dir/sweep.db" >"$work/$side.metrics" <<'EOF'
import sqlite3, sys
db = sqlite3.connect(sys.argv[1])
cols = [r[1] for r in db.execute("pragma table_info(metrics)")]
for row in db.execute("select * from metrics order by 1, 2"):
    print(" ".join(str(v.hex() if isinstance(v, bytes) else v) for c, v in zip(cols, row)
                   if c not in ("at_ms", "created_ms", "time_ms")))
EOF
done
for name in report.json report.csv report.md metrics; do
    compare "$name"
done
python3 "$(dirname "$0")/checkpoint_diff.py" "$work/old" "$work/new" || status=1
exit "$status"
