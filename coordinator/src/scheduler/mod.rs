//! The scheduler: a pure, synchronous state machine that decides who runs what. No clock, no
//! network, no files: the driver feeds it [`Event`]s with the time they happened
//! ([`Scheduler::step`]) and carries out the [`Action`]s it returns (reply, persist, log). Time
//! is the `now_ms` of each step, a logical clock in milliseconds; a [`Event::Tick`] is a step
//! that carries only the time, so leases and backoffs are scripted in tests like any message.
//!
//! # Life of a run
//!
//! ```text
//!            ┌───────────── retry after backoff ──────────────┐
//!            ▼                                                 │
//!  ──▶ pending ──assign (attempt n, lease)──▶ training ──lost / lease expired / failed
//!                                               │  │           (retryable, tries left)
//!                                               │  └── failed, not retryable or
//!                                               │      max_failures used ───────▶ failed
//!                                               │ RunFinished (final checkpoint)
//!                                               ▼
//!                                            trained ──first evaluation attempt──▶ evaluating
//!                                                                                     │
//!                                   every target scored ◀─────────────────────────────┘
//!                                               ▼
//!                                             done
//! ```
//!
//! A trained run has one evaluation task per target domain of its spec for its final checkpoint,
//! and, when training validated it and the best-validated checkpoint is not the final one, one
//! more per target for that best checkpoint. Each task has its own work id ([`eval_task_id`]:
//! UUID v5 of the run id, the target index and the checkpoint kind) and its own attempts; tasks
//! are numbered by their *evaluation slot*: the target index for the final checkpoint's, the
//! number of targets plus the target index for the best's. A task
//! lives like training does (pending ⇄ running, with backoff); a task that gives up fails its
//! run, and the run's other running evaluation attempts are cancelled.
//!
//! # Fencing
//!
//! Every attempt has a lease of `lease_ms`, renewed by progress and stored checkpoints. An
//! attempt whose lease expires, whose peer disappears (the peer's liveliness token stands for all
//! its attempts: [`Event::PeerGone`]), or that reports a failure is fenced: every later message
//! quoting it gets a `Refusal { kind: StaleAttempt }` and changes nothing. The work goes back to
//! pending to resume from its latest checkpoint, after a backoff that doubles per counted
//! failure. Attempt numbers only grow, also across a coordinator restart
//! ([`Scheduler::restore`]), so a peer from before a restart is fenced too.
//!
//! # Determinism
//!
//! The same events at the same times give the same actions: pending work is handed out in run
//! index order (targets in order within a run), and every map iterated is ordered.
//!
//! Not here: sockets, SQLite, the artifact store's bytes. See [`crate::store`] for persistence.

mod record;
#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet, HashMap};

use protocol::run::{Domain, RealDataset};
use protocol::{
    Assignment, Attempt, CheckpointKind, CheckpointRef, Device, EvalResult, EvalTask, Id, Message,
    PeerHello, Refusal, RefusalKind, Role, RunFailed, RunFinished, Welcome, Work, WorkRequest,
};
use uuid::Uuid;

use spec::{Run, TrainOn};

pub use record::{
    Action, AttemptOutcome, Event, Level, Record, RunStatus, Snapshot, StoredAttempt,
    StoredCheckpoint, StoredMetric, StoredRun,
};

/// The knobs of the scheduler.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Config {
    /// The sweep's name, sent in `Welcome`.
    pub sweep: String,
    /// This coordinator process's id, sent in `Welcome` so peers notice a restart.
    pub coordinator: Id,
    /// How long an attempt may go without renewal before it is fenced.
    pub lease_ms: u64,
    /// Failed attempts (those that count, see [`AttemptOutcome::counts_as_failure`]) after which
    /// a run or evaluation task gives up.
    pub max_failures: u32,
    /// Backoff after the first counted failure; it doubles with each further one.
    pub backoff_ms: u64,
    /// The most a backoff grows to.
    pub backoff_max_ms: u64,
    /// What `Work::Idle` tells a peer to wait.
    pub idle_retry_ms: u64,
    /// Which trainers may train (the sweep's `train_on`).
    pub train_on: TrainOn,
}

impl Config {
    /// A config with the default timings: 30 s lease, 3 tries, backoff 1 s doubling to 60 s,
    /// peers idle for 1 s.
    #[must_use]
    pub fn new(sweep: impl Into<String>, coordinator: Id) -> Config {
        Config {
            sweep: sweep.into(),
            coordinator,
            lease_ms: 30_000,
            max_failures: 3,
            backoff_ms: 1_000,
            backoff_max_ms: 60_000,
            idle_retry_ms: 1_000,
            train_on: TrainOn::Any,
        }
    }

    /// The wait after the `failures`-th counted failure: `backoff_ms · 2^(failures-1)`, capped.
    #[must_use]
    pub fn backoff(&self, failures: u32) -> u64 {
        let doublings = failures.saturating_sub(1).min(40);
        self.backoff_ms.saturating_mul(1u64 << doublings).min(self.backoff_max_ms)
    }
}

/// The work id of the evaluation of `run`'s `kind` checkpoint on its target `target_index`: a
/// UUID v5 in the run's id as namespace, so it is the same on every coordinator and after
/// restarts.
#[must_use]
pub fn eval_task_id(run: Id, target_index: u32, kind: CheckpointKind) -> Id {
    let name = match kind {
        CheckpointKind::Final => format!("eval/{target_index}"),
        CheckpointKind::Best => format!("eval-best/{target_index}"),
    };
    Id::from(Uuid::new_v5(&run.uuid(), name.as_bytes()))
}

/// Why a snapshot could not be restored.
#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    /// The store says the run was trained but holds no final checkpoint for it.
    #[error("run {run} is {status} in the store but has no final checkpoint")]
    MissingCheckpoint {
        /// The run.
        run: Id,
        /// Its stored status.
        status: &'static str,
    },
    /// A stored score names a target the run does not have.
    #[error(
        "the store has a score of run {run} on target {target_index}, but it has {targets} target(s)"
    )]
    NoSuchTarget {
        /// The run.
        run: Id,
        /// The stored target index.
        target_index: u32,
        /// How many targets the run has.
        targets: usize,
    },
}

