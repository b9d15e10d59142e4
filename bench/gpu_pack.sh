#!/usr/bin/env bash
# Builds here the binaries bench/gpu_check.sh runs, and packs them for a GPU machine that has no
# Rust toolchain, no crates and little time: the `device` tool's lent machines allow 600 s a
# command and carry 64 MiB, while a cold release GPU build takes 30-45 minutes on 2 cores. The
# check then runs them with PREBUILT=DIR instead of building (bench/README.md, "On a real GPU").
#
# Per GPU feature F: bench_step.F (the training step), trainer-tests.F (the trainer's unit tests:
# gpu_parity and the device tests), and, for `gpu` only, sweep.F (the end-to-end sweep; the
# default build). Each is stripped and xz-compressed; MANIFEST names the commit, the features
# and the toolchain, and MANIFEST.sha256 holds each binary's sha256, which gpu_check.sh verifies
# before running anything.
#
# Usage: bench/gpu_pack.sh [DIR]   (default bench/out/gpu-pack; bench/out is git-ignored)
#   FEATURES="gpu"   the GPU features to pack ("gpu gpu-spirv": another build of burn's GPU stack)
#   LOADER=1         also put Debian's Vulkan loader (libvulkan1, `apt-get download`) in DIR, for
#                    a machine whose image has none (gpu_check.sh uses it only then)
set -euo pipefail
cd "$(dirname "$0")/.."
dir="${1:-bench/out/gpu-pack}"
features="${FEATURES:-gpu}"
work="$(mktemp -d /tmp/gpu-pack.XXXXXX)"
trap 'rm -rf "$work"' EXIT
rm -rf "$dir"
mkdir -p "$dir"

# The executables a cargo invocation produced, from its JSON messages: "KIND NAME PATH" lines.
artifacts() {
    jq -r 'select(.reason == "compiler-artifact" and .executable != null)
        | "\(if .profile.test then "test" else .target.kind[0] end) \(.target.name) \(.executable)"'
}
pack() { # LIST KIND TARGET NAME: strip a copy of LIST's KIND TARGET, compress it, record its sha256
    local list="$1" kind="$2" target="$3" name="$4" source
    source="$(awk -v kind="$kind" -v target="$target" '$1 == kind && $2 == target {print $3}' "$list")"
    [ -n "$source" ] || {
        echo "gpu pack: cargo built no $kind $target; it built: $(cut -d' ' -f1,2 "$list" | paste -sd,)" >&2
        exit 1
    }
    cp "$source" "$work/$name"
    strip "$work/$name"
    (cd "$work" && sha256sum "$name") >>"$dir/MANIFEST.sha256"
    xz -6 -T0 -c "$work/$name" >"$dir/$name.xz"
    echo "gpu pack: $name: $(du -h "$work/$name" | cut -f1) stripped, $(du -h "$dir/$name.xz" | cut -f1) packed"
    rm "$work/$name"
}

for feature in $features; do
    # Both packages in both builds, so that cargo resolves the same features for the shared
    # dependencies and the test build reuses the first build's burn stack.
    select=(-p trainer -p coordinator --features "coordinator/$feature")
    echo "gpu pack: building for feature $feature"
    cargo build --release --locked "${select[@]}" --bin sweep --example bench_step \
        --message-format=json-render-diagnostics | artifacts >"$work/build.$feature"
    cargo test --release --locked --no-run "${select[@]}" --lib \
        --message-format=json-render-diagnostics | artifacts >"$work/test.$feature"
    pack "$work/build.$feature" example bench_step "bench_step.$feature"
    pack "$work/test.$feature" test trainer "trainer-tests.$feature"
    [ "$feature" != gpu ] || pack "$work/build.$feature" bin sweep "sweep.$feature"
done

if [ "${LOADER:-0}" = 1 ]; then
    mkdir -p "$dir/loader"
    (cd "$dir/loader" && apt-get download -q libvulkan1)
    echo "gpu pack: loader: $(ls "$dir/loader")"
fi

commit="$(git rev-parse HEAD)"
git diff --quiet HEAD -- . ':!bench/out' || commit="$commit (with uncommitted changes)"
{
    echo "commit $commit"
    echo "features $features"
    echo "built $(date -u +%FT%TZ) on $(hostname): $(rustc --version), glibc $(ldd --version | head -1 | awk '{print $NF}')"
} >"$dir/MANIFEST"
cat "$dir/MANIFEST"
echo "gpu pack: $dir: $(du -sh "$dir" | cut -f1) in all (the device tool carries 64 MiB)"
