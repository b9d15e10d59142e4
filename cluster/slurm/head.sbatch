#!/bin/bash
# The coordinator of a sweep as a Slurm job: one task, no GPU, running
# `sweep run SWEEP_FILE --no-local-peers` for the peers of cluster/slurm/peers.sbatch.
# See cluster/slurm/README.md.
#
# Submit from the repository root (the default Zenoh config's credentials path is relative to it),
# with the run directory on a filesystem every node mounts (the store, the checkpoints, the
# coordinator's address for the peers and the logs all live there; nothing is kept on the node):
#
#   mkdir -p /shared/runs/ablation/logs
#   sbatch --output=/shared/runs/ablation/logs/head-%j.out \
#     --export=ALL,SWEEP_FILE=sweeps/ablation.yaml,SWEEP_RUN_DIR=/shared/runs/ablation \
#     cluster/slurm/head.sbatch
#
# Environment (sbatch --export=ALL,NAME=VALUE,…):
#   SWEEP_FILE          the sweep file (required)
#   SWEEP_RUN_DIR       the run directory, on a shared filesystem (required)
#   SWEEP_BIN           the sweep binary (default: `sweep` on PATH)
#   SWEEP_ZENOH_CONFIG  the coordinator's Zenoh config, with credentials and access control
#                       (default: cluster/coordinator.json5 under the submit directory; `none`:
#                       no config, only for loopback or, with --insecure in SWEEP_RUN_ARGS, a
#                       trusted network)
#   SWEEP_LISTEN_HOST   the address to listen on (default 0.0.0.0)
#   SWEEP_PORT          the TCP port (default 7447; one port per sweep on a node)
#   SWEEP_HEAD_HOST     the name or address peers connect to (default: `hostname -f`)
#   SWEEP_NAMESPACE     the sweep's namespace (default: the sweep's name)
#   SWEEP_RUN_ARGS      more `sweep run` arguments, split on spaces (e.g. `--lease-ms 60000`);
#                       --rerun and --only act at the first start only, not after a requeue
#   SWEEP_REQUEUE       1 (default): on SIGTERM with work left, requeue this job; 0: just exit
#
# The address file: SWEEP_RUN_DIR/coordinator.addr, lines `state=running|done|failed`,
# `connect=tcp/HOST:PORT`, `namespace=NAME`, `job=ID`. The peers wait for it, connect to it,
# follow it when the head is requeued onto another node, and leave once it says done.
#
# Signals: Slurm sends the batch shell SIGTERM 60 s before the time limit (--signal=B:TERM@60);
# the shell passes it to `sweep run`, which stops handing out work, keeps what it has in its
# store and exits 143; the job then requeues itself (scontrol requeue) and, started again,
# resumes from the store. The peers ride out the gap: they reconnect. A plain `scancel` (or
# preemption by the scheduler) is not undone: the job is already cancelled, or the scheduler
# requeues it itself (PreemptMode=REQUEUE needs --requeue, set here).
#
#SBATCH --job-name=sweep-head
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --time=1-00:00:00
#SBATCH --signal=B:TERM@60
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=sweep-head-%j.out
set -uo pipefail

say() { echo "[head $(date -u +%FT%TZ) job ${SLURM_JOB_ID:-?}] $*"; }
die() { say "error: $*"; exit 2; }

[ -n "${SWEEP_FILE:-}" ] || die "SWEEP_FILE is not set (sbatch --export=ALL,SWEEP_FILE=…)"
[ -n "${SWEEP_RUN_DIR:-}" ] || die "SWEEP_RUN_DIR is not set (sbatch --export=ALL,SWEEP_RUN_DIR=…)"
bin="${SWEEP_BIN:-sweep}"
command -v "$bin" >/dev/null || die "no sweep binary $bin (set SWEEP_BIN)"
[ -f "$SWEEP_FILE" ] || die "no sweep file $SWEEP_FILE"
port="${SWEEP_PORT:-7447}"
listen_host="${SWEEP_LISTEN_HOST:-0.0.0.0}"
head_host="${SWEEP_HEAD_HOST:-$(hostname -f 2>/dev/null || hostname)}"
config="${SWEEP_ZENOH_CONFIG:-${SLURM_SUBMIT_DIR:-.}/cluster/coordinator.json5}"

# The namespace the peers must use: the sweep's name, as `sweep validate` reads it (this also
# refuses a broken sweep file before anything is served).
namespace="${SWEEP_NAMESPACE:-}"
if ! checked="$("$bin" validate "$SWEEP_FILE" 2>&1)"; then
    echo "$checked"
    die "the sweep file does not validate"