/// Counts of runs by status.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Waiting for a trainer.
    pub pending: usize,
    /// Held by a trainer.
    pub training: usize,
    /// Waiting for evaluators.
    pub trained: usize,
    /// Being evaluated.
    pub evaluating: usize,
    /// Finished.
    pub done: usize,
    /// Given up.
    pub failed: usize,
}

impl Counts {
    fn of(&mut self, status: RunStatus) -> &mut usize {
        match status {
            RunStatus::Pending => &mut self.pending,
            RunStatus::Training => &mut self.training,
            RunStatus::Trained => &mut self.trained,
            RunStatus::Evaluating => &mut self.evaluating,
            RunStatus::Done => &mut self.done,
            RunStatus::Failed => &mut self.failed,
        }
    }

    /// A run went from `from` to `to`.
    fn moved(&mut self, from: RunStatus, to: RunStatus) {
        *self.of(from) -= 1;
        *self.of(to) += 1;
    }
}

/// One piece of work: a run's training (`target: None`) or one of its evaluation tasks. Ordered
/// by run index, then target, which is the order work is handed out and leases are checked in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
struct WorkRef {
    slot: usize,
    target: Option<u32>,
}

/// The attempt currently holding a piece of work.
#[derive(Clone, Copy, Debug)]
struct Active {
    number: u32,
    peer: Id,
    renewed_ms: u64,
}

/// Attempt bookkeeping of one piece of work.
#[derive(Clone, Debug)]
struct WorkState {
    id: Id,
    /// The last attempt number handed out (0: none yet).
    issued: u32,
    /// Counted failures so far.
    failures: u32,
    /// Not handed out before this time (backoff).
    not_before_ms: u64,
    active: Option<Active>,
    /// The attempt that completed the work, for idempotent repeats of its last message.
    completed_by: Option<u32>,
}

impl WorkState {
    fn new(id: Id) -> WorkState {
        WorkState { id, issued: 0, failures: 0, not_before_ms: 0, active: None, completed_by: None }
    }
}

/// One evaluation task: a checkpoint of the run on one target.
#[derive(Clone, Debug)]
struct Task {
    target_index: u32,
    kind: CheckpointKind,
    checkpoint: CheckpointRef,
    work: WorkState,
    done: bool,
}

/// The evaluation phase of a trained run: its tasks by evaluation slot.
#[derive(Clone, Debug)]
struct Eval {
    /// The final checkpoint.
    checkpoint: CheckpointRef,
    tasks: Vec<Task>,
}

/// A run and everything the scheduler knows about it.
#[derive(Clone, Debug)]
struct RunSlot {
    run: Run,
    id: Id,
    status: RunStatus,
    train: WorkState,
    /// Checkpoints stored for the run, in arrival order.
    checkpoints: Vec<CheckpointRef>,
    eval: Option<Eval>,
}

impl RunSlot {
    /// Where a new training attempt resumes: the stored checkpoint with the most steps.
    fn resume(&self) -> Option<CheckpointRef> {
        self.checkpoints.iter().copied().reduce(|a, b| if b.step >= a.step { b } else { a })
    }

    fn work(&self, target: Option<u32>) -> Option<&WorkState> {
        match target {
            None => Some(&self.train),
            Some(t) => self.eval.as_ref()?.tasks.get(t as usize).map(|task| &task.work),
        }
    }

    fn work_mut(&mut self, target: Option<u32>) -> Option<&mut WorkState> {
        match target {
            None => Some(&mut self.train),
            Some(t) => self.eval.as_mut()?.tasks.get_mut(t as usize).map(|task| &mut task.work),
        }
    }

    fn domain(&self, target: Option<u32>) -> Option<&Domain> {
        match target {
            None => Some(&self.run.spec.source),
            Some(e) => self.run.spec.targets.get(self.task(e)?.target_index as usize),
        }
    }

    /// The evaluation task in slot `e`.
    fn task(&self, e: u32) -> Option<&Task> {
        self.eval.as_ref()?.tasks.get(e as usize)
    }
}

/// The `waiting` entry of training runs that no connected trainer's device may take.
const DEVICE_NEED: (&str, &str) = ("trainer", "train_on");

/// A peer that said hello.
#[derive(Clone, Debug)]
struct Peer {
    role: Role,
    /// Whether it computes on a GPU.
    gpu: bool,
    datasets: Vec<RealDataset>,
    slots: u32,
    /// The work its running attempts hold.
    held: BTreeSet<WorkRef>,
}

impl Peer {
    fn can_read(&self, domain: &Domain) -> bool {
        match domain {
            Domain::Synthetic(_) => true,
            Domain::Real { dataset, .. } => self.datasets.contains(dataset),
        }
    }

    /// Whether it may do work `target` (`None`: training) on `domain`: it reads the domain, and
    /// a trainer computes where the sweep's `train_on` allows.
    fn can_do(&self, target: Option<u32>, domain: &Domain, train_on: TrainOn) -> bool {
        self.can_read(domain) && (target.is_some() || train_on.admits(self.gpu))
    }
}

/// The scheduler's state. See the module docs for the state machine.
#[derive(Debug)]
pub struct Scheduler {
    config: Config,
    /// Runs in index order; a run's position is its slot.
    runs: Vec<RunSlot>,
    /// Run ids and evaluation task ids to their work.
    by_work: HashMap<Id, WorkRef>,
    peers: BTreeMap<Id, Peer>,
    /// Runs waiting for a trainer, by slot (so in index order).
    pending_train: BTreeSet<usize>,
    /// Evaluation tasks waiting for an evaluator.
    pending_eval: BTreeSet<WorkRef>,
    /// Work held by a running attempt.
    active: BTreeSet<WorkRef>,
    /// Runs done or failed.
    terminal: usize,
    /// Runs by status, kept as statuses change (recounting every run per change made a large
    /// sweep's cost grow with its size).
    counts: Counts,
    /// Whether [`Action::SweepDone`] went out.
    announced: bool,
    /// The latest time seen: time never runs backwards inside the scheduler.
    now_ms: u64,
    /// Records that a restore owes the store, written with the first step's time.
    startup: Vec<Record>,
    /// Groups of pending work no connected peer can read, already reported as waiting:
    /// (role, dataset). A group is reported again once it has been servable in between.
    waiting: BTreeSet<(&'static str, &'static str)>,
    /// When ticks next look for such work.
    next_waiting_check_ms: u64,
}

