#!/bin/bash
# The peers of a sweep as a Slurm job array: each array task is one `sweep peer` with one slot
# per GPU Slurm allocates it (--gres=gpu:N gives --device vulkan:0,…,vulkan:N-1; no GPU gives
# --device cpu), connecting to the coordinator of cluster/slurm/head.sbatch through the address
# file it writes on the shared run directory. See cluster/slurm/README.md.
#
#   head=$(sbatch --parsable … cluster/slurm/head.sbatch)
#   sbatch --array=0-7 --gres=gpu:1 --dependency=after:$head --job-name=sweep-trainer \
#     --output=/shared/runs/ablation/logs/%x-%A_%a.out \
#     --export=ALL,SWEEP_ROLE=trainer,SWEEP_RUN_DIR=/shared/runs/ablation,SWEEP_ZENOH_CONFIG=cluster/trainer.json5 \
#     cluster/slurm/peers.sbatch
#
# Environment (sbatch --export=ALL,NAME=VALUE,…):
#   SWEEP_ROLE          trainer (default) or evaluator
#   SWEEP_RUN_DIR       the sweep's run directory, where the head writes coordinator.addr
#                       (required; on a shared filesystem)
#   SWEEP_BIN           the sweep binary (default: `sweep` on PATH)
#   SWEEP_ZENOH_CONFIG  this role's Zenoh client config with its credentials (cluster/README.md;
#                       default: none, for a coordinator without credentials). Its
#                       connect.endpoints are replaced by the address file's.
#   SWEEP_DEVICE        override the device list (e.g. `vulkan:auto`, or `vulkan:2,vulkan:3` on a
#                       cluster whose jobs see every GPU of the node)
#   SWEEP_SLOTS         slots on one device (default 1; only without a device list)
#   SWEEP_DATA_ROOT     where real datasets live (passed as --data-root)
#   SWEEP_PEER_ARGS     more `sweep peer` arguments, split on spaces
#   SWEEP_HEAD_WAIT     seconds to wait for the address file (default 1800)
#   SWEEP_REQUEUE       1 (default): on SIGTERM with work left, requeue this task; 0: just exit
#   SWEEP_DRY_RUN       1: print the `sweep peer` command line and exit 0
#
# Signals: Slurm sends the batch shell SIGTERM 120 s before the time limit (--signal=B:TERM@120);
# the shell passes it to `sweep peer`, whose running attempt checkpoints where it is, uploads the
# checkpoint and reports itself interrupted (exit 143); the coordinator hands the run to the next
# trainer, which resumes from that checkpoint. This task then requeues itself (scontrol requeue):
# it comes back when the scheduler has room, as a new peer. A plain `scancel` is not undone, and
# a scheduler preemption with PreemptMode=REQUEUE requeues the task itself (--requeue, set here);
# either way the peer gets SIGTERM (on preemption, when the GraceTime is over) and has the site's
# KillWait (default 30 s) to checkpoint before SIGKILL. The peer runs in the batch step, not under
# srun, so that these signals reach this shell (see README.md).
#
#SBATCH --job-name=sweep-peer
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --time=12:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=%x-%A_%a.out
set -uo pipefail

task="${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-?}}_${SLURM_ARRAY_TASK_ID:-0}"
say() { echo "[peer $(date -u +%FT%TZ) task $task] $*"; }
die() { say "error: $*"; exit 2; }

role="${SWEEP_ROLE:-trainer}"
case "$role" in trainer | evaluator) ;; *) die "SWEEP_ROLE must be trainer or evaluator, not $role" ;; esac
bin="${SWEEP_BIN:-sweep}"

# One slot per allocated GPU. Slurm numbers a job's GPUs from 0 in CUDA_VISIBLE_DEVICES (with
# ConstrainDevices=yes the job sees only those, and Vulkan enumerates only those), so N GPUs are
# vulkan:0..N-1. SLURM_JOB_GPUS holds the node's indices of the same GPUs.
gpus="${CUDA_VISIBLE_DEVICES:-${SLURM_JOB_GPUS:-}}"
[ "$gpus" != NoDevFiles ] || gpus=
if [ -n "${SWEEP_DEVICE:-}" ]; then
    device="$SWEEP_DEVICE"