fi
if [ -z "$namespace" ]; then
    # shellcheck disable=SC2016 # the backquotes are literal
    namespace="$(sed -n 's/.*: ok: sweep `\([^`]*\)`.*/\1/p' <<<"$checked" | head -n 1)"
    [ -n "$namespace" ] || die "cannot read the sweep's name from \`sweep validate\`: set SWEEP_NAMESPACE"
fi

mkdir -p "$SWEEP_RUN_DIR" || die "cannot make $SWEEP_RUN_DIR"
addr="$SWEEP_RUN_DIR/coordinator.addr"
publish() { # STATE: write the address file atomically (peers read it at any time)
    printf 'state=%s\nconnect=tcp/%s:%s\nnamespace=%s\njob=%s\nhost=%s\n' \
        "$1" "$head_host" "$port" "$namespace" "${SLURM_JOB_ID:-}" "$(hostname)" >"$addr.tmp.$$" &&
        mv -f "$addr.tmp.$$" "$addr"
}

args=(run "$SWEEP_FILE" --no-local-peers --run-dir "$SWEEP_RUN_DIR"
      --listen "tcp/$listen_host:$port" --namespace "$namespace")
[ "$config" = none ] || args+=(--zenoh-config "$config")
# shellcheck disable=SC2206 # split on purpose
extra=(${SWEEP_RUN_ARGS:-})
# --rerun and --only act once, when the job first starts: a requeued head resumes the runs they
# made pending instead of moving their new results to the history again.
if [ "${SLURM_RESTART_COUNT:-0}" -gt 0 ]; then
    kept=()
    skip=0
    for a in ${extra[@]+"${extra[@]}"}; do
        if [ "$skip" = 1 ]; then skip=0; continue; fi
        case "$a" in
            --rerun | --only) skip=1 ;;
            --rerun=* | --only=*) ;;
            *) kept+=("$a") ;;
        esac
    done
    [ "${#kept[@]}" = "${#extra[@]}" ] || say "restart: leaving out --rerun/--only (they acted at the first start)"
    extra=(${kept[@]+"${kept[@]}"})
fi
# (The ${a[@]+…} form: bash before 4.4 calls an empty array unbound under set -u.)
args+=(${extra[@]+"${extra[@]}"})

# After SIGTERM with work left: requeue this job if it is still RUNNING, as it is when the signal
# is --signal's warning before the time limit (or `scancel --signal=TERM --batch`). A job that
# `scancel` cancelled, or that the scheduler is preempting, is no longer RUNNING: leave it be.
requeue_self() {
    [ "${SWEEP_REQUEUE:-1}" = 1 ] && [ -n "${SLURM_JOB_ID:-}" ] || return 0
    local state
    state="$(scontrol -o show job "$SLURM_JOB_ID" 2>/dev/null | grep -o 'JobState=[A-Z_]*' | head -n 1)"
    state="${state#JobState=}"
    if [ "$state" != RUNNING ]; then
        say "not requeued: the job is ${state:-gone} (cancelled, or requeued by the scheduler)"
    elif scontrol requeue "$SLURM_JOB_ID"; then
        say "requeued: the coordinator resumes from its store when the job starts again"
    else
        say "requeue failed: resubmit this job to go on"
    fi
}

term=0
pid=
# shellcheck disable=SC2317 # run by the trap
on_term() {
    term=1
    say "SIGTERM: stopping the coordinator (it keeps its store; the job resumes it)"
    [ -z "$pid" ] || kill -TERM "$pid" 2>/dev/null
}
trap on_term TERM INT

say "restart ${SLURM_RESTART_COUNT:-0} on $(hostname): serving tcp/$head_host:$port, namespace $namespace, run dir $SWEEP_RUN_DIR"
publish running || die "cannot write $addr"
"$bin" "${args[@]}" &
pid=$!
# `wait` returns early when the trap runs; wait again until the coordinator has exited.
while kill -0 "$pid" 2>/dev/null; do wait "$pid"; done
wait "$pid"
rc=$?
say "sweep run exited $rc"

case "$rc" in
    0 | 1) # All runs are over (1: some failed). The peers may leave.
        publish "done"
        exit "$rc" ;;
    130 | 143) # Stopped with work left: the store holds it.
        [ "$term" = 0 ] || requeue_self
        exit "$rc" ;;
    *) # Invalid input or the tool could not go on: not worth requeueing.
        publish failed
        exit "$rc" ;;
esac