/// Ticks look for work no connected peer can read this often, and not before this long after
/// the start, so peers starting beside the coordinator have said hello.
const WAITING_CHECK_MS: u64 = 10_000;

impl Scheduler {
    /// A scheduler for a fresh sweep: every run pending. Runs are ordered by index; a repeated
    /// run id keeps its first entry.
    #[must_use]
    pub fn new(config: Config, mut runs: Vec<Run>) -> Scheduler {
        runs.sort_by_key(|r| r.index);
        let mut by_work = HashMap::with_capacity(runs.len());
        let mut slots = Vec::with_capacity(runs.len());
        for run in runs {
            let id = Id::from(run.id);
            if by_work.contains_key(&id) {
                continue;
            }
            by_work.insert(id, WorkRef { slot: slots.len(), target: None });
            slots.push(RunSlot {
                run,
                id,
                status: RunStatus::Pending,
                train: WorkState::new(id),
                checkpoints: Vec::new(),
                eval: None,
            });
        }
        let counts = Counts { pending: slots.len(), ..Counts::default() };
        Scheduler {
            config,
            pending_train: (0..slots.len()).collect(),
            runs: slots,
            by_work,
            peers: BTreeMap::new(),
            pending_eval: BTreeSet::new(),
            active: BTreeSet::new(),
            terminal: 0,
            counts,
            announced: false,
            now_ms: 0,
            startup: Vec::new(),
            waiting: BTreeSet::new(),
            next_waiting_check_ms: WAITING_CHECK_MS,
        }
    }

    /// Rebuilds a restarted coordinator's state from its store: finished and failed runs stay
    /// so, trained runs keep their scores and evaluate the remaining targets, runs that were
    /// training go back to pending with their latest checkpoint, and attempt numbers continue
    /// after the highest stored one. Attempts that were running when the coordinator stopped are
    /// recorded as abandoned (with the first step's time) and do not count as failures. Stored
    /// runs that `runs` lacks are ignored.
    pub fn restore(
        config: Config,
        runs: Vec<Run>,
        snapshot: Snapshot,
    ) -> Result<Scheduler, RestoreError> {
        let mut s = Scheduler::new(config, runs);
        let stored: HashMap<Id, &StoredRun> = snapshot.runs.iter().map(|r| (r.id, r)).collect();
        let mut attempts: HashMap<Id, Vec<&StoredAttempt>> = HashMap::new();
        for a in &snapshot.attempts {
            attempts.entry(a.attempt.work).or_default().push(a);
        }
        let mut checkpoints: HashMap<Id, Vec<&StoredCheckpoint>> = HashMap::new();
        for c in &snapshot.checkpoints {
            checkpoints.entry(c.run).or_default().push(c);
        }
        let mut metrics: HashMap<Id, BTreeSet<(u32, CheckpointKind)>> = HashMap::new();
        for m in &snapshot.metrics {
            metrics.entry(m.run).or_default().insert((m.target_index, m.checkpoint_kind));
        }

        for slot in 0..s.runs.len() {
            let id = s.runs[slot].id;
            let targets = s.runs[slot].run.spec.targets.len();
            let mut ckpts: Vec<CheckpointRef> =
                checkpoints.get(&id).into_iter().flatten().map(|c| c.checkpoint).collect();
            ckpts.sort_by_key(|c| c.step);
            s.runs[slot].checkpoints = ckpts;
            let abandoned = restore_work(&mut s.runs[slot].train, attempts.get(&id));
            s.startup.extend(abandoned.into_iter().map(abandon));

            let Some(stored) = stored.get(&id) else { continue };
            let scored = metrics.remove(&id).unwrap_or_default();
            if let Some(&(target_index, _)) = scored.iter().find(|(t, _)| *t as usize >= targets) {
                return Err(RestoreError::NoSuchTarget { run: id, target_index, targets });
            }
            let finals = scored.iter().filter(|(_, k)| *k == CheckpointKind::Final).count();
            match stored.status {
                RunStatus::Pending => {}
                RunStatus::Training => s.startup.push(Record::RunState {
                    run: id,
                    status: RunStatus::Pending,
                    note: None,
                }),
                RunStatus::Failed => {
                    s.counts.moved(s.runs[slot].status, RunStatus::Failed);
                    s.runs[slot].status = RunStatus::Failed;
                    s.pending_train.remove(&slot);
                    s.terminal += 1;
                }
                status @ (RunStatus::Trained | RunStatus::Evaluating | RunStatus::Done) => {
                    let Some(checkpoint) = stored.final_checkpoint else {
                        if status == RunStatus::Done && finals == targets {
                            s.counts.moved(s.runs[slot].status, RunStatus::Done);
                            s.runs[slot].status = RunStatus::Done;
                            s.pending_train.remove(&slot);
                            s.terminal += 1;
                            continue;
                        }
                        return Err(RestoreError::MissingCheckpoint {
                            run: id,
                            status: status.name(),
                        });
                    };
                    s.pending_train.remove(&slot);
                    s.start_eval(slot, checkpoint, stored.distinct_best());
                    let mut started = false;
                    let mut all_done = true;
                    if let Some(eval) = s.runs[slot].eval.as_mut() {
                        for (e, task) in eval.tasks.iter_mut().enumerate() {
                            let abandoned = {
                                let work = task.work.id;
                                restore_work(&mut task.work, attempts.get(&work))
                            };
                            s.startup.extend(abandoned.into_iter().map(abandon));
                            started |= task.work.issued > 0;
                            if scored.contains(&(task.target_index, task.kind)) {
                                task.done = true;
                                s.pending_eval.remove(&WorkRef { slot, target: Some(e as u32) });
                            } else {
                                all_done = false;
                            }
                        }
                    }
                    let now = if all_done {
                        RunStatus::Done
                    } else if started {
                        RunStatus::Evaluating
                    } else {
                        RunStatus::Trained
                    };
                    s.counts.moved(s.runs[slot].status, now);
                    s.runs[slot].status = now;
                    if now.is_terminal() {
                        s.terminal += 1;
                    }
                    if now != status {
                        s.startup.push(Record::RunState { run: id, status: now, note: None });
                    }
                }
            }
        }
        Ok(s)
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A run's status, by run id.
    #[must_use]
    pub fn status(&self, run: Id) -> Option<RunStatus> {
        match self.by_work.get(&run) {
            Some(WorkRef { slot, target: None }) => Some(self.runs[*slot].status),
            _ => None,
        }
    }

    /// Runs by status.
    #[must_use]
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Whether every run is done or failed.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.terminal == self.runs.len()
    }