elif [ -n "$gpus" ]; then
    IFS=, read -r -a ids <<<"$gpus"
    device=
    for i in "${!ids[@]}"; do device+="${device:+,}vulkan:$i"; done
else
    device=cpu
fi

args=(peer --role "$role" --device "$device")
[[ "$device" == *,* || -z "${SWEEP_SLOTS:-}" ]] || args+=(--slots "$SWEEP_SLOTS")
[ -z "${SWEEP_ZENOH_CONFIG:-}" ] || [ "$SWEEP_ZENOH_CONFIG" = none ] || args+=(--zenoh-config "$SWEEP_ZENOH_CONFIG")
[ -z "${SWEEP_DATA_ROOT:-}" ] || args+=(--data-root "$SWEEP_DATA_ROOT")
# shellcheck disable=SC2206 # split on purpose
[ -z "${SWEEP_PEER_ARGS:-}" ] || args+=($SWEEP_PEER_ARGS)

if [ "${SWEEP_DRY_RUN:-0}" = 1 ]; then
    echo "$bin ${args[*]} --connect <head> --namespace <sweep>"
    exit 0
fi
[ -n "${SWEEP_RUN_DIR:-}" ] || die "SWEEP_RUN_DIR is not set (sbatch --export=ALL,SWEEP_RUN_DIR=…)"
command -v "$bin" >/dev/null || die "no sweep binary $bin (set SWEEP_BIN)"
addr="$SWEEP_RUN_DIR/coordinator.addr"
field() { sed -n "s/^$1=//p" "$addr" 2>/dev/null | head -n 1; }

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
        say "requeued: this task comes back as a new peer; its attempt resumes from the checkpoint"
    else
        say "requeue failed: resubmit this job to go on"
    fi
}

term=0
pid=
# shellcheck disable=SC2317 # run by the trap
on_term() {
    term=1
    say "SIGTERM: the peer checkpoints its attempt and leaves"
    [ -z "$pid" ] || kill -TERM "$pid" 2>/dev/null
}
trap on_term TERM INT

# Wait for the head's address (the head job may still be starting).
waited=0
until [ -s "$addr" ] && [ -n "$(field connect)" ]; do
    [ "$term" = 0 ] || exit 143
    [ "$waited" -lt "${SWEEP_HEAD_WAIT:-1800}" ] || die "no coordinator address in $addr after ${waited}s"
    sleep 5 & wait $!
    waited=$((waited + 5))
done

say "restart ${SLURM_RESTART_COUNT:-0} on $(hostname): $role, --device $device"
rc=0
while :; do
    state="$(field state)"
    case "$state" in
        done) say "the sweep is over"; exit 0 ;;
        failed) say "the coordinator failed (see its log)"; exit 1 ;;
    esac
    connect="$(field connect)"
    namespace="$(field namespace)"
    say "connecting to $connect, namespace $namespace"
    "$bin" "${args[@]}" --connect "$connect" --namespace "$namespace" &
    pid=$!
    moved=0
    # Watch the peer every second and the address file every 15 s while the peer works: the head
    # may be requeued onto another node, or be over.
    ticks=0
    while kill -0 "$pid" 2>/dev/null; do
        sleep 1 & wait $!
        [ "$term" = 0 ] || break
        ticks=$((ticks + 1))
        [ $((ticks % 15)) = 0 ] || continue
        if [ "$(field connect)" != "$connect" ] || [ "$(field state)" != running ]; then
            say "the coordinator moved or finished: stopping this peer ($(field state) $(field connect))"
            moved=1
            kill -TERM "$pid" 2>/dev/null
            break
        fi
    done
    # `wait` returns early when the trap runs; wait again until the peer has exited.
    while kill -0 "$pid" 2>/dev/null; do wait "$pid"; done
    wait "$pid"
    rc=$?
    pid=
    say "sweep peer exited $rc"
    if [ "$term" = 1 ] || [ "$moved" = 0 ]; then break; fi
done

[ "$term" = 0 ] || [ "$rc" != 143 ] || requeue_self
exit "$rc"
