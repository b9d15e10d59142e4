#!/usr/bin/env bash
# RUSTC_WRAPPER for fuzz/run.sh: adds the coverage flags ($FUZZ_RUSTFLAGS) to the crates under
# test and their parsers only, when built for the target (never to build scripts or proc macros).
rustc="$1"
shift
crate=""
target=""
prev=""
for arg in "$@"; do
    [ "$prev" = "--crate-name" ] && crate="$arg"
    [ "$prev" = "--target" ] && target=1
    prev="$arg"
done
case "$crate" in
    protocol | spec | lidar | bincode | saphyr | saphyr_parser | serde_json | wire | sweep | readers)
        if [ -n "$target" ]; then
            # shellcheck disable=SC2086 # the flags are words
            exec "$rustc" "$@" $FUZZ_RUSTFLAGS
        fi
        ;;
esac
exec "$rustc" "$@"