    /// Only time passes: the same as `step(now_ms, Event::Tick)`.
    pub fn tick(&mut self, now_ms: u64) -> Vec<Action> {
        self.step(now_ms, Event::Tick)
    }

    /// Feeds one event that happened at `now_ms` and returns what the driver must do, in order.
    /// Leases that ran out by `now_ms` are fenced first, so a message arriving after its lease
    /// is refused whether or not a tick came in between. A `now_ms` earlier than one already
    /// seen counts as that one: time never runs backwards here.
    pub fn step(&mut self, now_ms: u64, event: Event) -> Vec<Action> {
        let mut out = Vec::new();
        self.now_ms = self.now_ms.max(now_ms);
        let now = self.now_ms;
        for mut record in std::mem::take(&mut self.startup) {
            if let Record::AttemptEnded { at_ms, .. } = &mut record {
                *at_ms = now;
            }
            out.push(Action::Persist(record));
        }
        self.expire(now, &mut out);
        match event {
            Event::Hello(hello) => self.hello(hello, &mut out),
            Event::WorkRequest(request) => self.work_request(now, request, &mut out),
            Event::Progress(progress) => match self.check(progress.attempt) {
                Ok(r) => {
                    self.renew(r, now);
                    out.push(Action::Reply(Message::Ack));
                }
                Err(refusal) => refuse(refusal, &mut out),
            },
            Event::CheckpointStored { attempt, checkpoint, path } => {
                self.checkpoint_stored(now, attempt, checkpoint, path, &mut out);
            }
            Event::RunFinished(finished) => self.run_finished(now, finished, &mut out),
            Event::RunFailed(failed) => self.run_failed(now, failed, &mut out),
            Event::EvalResult(result) => self.eval_result(now, result, &mut out),
            Event::PeerGone(peer) => self.peer_gone(now, peer, &mut out),
            Event::Tick => {
                if now >= self.next_waiting_check_ms {
                    self.next_waiting_check_ms = now + WAITING_CHECK_MS;
                    self.report_waiting(&mut out);
                }
            }
        }
        if !self.announced && self.is_finished() {
            self.announced = true;
            log(
                &mut out,
                Level::Info,
                "sweep-done",
                format!("all {} run(s) are over", self.runs.len()),
            );
            out.push(Action::SweepDone);
        }
        out
    }

    /// Says which pending work waits for a peer that can read its real dataset (none connected
    /// can), or for a trainer on the device the sweep's `train_on` asks for, once per role and
    /// need: otherwise a head node whose peers lack a dataset or a GPU would wait without a word.
    fn report_waiting(&mut self, out: &mut Vec<Action>) {
        let mut needs: BTreeMap<(&'static str, &'static str), usize> = BTreeMap::new();
        let trains = self.pending_train.iter().map(|&slot| WorkRef { slot, target: None });
        for r in trains.chain(self.pending_eval.iter().copied()) {
            let Some(domain @ Domain::Real { dataset, .. }) = self.runs[r.slot].domain(r.target)
            else {
                continue;
            };
            let role = if r.target.is_none() { Role::Trainer } else { Role::Evaluator };
            if !self.peers.values().any(|p| p.role == role && p.can_read(domain)) {
                let role = if role == Role::Trainer { "trainer" } else { "evaluator" };
                *needs.entry((role, dataset.name())).or_default() += 1;
            }
        }
        // Runs no connected trainer may train where the sweep says they train.
        let train_on = self.config.train_on;
        let device_waits = train_on != TrainOn::Any
            && !self.pending_train.is_empty()
            && !self.peers.values().any(|p| p.role == Role::Trainer && train_on.admits(p.gpu));
        if device_waits {
            let n = self.pending_train.len();
            if self.waiting.insert(DEVICE_NEED) {
                let (want, flag) = match train_on {
                    TrainOn::Cpu => ("the CPU", "cpu`"),
                    _ => ("a GPU", "vulkan:0` on a GPU node"),
                };
                log(
                    out,
                    Level::Warn,
                    "waiting",
                    format!(
                        "{n} run(s) train on {want} only (train_on: {}), and no connected trainer \
                         does: start `sweep peer --role trainer --device {flag}",
                        train_on.name()
                    ),
                );
            }
        }
        for (&(role, dataset), n) in &needs {
            if self.waiting.insert((role, dataset)) {
                let work = if role == "trainer" { "run(s)" } else { "evaluation(s)" };
                log(
                    out,
                    Level::Warn,
                    "waiting",
                    format!(
                        "{n} {work} need {dataset}, and no connected {role} reads it: start \
                         `sweep peer --role {role} --data-root DIR` on a node that has it \
                         (DIR/{dataset}), or give the sweep file its path"
                    ),
                );
            }
        }
        self.waiting
            .retain(|group| needs.contains_key(group) || (device_waits && *group == DEVICE_NEED));
    }

