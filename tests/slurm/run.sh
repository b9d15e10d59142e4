#!/usr/bin/env bash
# shellcheck disable=SC2015 # `A && B || fail`: fail when either is false, as meant
# The Slurm test: a real single-node Slurm (Debian's slurm-wlm and munge, installed when missing,
# started here without systemd, everything under a temporary folder) runs a sweep with the jobs of
# cluster/slurm/ as they ship: the coordinator by head.sbatch, the trainer and evaluator by
# peers.sbatch arrays.
#   1. GPU slots: peers.sbatch on two (fake) allocated GPUs asks for vulkan:0,vulkan:1, on none cpu.
#   2. reference: the sweep uninterrupted.
#   3. preempted: the sweep again in a fresh run directory, its trainer task interrupted twice
#      mid-training: first `scancel --signal=TERM --batch` (what --signal=B:TERM@… sends before a
#      time limit): the peer checkpoints and exits, the task requeues itself and comes back; then
#      a real preemption (an urgent job of a higher-tier partition, PreemptMode=REQUEUE): Slurm
#      sends SIGTERM, the peer checkpoints, Slurm requeues the task. Each time the next attempt
#      resumes from the interruption's checkpoint (the coordinator's and the task's logs say so).
#      Then the head job gets the time-limit warning too: the coordinator exits, the job requeues
#      itself, and the coordinator resumes from its store; the peers reconnect.
#   4. the two sweeps' runs, scores and validation exports are equal byte for byte, their curves
#      at every step both hold, their checkpoints tensor by tensor (bench/checkpoint_diff.py,
#      where python3 is).
# Every wait is bounded; daemons and jobs are stopped at exit. Run as root.
#
# Usage: tests/slurm/run.sh [SWEEP_BINARY]   (default target/debug/sweep; KEEP=1 keeps the folder)
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="$(realpath "${1:-$repo/target/debug/sweep}")"
sweep_file="$repo/tests/slurm/preempt.yaml"
t0=$(date +%s)
phase_start=$t0
phase() { # NAME: ends the running phase with its elapsed seconds
    local now
    now=$(date +%s)
    echo "slurm test: $1: $((now - phase_start)) s"
    phase_start=$now
}
fail() {
    echo "slurm test: FAILED: $*" >&2
    dump_logs >&2
    exit 1
}

[ "$(id -u)" = 0 ] || { echo "slurm test: run as root (it starts munged, slurmctld and slurmd)" >&2; exit 2; }
[ -x "$bin" ] || { echo "slurm test: no sweep binary $bin" >&2; exit 2; }

# --- Install ------------------------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
    echo "slurm test: installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi
echo "slurm test: $(slurmctld -V), $(munged -V 2>&1 | head -n 1)"
phase install

# --- A private single-node cluster --------------------------------------------------------------
work="$(mktemp -d /tmp/sweep-slurm.XXXXXX)"
chmod 755 "$work" # munged wants the socket's folder reachable by all
export SLURM_CONF="$work/etc/slurm.conf"
unset SLURM_JOB_ID SLURM_ARRAY_JOB_ID SLURM_ARRAY_TASK_ID
mkdir -p "$work"/{etc,state,spool,log,munge,munge-key,runs}
chmod 700 "$work/munge-key"
chmod 755 "$work/munge"

