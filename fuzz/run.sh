#!/usr/bin/env bash
# Builds the fuzz targets with libFuzzer's coverage instrumentation on the stable toolchain and
# runs each for SECONDS (default 60), starting from the checked-in seeds. Exits non-zero on the
# first crash, leak, timeout or out-of-memory, printing the reproducer's path; rerun one with
# `fuzz/target/<triple>/release/<target> <reproducer>`.
#
# Usage: fuzz/run.sh [SECONDS_PER_TARGET] [TARGET...]   (targets: wire sweep readers)
set -euo pipefail
cd "$(dirname "$0")"

seconds="${1:-60}"
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(wire sweep readers)

# The flags cargo-fuzz passes, minus the sanitizer (no unsafe code in our crates; coverage is
# what guides the search). All are stable codegen options. Passed only to the crates under test
# by rustc-wrap.sh, so the large dependencies the targets never call build quickly.
export FUZZ_RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing"
export RUSTC_WRAPPER="$PWD/rustc-wrap.sh"
# The binaries are looked up under fuzz/target below, and the instrumented builds must not mix
# with the workspace's, whatever CARGO_TARGET_DIR the caller has.
export CARGO_TARGET_DIR="$PWD/target"
# An explicit target keeps the flags off build scripts and proc macros (host artifacts).
triple="$(rustc -vV | sed -n 's/^host: //p')"

echo "== fuzz: build (release, instrumented)"
start=$(date +%s)
cargo build --release --locked --target "$triple" --bin wire --bin sweep --bin readers
echo "fuzz: built in $(( $(date +%s) - start )) s"

status=0
for t in "${targets[@]}"; do
    corpus="corpus/$t"
    artifacts="artifacts/$t"
    mkdir -p "$corpus" "$artifacts"
    echo "== fuzz: $t for ${seconds} s"
    # The working corpus first (new inputs go there), then the checked-in seeds and reproducers.
    # -rss_limit_mb: a decode must stay far below it (MAX_MESSAGE_BYTES is 4 MiB).
    extra=()
    if [ "$t" = sweep ]; then
        # The malformed corpus is a seed too, and the format's words help the mutator.
        extra=(../tests/malformed -dict=sweep.dict)
    fi
    set +e
    "target/$triple/release/$t" "$corpus" "seeds/$t" "${extra[@]}" \
        -max_total_time="$seconds" -timeout=10 -rss_limit_mb=1024 -max_len=65536 \
        -artifact_prefix="$artifacts/" -print_final_stats=1 2>"$artifacts/log.txt"
    rc=$?
    set -e
    grep -E '^(stat::number_of_executed_units|stat::peak_rss_mb|#[0-9]+ *DONE)' "$artifacts/log.txt" || true
    if [ "$rc" -ne 0 ]; then
        tail -n 60 "$artifacts/log.txt"
        echo "fuzz: $t FAILED (exit $rc)"
        for f in "$artifacts"/crash-* "$artifacts"/leak-* "$artifacts"/timeout-* "$artifacts"/oom-*; do
            if [ -e "$f" ]; then echo "fuzz: $t reproducer: fuzz/$f"; fi
        done
        status=1
    else
        echo "fuzz: $t ok"
    fi
done
exit "$status"