    fn hello(&mut self, hello: PeerHello, out: &mut Vec<Action>) {
        if hello.slots == 0 {
            let text = format!("peer {} offers 0 slots; it needs at least 1", hello.peer.short());
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        }
        let datasets: Vec<&str> = hello.datasets.iter().map(|d| d.name()).collect();
        log(
            out,
            Level::Info,
            "hello",
            format!(
                "peer {} joined: {:?} on {:?}, {} slot(s), datasets [{}], software {}",
                hello.peer.short(),
                hello.role,
                hello.device,
                hello.slots,
                datasets.join(", "),
                hello.software
            ),
        );
        let gpu = !matches!(hello.device, Device::Cpu);
        if hello.role == Role::Trainer && !self.config.train_on.admits(gpu) {
            log(
                out,
                Level::Warn,
                "hello",
                format!(
                    "peer {} trains on {}, but this sweep trains on {} only (train_on: {}): it \
                     gets no runs",
                    hello.peer.short(),
                    if gpu { "a GPU" } else { "the CPU" },
                    self.config.train_on.words(),
                    self.config.train_on.name()
                ),
            );
        }
        let peer = self.peers.entry(hello.peer).or_insert_with(|| Peer {
            role: hello.role,
            gpu,
            datasets: Vec::new(),
            slots: hello.slots,
            held: BTreeSet::new(),
        });
        peer.role = hello.role;
        peer.gpu = gpu;
        peer.datasets = hello.datasets;
        peer.slots = hello.slots;
        out.push(Action::Reply(Message::Welcome(Welcome {
            coordinator: self.config.coordinator,
            sweep: self.config.sweep.clone(),
            lease_ms: self.config.lease_ms,
        })));
    }

    fn work_request(&mut self, now: u64, request: WorkRequest, out: &mut Vec<Action>) {
        let Some(peer) = self.peers.get(&request.peer) else {
            let text = format!("peer {} is not known here; say hello first", request.peer.short());
            return refuse(Refusal { kind: RefusalKind::Unknown, text }, out);
        };
        if peer.role != request.role {
            let text = format!(
                "peer {} said hello as {:?} but asks for work as {:?}",
                request.peer.short(),
                peer.role,
                request.role
            );
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        }
        if !self.work_left_for(peer) {
            return out.push(Action::Reply(Message::Work(Work::Finished)));
        }
        let idle = Work::Idle { retry_after_ms: self.config.idle_retry_ms };
        if peer.held.len() >= peer.slots as usize {
            return out.push(Action::Reply(Message::Work(idle)));
        }
        let train_on = self.config.train_on;
        let ready = |s: &Scheduler, r: &WorkRef| {
            let run = &s.runs[r.slot];
            run.work(r.target).is_some_and(|w| w.not_before_ms <= now)
                && run.domain(r.target).is_some_and(|d| peer.can_do(r.target, d, train_on))
        };
        let pick = match peer.role {
            Role::Trainer => self
                .pending_train
                .iter()
                .map(|&slot| WorkRef { slot, target: None })
                .find(|r| ready(self, r)),
            Role::Evaluator => self.pending_eval.iter().copied().find(|r| ready(self, r)),
        };
        match pick {
            Some(r) => self.assign(now, r, request.peer, out),
            None => out.push(Action::Reply(Message::Work(idle))),
        }
    }

    /// Whether anything this peer can do is still to do, or may come back (a run training
    /// elsewhere can fail and return to pending; one not trained yet will need evaluators).
    fn work_left_for(&self, peer: &Peer) -> bool {
        let train_on = self.config.train_on;
        let readable = |r: &WorkRef| {
            self.runs[r.slot].domain(r.target).is_some_and(|d| peer.can_do(r.target, d, train_on))
        };
        let trains = self.pending_train.iter().map(|&slot| WorkRef { slot, target: None });
        match peer.role {
            Role::Trainer => trains
                .chain(self.active.iter().copied().filter(|r| r.target.is_none()))
                .any(|r| readable(&r)),
            Role::Evaluator => {
                let untrained = trains
                    .chain(self.active.iter().copied().filter(|r| r.target.is_none()))
                    .any(|r| self.runs[r.slot].run.spec.targets.iter().any(|d| peer.can_read(d)));
                untrained
                    || self
                        .pending_eval
                        .iter()
                        .chain(self.active.iter().filter(|r| r.target.is_some()))
                        .any(readable)
            }
        }
    }

    fn assign(&mut self, now: u64, r: WorkRef, peer_id: Id, out: &mut Vec<Action>) {
        let lease_ms = self.config.lease_ms;
        let run = &mut self.runs[r.slot];
        let run_id = run.id;
        let Some(number) = run.work(r.target).map(|w| w.issued + 1) else { return };
        let (work, status) = match r.target {
            None => {
                let attempt = Attempt { work: run_id, number };
                let resume = run.resume();
                let assignment =
                    Assignment { attempt, spec: run.run.spec.clone(), resume, lease_ms };
                (Work::Train(assignment), RunStatus::Training)
            }
            Some(e) => {
                let Some(t) = run.task(e) else { return };
                let Some(target) = run.run.spec.targets.get(t.target_index as usize) else {
                    return;
                };
                let task = EvalTask {
                    attempt: Attempt { work: t.work.id, number },
                    run: run_id,
                    spec: run.run.spec.clone(),
                    target_index: t.target_index,
                    checkpoint_kind: t.kind,
                    target: target.clone(),
                    checkpoint: t.checkpoint,
                    lease_ms,
                };
                (Work::Evaluate(task), RunStatus::Evaluating)
            }
        };
        let Some(state) = run.work_mut(r.target) else { return };
        state.issued = number;
        state.active = Some(Active { number, peer: peer_id, renewed_ms: now });
        let attempt = Attempt { work: state.id, number };
        let target_index = r.target.and_then(|e| run.task(e)).map(|t| t.target_index);
        out.push(Action::Persist(Record::AttemptStarted {
            attempt,
            run: run_id,
            target_index,
            peer: peer_id,
            at_ms: now,
        }));
        if run.status != status {
            self.counts.moved(run.status, status);
            run.status = status;
            out.push(Action::Persist(Record::RunState { run: run_id, status, note: None }));
        }
        log(
            out,
            Level::Info,
            "assign",
            format!("{} attempt {number} to peer {}", describe(run, r.target), peer_id.short()),
        );
        match r.target {
            None => self.pending_train.remove(&r.slot),
            Some(_) => self.pending_eval.remove(&r),
        };
        self.active.insert(r);
        if let Some(peer) = self.peers.get_mut(&peer_id) {
            peer.held.insert(r);
        }
        out.push(Action::Reply(Message::Work(work)));
    }