dump_logs() {
    [ -d "$work" ] || return 0
    echo "---- jobs"
    squeue -a 2>&1 | head -n 20 || true
    for f in "$work"/runs/*/logs/* "$work"/log/slurmctld.log "$work"/log/slurmd.log; do
        [ -f "$f" ] || continue
        echo "---- $f (last 40 lines)"
        tail -n 40 "$f"
    done
}

stop_all() {
    local rc=$?
    set +e
    trap - EXIT INT TERM
    if [ -S "$work/munge/munge.socket" ] && [ -f "$work/slurmctld.pid" ]; then
        # Cancel every job (signals reach the whole job, batch shell included) and let it end.
        scancel --quiet --user=root 2>/dev/null
        for _ in $(seq 1 40); do
            [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break
            sleep 1
        done
    fi
    for d in slurmd slurmctld; do
        [ -f "$work/$d.pid" ] && kill -TERM "$(cat "$work/$d.pid")" 2>/dev/null
    done
    sleep 1
    [ -S "$work/munge/munge.socket" ] && munged --stop --socket="$work/munge/munge.socket" >/dev/null 2>&1
    # Whatever outlived that (a job's process, a slurmstepd): every process started from this
    # script has this cluster's SLURM_CONF in its environment.
    for p in /proc/[0-9]*; do
        pid="${p#/proc/}"
        [ "$pid" != $$ ] && [ "$pid" != "$BASHPID" ] || continue
        tr '\0' '\n' 2>/dev/null <"$p/environ" | grep -qx "SLURM_CONF=$SLURM_CONF" || continue
        echo "slurm test: killing leftover process $pid: $(tr '\0' ' ' 2>/dev/null <"$p/cmdline")"
        kill -KILL "$pid" 2>/dev/null
    done
    if [ "${KEEP:-0}" = 1 ]; then
        echo "slurm test: kept $work"
    else
        rm -rf "$work"
    fi
    exit "$rc"
}
trap stop_all EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

free_port() { # a TCP port nothing listens on, in 20000-39999
    local p
    while :; do
        p=$((20000 + RANDOM % 20000))
        (exec 3<>"/dev/tcp/127.0.0.1/$p") 2>/dev/null || { echo "$p"; return; }
    done
}

dd if=/dev/urandom of="$work/munge-key/munge.key" bs=128 count=1 status=none
chmod 600 "$work/munge-key/munge.key"
munged --key-file="$work/munge-key/munge.key" --socket="$work/munge/munge.socket" \
    --pid-file="$work/munge/munged.pid" --log-file="$work/log/munged.log" \
    --seed-file="$work/munge/munged.seed" || fail "munged did not start"

node="$(hostname -s)"
cpus=4 # more than this machine's 2 cores: the head, a trainer and an evaluator run at once
# Two fake GPUs for the GRES check: Slurm wants character devices, any will do.
ln -s /dev/null "$work/gpu0"
ln -s /dev/zero "$work/gpu1"
cat >"$work/etc/slurm.conf" <<EOF
ClusterName=sweeptest
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$(free_port)
SlurmdPort=$(free_port)
AuthType=auth/munge
CredType=cred/munge
# cred_expire: a requeued job waits this long before it may start again (default 120 s).
AuthInfo=socket=$work/munge/munge.socket,cred_expire=10
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
# No cgroups in a container: track processes by /proc, bind no tasks.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$work/log/jobcomp.txt
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2,bf_interval=2
# Jobs of a higher PriorityTier partition preempt those of a REQUEUE one, which Slurm requeues.
PreemptType=preempt/partition_prio
PreemptMode=REQUEUE
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
JobRequeue=1
KillWait=30
MinJobAge=3600
# The node declares $cpus CPUs whatever the machine has.
SlurmdParameters=config_overrides
GresTypes=gpu
NodeName=$node NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=4000 Gres=gpu:2 State=UNKNOWN
PartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP PriorityTier=1 PreemptMode=OFF
PartitionName=scavenger Nodes=ALL MaxTime=INFINITE State=UP PriorityTier=1 PreemptMode=REQUEUE
PartitionName=urgent Nodes=ALL MaxTime=INFINITE State=UP PriorityTier=2 PreemptMode=OFF
EOF
echo "NodeName=$node Name=gpu File=$work/gpu[0-1]" >"$work/etc/gres.conf"
slurmctld -f "$SLURM_CONF" || fail "slurmctld did not start"
slurmd -f "$SLURM_CONF" || fail "slurmd did not start"
for i in $(seq 1 60); do
    state="$(sinfo -h -n "$node" -o %t 2>/dev/null || true)"
    [ "$state" = idle ] && break
    [ "$i" -lt 60 ] || fail "the node is not idle after 60 s (state: ${state:-none})"
    sleep 1
done
phase "slurm up (node $node idle)"

# --- Helpers ------------------------------------------------------------------------------------
job_field() { # JOB FIELD: a field of `scontrol show job` (first task of an array)
    scontrol -o show job "$1" 2>/dev/null | head -n 1 | grep -o "\b$2=[^ ]*" | head -n 1 | cut -d= -f2-
}
wait_gone() { # SECONDS JOB...: wait until none of the jobs is pending or running
    local limit=$1 i
    shift
    for i in $(seq 1 "$limit"); do
        [ -z "$(squeue -h -j "$(IFS=,; echo "$*")" -o %i 2>/dev/null)" ] && return 0
        sleep 1
    done
    fail "jobs $* still queued or running after $limit s"
}
expect_completed() { # JOB NAME: the job (every task) ended COMPLETED with exit code 0
    local line
    while read -r line; do
        [[ "$line" == *"JobState=COMPLETED"* && "$line" == *" ExitCode=0:0"* ]] ||
            fail "$2 did not complete cleanly: $(grep -o 'JobId=[^ ]*\|JobState=[^ ]*\|ExitCode=[^ ]*\|Restarts=[^ ]*' <<<"$line" | tr '\n' ' ')"
    done < <(scontrol -o show job "$1")
}

# Submits the sweep in run directory NAME: sets head, trainer and evaluator (job ids).
submit_sweep() {
    local dir="$work/runs/$1" port
    mkdir -p "$dir/logs" # sbatch does not make the log folder
    port=$(free_port)
    export SWEEP_BIN="$bin" SWEEP_RUN_DIR="$dir"
    head=$(SWEEP_FILE="$sweep_file" SWEEP_ZENOH_CONFIG=none SWEEP_LISTEN_HOST=127.0.0.1 \
        SWEEP_HEAD_HOST=127.0.0.1 SWEEP_PORT=$port SWEEP_RUN_ARGS="--progress-every 2" \
        sbatch --parsable --cpus-per-task=1 --output="$dir/logs/head-%j.out" \
        "$repo/cluster/slurm/head.sbatch") || fail "sbatch head.sbatch"
    trainer=$(SWEEP_ROLE=trainer SWEEP_PEER_ARGS=-v sbatch --parsable --array=0 --cpus-per-task=1 \
        --partition=scavenger \
        --job-name=sweep-trainer --dependency="after:$head" --output="$dir/logs/%x-%A_%a.out" \
        "$repo/cluster/slurm/peers.sbatch") || fail "sbatch peers.sbatch (trainer)"
    evaluator=$(SWEEP_ROLE=evaluator sbatch --parsable --array=0 --cpus-per-task=1 \
        --job-name=sweep-evaluator --dependency="after:$head" --output="$dir/logs/%x-%A_%a.out" \
        "$repo/cluster/slurm/peers.sbatch") || fail "sbatch peers.sbatch (evaluator)"
    echo "slurm test: $1: head job $head, trainer array $trainer, evaluator array $evaluator (port $port)"
}

# --- 1. One slot per allocated GPU --------------------------------------------------------------
for gres in gpu:2 none; do
    out="$work/log/dry-$gres.out"
    opts=()
    [ "$gres" = none ] || opts=(--gres="$gres")
    SWEEP_DRY_RUN=1 SWEEP_BIN="$bin" timeout 60 sbatch --wait --quiet "${opts[@]}" \
        --cpus-per-task=1 --output="$out" "$repo/cluster/slurm/peers.sbatch" ||
        fail "the dry-run peer job with --gres $gres failed: $(cat "$out" 2>/dev/null)"
    want="--device vulkan:0,vulkan:1"
    [ "$gres" = none ] && want="--device cpu"
    grep -q -- "$want" "$out" || fail "--gres $gres: expected $want, got: $(cat "$out")"
    echo "slurm test: --gres $gres: $(cat "$out")"
done
phase "GPU slots"

# --- 2. Reference: uninterrupted ----------------------------------------------------------------
submit_sweep reference
wait_gone 600 "$head" "$trainer" "$evaluator"
expect_completed "$head" "the reference head job"
expect_completed "$trainer" "the reference trainer"
expect_completed "$evaluator" "the reference evaluator"
grep -q '^state=done' "$work/runs/reference/coordinator.addr" || fail "the reference head did not write state=done"
phase "reference sweep"

# --- 3. Preempted twice: by the time-limit warning and by the scheduler ------------------------
submit_sweep preempted
dir="$work/runs/preempted"
task="${trainer}_0"
log="$dir/logs/sweep-trainer-${task}.out"
status_json() { "$bin" status "$dir" --format json 2>/dev/null || true; }
count() { grep -o "\"$1\": [0-9]*" | head -n 1 | grep -o '[0-9]*$' || echo 0; }
wait_checkpoints() { # N: the run trains and has stored N checkpoints (every 10 steps of 160)
    local i s
    for i in $(seq 1 300); do
        s="$(status_json)"
        [ "$(count "done" <<<"$s")" = 0 ] && [ "$(count trained <<<"$s")" = 0 ] ||
            fail "the run finished training before the test could interrupt it"
        [ "$(count training <<<"$s")" -ge 1 ] && [ "$(count checkpoints <<<"$s")" -ge "$1" ] && return 0
        sleep 1
    done
    fail "the run has not trained with $1 stored checkpoints after 300 s"
}
wait_peer_exit() { # N SINCE: the trainer task's log shows its N-th peer exit; prints the seconds
    local i
    for i in $(seq 1 120); do
        [ "$(grep -c 'sweep peer exited' "$log")" -ge "$1" ] && break
        [ "$i" -lt 120 ] || fail "the trainer peer did not exit within 120 s of SIGTERM"
        sleep 0.5
    done
    grep 'sweep peer exited' "$log" | sed -n "${1}p" | grep -q 'exited 143$' ||
        fail "the trainer peer did not exit 143 on SIGTERM: $(grep 'sweep peer exited' "$log" | sed -n "${1}p")"
    echo "slurm test: the trainer peer exited 143, $(($(date +%s) - $2)) s after SIGTERM"
}
wait_restarted() { # N: the trainer task was requeued N times and runs again
    local i
    for i in $(seq 1 180); do
        [ "$(job_field "$task" Restarts)" = "$1" ] && [ "$(job_field "$task" JobState)" = RUNNING ] &&
            grep -q "restart $1 on" "$log" && break
        [ "$i" -lt 180 ] || fail "trainer task $task was not requeued and started again within 180 s (state $(job_field "$task" JobState), restarts $(job_field "$task" Restarts))"
        sleep 1
    done
    echo "slurm test: trainer task $task is back: $(scontrol -o show job "$task" | grep -o 'JobState=[^ ]*\|Restarts=[^ ]*\|Requeue=[^ ]*\|Partition=[^ ]*' | tr '\n' ' ')"
}

# a. The warning Slurm sends before a time limit (--signal=B:TERM@120): SIGTERM to the batch
#    shell of a RUNNING task. The shell stops the peer (which checkpoints) and requeues the task.
wait_checkpoints 3
sleep 2 # between two checkpoints
[ "$(job_field "$task" JobState)" = RUNNING ] || fail "trainer task $task is not running"
echo "slurm test: scancel --signal=TERM --batch $task at $(count checkpoints <<<"$(status_json)") stored checkpoints"
at=$(date +%s)
scancel --signal=TERM --batch "$task"
wait_peer_exit 1 "$at"
grep -q 'requeued: ' "$log" || fail "the trainer task did not requeue itself"
wait_restarted 1

# b. Preemption by the scheduler: an urgent job needs two of the node's four CPUs while the head,
#    the trainer and the evaluator hold three; only the trainer's partition may be preempted
#    (PreemptMode=REQUEUE). Slurm sends SIGTERM to the whole job, then requeues it itself.
wait_checkpoints 9
sleep 1
echo "slurm test: preempting $task by an urgent job at $(count checkpoints <<<"$(status_json)") stored checkpoints"
at=$(date +%s)
urgent=$(sbatch --parsable --partition=urgent --cpus-per-task=2 --output="$dir/logs/urgent-%j.out" \
    --wrap 'sleep 2') || fail "sbatch the urgent job"
wait_peer_exit 2 "$at"
grep -q 'DUE TO PREEMPTION' "$log" || fail "the trainer task's log does not show its preemption"
wait_restarted 2

# c. The head's turn: the time-limit warning to the coordinator job. `sweep run` stops, keeping
#    its store; the job requeues itself and the coordinator resumes from the store, on the same
#    address: the peers reconnect.
wait_checkpoints 12
echo "slurm test: scancel --signal=TERM --batch $head (the coordinator) at $(count checkpoints <<<"$(status_json)") stored checkpoints"
head_out="$dir/logs/head-$head.out"
scancel --signal=TERM --batch "$head"
for i in $(seq 1 180); do
    [ "$(job_field "$head" Restarts)" = 1 ] && [ "$(job_field "$head" JobState)" = RUNNING ] &&
        grep -q 'restart 1 on' "$head_out" && break
    [ "$i" -lt 180 ] || fail "the head job was not requeued and started again within 180 s"
    sleep 1
done
grep -q 'sweep run exited 143' "$head_out" || fail "the coordinator did not exit 143 on SIGTERM"
echo "slurm test: head job $head is back: $(scontrol -o show job "$head" | grep -o 'JobState=[^ ]*\|Restarts=[^ ]*' | tr '\n' ' ')"

wait_gone 600 "$head" "$trainer" "$evaluator" "$urgent"
expect_completed "$head" "the preempted sweep's head job"
[ "$(job_field "$head" Restarts)" = 1 ] || fail "the head job restarted $(job_field "$head" Restarts) times, not once"
expect_completed "$trainer" "the preempted trainer"
expect_completed "$evaluator" "the preempted sweep's evaluator"
[ "$(job_field "$task" Restarts)" = 2 ] || fail "trainer task $task restarted $(job_field "$task" Restarts) times, not twice"
phase "preempted sweep"

# --- 4. The logs say what happened, and the results are the same -------------------------------
head_log="$dir/sweep.log"
steps=()
for n in 1 2; do
    s="$(grep -o "attempt $n failed/interrupted: peer stopping; checkpoint at step [0-9]*" "$head_log" | grep -o '[0-9]*$' || true)"
    [ -n "$s" ] && [ "$s" -gt 0 ] ||
        fail "the coordinator's log does not show attempt $n interrupted with a checkpoint"
    grep -q "attempt $((n + 1)) to peer" "$head_log" || fail "the coordinator's log does not show attempt $((n + 1))"
    grep -q "training resume=Some($s)" "$log" ||
        fail "the requeued trainer did not resume attempt $((n + 1)) from the checkpoint at step $s"
    steps+=("$s")
done
step="${steps[0]}"
echo "slurm test: coordinator log (sweep.log):"
[ "$(grep -c 'store opened' "$head_log")" = 2 ] ||
    fail "the coordinator's log does not show it opening its store twice (start, and resume after requeue)"
grep -E 'peer stopping|attempt [0-9]+ to peer [0-9a-f]+ kind="assign"|trained: |store opened|SIGTERM received' "$head_log" |
    grep -v 'target [0-9]' | sed -E 's/^([^ ]*) .*(coordinator::serve|run_cmds): /    \1 /'
echo "slurm test: head job log (head-$head.out):"
grep -E '^\[head|\*\*\*' "$head_out" | sed 's/^/    /'
echo "slurm test: trainer task log (sweep-trainer-${task}.out):"
grep -E '^\[peer|resume=|\*\*\*|abandoning' "$log" | sed -E 's/^([0-9TZ:.-]*) .*trainer::peer: /    \1 /; s/^\[/    [/; s/^slurmstepd/    slurmstepd/'
echo "slurm test: scontrol: $(scontrol -o show job "$task" | grep -o 'JobId=[^ ]*\|ArrayJobId=[^ ]*\|ArrayTaskId=[^ ]*\|JobState=[^ ]*\|Requeue=[^ ]*\|Restarts=[^ ]*\|ExitCode=[^ ]*' | tr '\n' ' ')"

same=0
for side in reference preempted; do
    "$bin" export "$work/runs/$side" --out "$work/export-$side" >/dev/null || fail "sweep export $side"
done
for f in runs.csv scores.csv validation.csv; do
    if cmp -s "$work/export-reference/$f" "$work/export-preempted/$f"; then
        echo "slurm test: same $f ($(($(wc -l <"$work/export-reference/$f") - 1)) rows)"
    else
        diff -u "$work/export-reference/$f" "$work/export-preempted/$f" | head -n 20
        same=1
        echo "slurm test: DIFFERENT $f"
    fi
done
# Curves are sampled when progress is published (at most twice a second), so which steps they
# hold depends on timing: compare the values at the steps both hold.
curves="$(awk -F, -v from="$step" 'NR == FNR { if (FNR > 1) ref[$1 FS $3 FS $4] = $5; next }
    FNR > 1 && ($1 FS $3 FS $4) in ref { n++; if ($3 > from) after++; if ((ref[$1 FS $3 FS $4] "") != ($5 "")) bad++ }
    END { printf "%d %d %d", n, after, bad }' "$work/export-reference/curves.csv" "$work/export-preempted/curves.csv")"
read -r common after bad <<<"$curves"
if [ "$bad" = 0 ] && [ "$after" -gt 0 ]; then
    echo "slurm test: same curves.csv values at the $common (step, term) points both hold ($after past step $step)"
else
    same=1
    echo "slurm test: DIFFERENT curves.csv: $bad of $common common points differ ($after past step $step)"
fi
[ "$same" = 0 ] || fail "the preempted sweep's results differ from the uninterrupted one's"
if command -v python3 >/dev/null; then
    # The preempted run has one checkpoint more (where it was stopped); every other one must be
    # equal tensor by tensor.
    out="$(python3 "$repo/bench/checkpoint_diff.py" "$work/runs/reference" "$work/runs/preempted" || true)"
    others="$(grep '^DIFFERENT' <<<"$out" | grep -v '^DIFFERENT: different checkpoints: [0-9]* vs [0-9]* (by spec and step)$' || true)"
    summary="$(tail -n 1 <<<"$out")"
    [ -z "$others" ] && [[ "$summary" == *"tensors compared: "[1-9]* ]] ||
        fail "the checkpoints differ: $out"
    echo "slurm test: $summary"
else
    echo "slurm test: no python3: checkpoints not compared"
fi
phase "comparison"
echo "slurm test: passed in $(($(date +%s) - t0)) s"