    /// The work an attempt holds, if it is the one running; a refusal that says why not.
    fn check(&self, attempt: Attempt) -> Result<WorkRef, Refusal> {
        let Some(&r) = self.by_work.get(&attempt.work) else {
            let text = format!("no run or evaluation task {}", attempt.work);
            return Err(Refusal { kind: RefusalKind::Unknown, text });
        };
        let Some(work) = self.runs[r.slot].work(r.target) else {
            let text = format!("no run or evaluation task {}", attempt.work);
            return Err(Refusal { kind: RefusalKind::Unknown, text });
        };
        if attempt.number == 0 || attempt.number > work.issued {
            let text =
                format!("attempt {} of {} was never handed out", attempt.number, attempt.work);
            return Err(Refusal { kind: RefusalKind::Unknown, text });
        }
        match work.active {
            Some(active) if active.number == attempt.number => Ok(r),
            _ => {
                let text = format!(
                    "attempt {} of {} is fenced: its lease ended or the work moved on",
                    attempt.number, attempt.work
                );
                Err(Refusal { kind: RefusalKind::StaleAttempt, text })
            }
        }
    }

    fn renew(&mut self, r: WorkRef, now: u64) {
        if let Some(active) = self.runs[r.slot].work_mut(r.target).and_then(|w| w.active.as_mut()) {
            active.renewed_ms = now;
        }
    }

    fn expire(&mut self, now: u64, out: &mut Vec<Action>) {
        let lease = self.config.lease_ms;
        let expired: Vec<WorkRef> = self
            .active
            .iter()
            .copied()
            .filter(|r| {
                let active = self.runs[r.slot].work(r.target).and_then(|w| w.active);
                active.is_some_and(|a| a.renewed_ms.saturating_add(lease) <= now)
            })
            .collect();
        for r in expired {
            let text = format!("no progress or checkpoint for {lease} ms");
            self.end_attempt(r, AttemptOutcome::Expired, text, now, out);
        }
    }

    fn checkpoint_stored(
        &mut self,
        now: u64,
        attempt: Attempt,
        checkpoint: CheckpointRef,
        path: String,
        out: &mut Vec<Action>,
    ) {
        let r = match self.check(attempt) {
            Ok(r) if r.target.is_none() => r,
            Ok(_) => {
                let text =
                    format!("evaluation attempt {} cannot store checkpoints", attempt.number);
                return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
            }
            Err(refusal) => return refuse(refusal, out),
        };
        self.renew(r, now);
        let run = &mut self.runs[r.slot];
        if !run.checkpoints.iter().any(|c| c.hash == checkpoint.hash) {
            run.checkpoints.push(checkpoint);
            out.push(Action::Persist(Record::Checkpoint(StoredCheckpoint {
                run: run.id,
                attempt,
                checkpoint,
                path,
            })));
            log(
                out,
                Level::Debug,
                "checkpoint",
                format!(
                    "{} checkpoint at step {} ({} bytes)",
                    describe(run, None),
                    checkpoint.step,
                    checkpoint.size
                ),
            );
        }
        out.push(Action::Reply(Message::Ack));
    }

    fn run_finished(&mut self, now: u64, finished: RunFinished, out: &mut Vec<Action>) {
        let attempt = finished.attempt;
        // A repeat of the message that already finished the run (its reply was lost).
        if let Some(&WorkRef { slot, target: None }) = self.by_work.get(&attempt.work) {
            let run = &self.runs[slot];
            let same = run.eval.as_ref().is_some_and(|e| e.checkpoint == finished.checkpoint);
            if run.train.completed_by == Some(attempt.number) && same {
                return out.push(Action::Reply(Message::Ack));
            }
        }
        let r = match self.check(attempt) {
            Ok(r) if r.target.is_none() => r,
            Ok(_) => {
                let text = "an evaluation attempt reports with EvalResult, not RunFinished".into();
                return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
            }
            Err(refusal) => return refuse(refusal, out),
        };
        if let Some(problem) = validation_problem(&finished) {
            let text = format!("validation scores of run {}: {problem}", attempt.work);
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        }
        let stored =
            |c: &CheckpointRef| self.runs[r.slot].checkpoints.iter().any(|s| s.hash == c.hash);
        for (what, c) in [("final", Some(&finished.checkpoint)), ("best", finished.best.as_ref())] {
            if let Some(c) = c
                && !stored(c)
            {
                let text = format!(
                    "{what} checkpoint {:?} of run {} is not in the artifact store; upload it first",
                    c.hash, attempt.work
                );
                return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
            }
        }
        self.end_attempt(r, AttemptOutcome::Finished, String::new(), now, out);
        let run = &mut self.runs[r.slot];
        run.train.completed_by = Some(attempt.number);
        let id = run.id;
        // The best checkpoint, when it is another one, is evaluated too.
        let best = finished.best.filter(|b| b.hash != finished.checkpoint.hash);
        out.push(Action::Persist(Record::Trained {
            run: id,
            checkpoint: finished.checkpoint,
            best: finished.best,
            validation: finished.validation.clone(),
        }));
        let validated = match finished.validation.iter().max_by(|a, b| a.miou.total_cmp(&b.miou)) {
            Some(v) => format!(", best validation mIoU {:.4} at step {}", v.miou, v.step),
            None => String::new(),
        };
        log(
            out,
            Level::Info,
            "trained",
            format!(
                "{} trained: {} steps{validated}",
                describe(run, None),
                finished.checkpoint.step
            ),
        );
        self.start_eval(r.slot, finished.checkpoint, best);
        let run = &mut self.runs[r.slot];
        if run.run.spec.targets.is_empty() {
            self.complete(r.slot, out);
        } else {
            self.counts.moved(run.status, RunStatus::Trained);
            run.status = RunStatus::Trained;
            out.push(Action::Persist(Record::RunState {
                run: id,
                status: RunStatus::Trained,
                note: None,
            }));
        }
        out.push(Action::Reply(Message::Ack));
    }

    /// Creates the run's evaluation tasks, all pending: every target for the final checkpoint,
    /// and again for `best` when there is one (another checkpoint than the final).
    fn start_eval(&mut self, slot: usize, checkpoint: CheckpointRef, best: Option<CheckpointRef>) {
        let run = &mut self.runs[slot];
        let id = run.id;
        let count = u32::try_from(run.run.spec.targets.len()).unwrap_or(u32::MAX);
        let kinds = [(CheckpointKind::Final, Some(checkpoint)), (CheckpointKind::Best, best)];
        let tasks = kinds
            .into_iter()
            .filter_map(|(kind, c)| Some((kind, c?)))
            .flat_map(|(kind, c)| {
                (0..count).map(move |t| Task {
                    target_index: t,
                    kind,
                    checkpoint: c,
                    work: WorkState::new(eval_task_id(id, t, kind)),
                    done: false,
                })
            })
            .collect::<Vec<_>>();
        for (e, task) in tasks.iter().enumerate() {
            let r = WorkRef { slot, target: Some(e as u32) };
            self.by_work.insert(task.work.id, r);
            self.pending_eval.insert(r);
        }
        run.eval = Some(Eval { checkpoint, tasks });
    }

    fn run_failed(&mut self, now: u64, failed: RunFailed, out: &mut Vec<Action>) {
        match self.check(failed.attempt) {
            Ok(r) => {
                let outcome = AttemptOutcome::Failed(failed.failure.kind);
                self.end_attempt(r, outcome, failed.failure.text, now, out);
                out.push(Action::Reply(Message::Ack));
            }
            Err(refusal) => refuse(refusal, out),
        }
    }

    fn eval_result(&mut self, now: u64, result: EvalResult, out: &mut Vec<Action>) {
        let attempt = result.attempt;
        if let Some(&WorkRef { slot, target: Some(t) }) = self.by_work.get(&attempt.work) {
            let done_by = self.runs[slot].work(Some(t)).and_then(|w| w.completed_by);
            if done_by == Some(attempt.number) {
                return out.push(Action::Reply(Message::Ack));
            }
        }
        let r = match self.check(attempt) {
            Ok(r) => r,
            Err(refusal) => return refuse(refusal, out),
        };
        let run = &self.runs[r.slot];
        let Some((e, task)) = r.target.and_then(|e| Some((e, run.task(e)?))) else {
            let text = "a training attempt reports with RunFinished, not EvalResult".into();
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        };
        let (target, kind) = (task.target_index, task.kind);
        if result.run != run.id || result.target_index != target || result.checkpoint_kind != kind {
            let text = format!(
                "attempt {} of {} evaluates run {} on target {} ({} checkpoint), not run {} on \
                 target {} ({} checkpoint)",
                attempt.number,
                attempt.work,
                run.id,
                target,
                kind.name(),
                result.run,
                result.target_index,
                result.checkpoint_kind.name()
            );
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        }
        let classes = usize::from(result.confusion.classes);
        if classes == 0 || result.confusion.counts.len() != classes * classes {
            let text = format!(
                "confusion matrix of {classes} classes has {} counts, not {}",
                result.confusion.counts.len(),
                classes * classes
            );
            return refuse(Refusal { kind: RefusalKind::Invalid, text }, out);
        }
        self.end_attempt(r, AttemptOutcome::Finished, String::new(), now, out);
        let run = &mut self.runs[r.slot];
        let id = run.id;
        let mut all_done = false;
        if let Some(eval) = run.eval.as_mut() {
            if let Some(task) = eval.tasks.get_mut(e as usize) {
                task.done = true;
                task.work.completed_by = Some(attempt.number);
            }
            all_done = eval.tasks.iter().all(|t| t.done);
        }
        out.push(Action::Persist(Record::Metric(StoredMetric {
            run: id,
            target_index: target,
            checkpoint_kind: kind,
            confusion: result.confusion,
            scans: result.scans,
        })));
        log(
            out,
            Level::Info,
            "evaluated",
            format!("{} scored on {} scan(s)", describe(run, Some(e)), result.scans),
        );
        if all_done {
            self.complete(r.slot, out);
        }
        out.push(Action::Reply(Message::Ack));
    }

    fn complete(&mut self, slot: usize, out: &mut Vec<Action>) {
        let run = &mut self.runs[slot];
        self.counts.moved(run.status, RunStatus::Done);
        run.status = RunStatus::Done;
        self.terminal += 1;
        out.push(Action::Persist(Record::RunState {
            run: run.id,
            status: RunStatus::Done,
            note: None,
        }));
        log(out, Level::Info, "done", format!("{} done", describe(run, None)));
    }

    fn peer_gone(&mut self, now: u64, peer: Id, out: &mut Vec<Action>) {
        let Some(gone) = self.peers.remove(&peer) else { return };
        // A peer leaving idle (e.g. at the end of a sweep) is routine; one holding work is not.
        let level = if gone.held.is_empty() { Level::Info } else { Level::Warn };
        log(
            out,
            level,
            "peer-gone",
            format!("peer {} is gone, holding {} attempt(s)", peer.short(), gone.held.len()),
        );
        for r in gone.held {
            let text = format!("its peer {} disappeared", peer.short());
            self.end_attempt(r, AttemptOutcome::Lost, text, now, out);
        }
    }

    /// Ends the running attempt on `r` (fencing it) and decides what becomes of the work.
    fn end_attempt(
        &mut self,
        r: WorkRef,
        outcome: AttemptOutcome,
        text: String,
        now: u64,
        out: &mut Vec<Action>,
    ) {
        let max_failures = self.config.max_failures;
        let run = &mut self.runs[r.slot];
        let what = describe(run, r.target);
        let Some(work) = run.work_mut(r.target) else { return };
        let Some(active) = work.active.take() else { return };
        let attempt = Attempt { work: work.id, number: active.number };
        if outcome.counts_as_failure() {
            work.failures += 1;
        }
        let failures = work.failures;
        self.active.remove(&r);
        if let Some(peer) = self.peers.get_mut(&active.peer) {
            peer.held.remove(&r);
        }
        out.push(Action::Persist(Record::AttemptEnded {
            attempt,
            outcome,
            text: text.clone(),
            at_ms: now,
        }));
        if matches!(outcome, AttemptOutcome::Finished | AttemptOutcome::Cancelled) {
            return;
        }
        let retryable = match outcome {
            AttemptOutcome::Failed(kind) => kind.is_retryable(),
            _ => true,
        };
        let why = format!("{what} attempt {} {}: {text}", active.number, outcome.name());
        if !retryable || failures >= max_failures {
            let reason = if retryable {
                format!("{why} ({failures} failed attempt(s), the limit is {max_failures})")
            } else {
                format!("{why} (not retryable)")
            };
            return self.fail_run(r.slot, reason, now, out);
        }
        let wait = if outcome.counts_as_failure() { self.config.backoff(failures) } else { 0 };
        let run = &mut self.runs[r.slot];
        if let Some(work) = run.work_mut(r.target) {
            work.not_before_ms = now.saturating_add(wait);
        }
        match r.target {
            None => {
                self.pending_train.insert(r.slot);
                self.counts.moved(run.status, RunStatus::Pending);
                run.status = RunStatus::Pending;
                out.push(Action::Persist(Record::RunState {
                    run: run.id,
                    status: RunStatus::Pending,
                    note: None,
                }));
            }
            Some(_) => {
                self.pending_eval.insert(r);
            }
        }
        log(out, Level::Warn, "retry", format!("{why}; retry in {wait} ms"));
    }

    fn fail_run(&mut self, slot: usize, reason: String, now: u64, out: &mut Vec<Action>) {
        let run = &mut self.runs[slot];
        self.counts.moved(run.status, RunStatus::Failed);
        run.status = RunStatus::Failed;
        let id = run.id;
        self.terminal += 1;
        self.pending_train.remove(&slot);
        self.pending_eval.retain(|r| r.slot != slot);
        out.push(Action::Persist(Record::RunState {
            run: id,
            status: RunStatus::Failed,
            note: Some(reason.clone()),
        }));
        log(out, Level::Warn, "failed", reason);
        let running: Vec<WorkRef> =
            self.active.iter().copied().filter(|r| r.slot == slot).collect();
        for r in running {
            let text = "another target of its run gave up".to_string();
            self.end_attempt(r, AttemptOutcome::Cancelled, text, now, out);
        }
    }
}

/// Sets a restored piece of work's counters from its stored attempts; returns the attempts that
/// were still running.
fn restore_work(work: &mut WorkState, attempts: Option<&Vec<&StoredAttempt>>) -> Vec<Attempt> {
    let mut running = Vec::new();
    for a in attempts.into_iter().flatten() {
        work.issued = work.issued.max(a.attempt.number);
        match a.outcome {
            None => running.push(a.attempt),
            Some(outcome) => {
                work.failures += u32::from(outcome.counts_as_failure());
                if outcome == AttemptOutcome::Finished {
                    work.completed_by = Some(a.attempt.number);
                }
            }
        }
    }
    running.sort_by_key(|a| a.number);
    running
}

fn abandon(attempt: Attempt) -> Record {
    Record::AttemptEnded {
        attempt,
        outcome: AttemptOutcome::Abandoned,
        text: "the coordinator restarted".to_string(),
        at_ms: 0,
    }
}

/// `run 3 (label)` or `run 3 target 1 (synthetic-poss)`, for log lines.
fn describe(run: &RunSlot, target: Option<u32>) -> String {
    let label = if run.run.label.is_empty() { run.id.short() } else { run.run.label.clone() };
    match target.map(|e| (e, run.task(e))) {
        None => format!("run {} ({label})", run.run.index),
        Some((e, task)) => {
            let t = task.map_or(e, |task| task.target_index);
            let domain = run.run.spec.targets.get(t as usize).map_or("?", Domain::name);
            let best = if task.is_some_and(|task| task.kind == CheckpointKind::Best) {
                ", best checkpoint"
            } else {
                ""
            };
            format!("run {} ({label}) target {t} ({domain}{best})", run.run.index)
        }
    }
}

/// What is wrong with a finished run's validation scores, if anything: each mIoU must be a
/// number in [0, 1], the steps strictly increasing and none past the final checkpoint's, and a
/// best checkpoint needs scores.
fn validation_problem(f: &RunFinished) -> Option<String> {
    if let Some(v) = f.validation.iter().find(|v| !(0.0..=1.0).contains(&v.miou)) {
        return Some(format!("mIoU {} at step {} is not in [0, 1]", v.miou, v.step));
    }
    if f.validation.windows(2).any(|w| w[0].step >= w[1].step) {
        return Some("steps are not strictly increasing".to_string());
    }
    if let Some(v) = f.validation.iter().find(|v| v.step > f.checkpoint.step) {
        return Some(format!("step {} is past the final step {}", v.step, f.checkpoint.step));
    }
    if f.best.is_some() && f.validation.is_empty() {
        return Some("a best checkpoint without validation scores".to_string());
    }
    None
}

fn log(out: &mut Vec<Action>, level: Level, kind: &'static str, text: String) {
    out.push(Action::Log { level, kind, text });
}

fn refuse(refusal: Refusal, out: &mut Vec<Action>) {
    log(out, Level::Warn, "refused", format!("{:?}: {}", refusal.kind, refusal.text));
    out.push(Action::Reply(Message::Refusal(refusal)));
}
