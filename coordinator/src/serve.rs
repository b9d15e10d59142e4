//! The coordinator's driver: the I/O edge around the pure [`Scheduler`]. It opens the sweep's
//! store and artifact store, serves the protocol's key expressions over Zenoh, turns every
//! request, liveliness change and tick into a scheduler event, and carries out the actions:
//! persist first (in one transaction), then reply.
//!
//! Every state change is in `sweep.db` before any peer hears of it, so a coordinator killed at
//! any moment and started again rebuilds the same state ([`Scheduler::restore`]) and never hands
//! out an attempt number twice.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use protocol::{
    Attempt, Bus, BusConfig, Id, Keys, Liveness, Message, Progress, Refusal, RefusalKind, Role,
};
use tokio::sync::{mpsc, watch};

use crate::artifacts::{self, ArtifactStore, StoreConfig, StoredCheckpoint};
use crate::scheduler::{self, Action, Counts, Event, Level, Record, Scheduler};
use crate::store::{CurvePoint, Store};
use crate::tensorboard::Mirror;
use spec::Run;

/// Training-curve points buffered before one write (besides the write at every tick).
const CURVE_BATCH: usize = 256;

/// What the coordinator tells its user interface.
#[derive(Clone, Debug)]
pub enum Notice {
    /// The coordinator is serving; `restored` runs were already done or failed.
    Serving {
        /// Runs of the sweep.
        runs: usize,
        /// Counts right after the restore.
        counts: Counts,
    },
    /// Progress of an attempt.
    Progress(Progress),
    /// A state change worth a line.
    Log {
        /// Loudness.
        level: Level,
        /// Short tag.
        kind: &'static str,
        /// For people.
        text: String,
    },
    /// Run counts after a step that changed them.
    Counts(Counts),
}

/// How the coordinator serves.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The sweep's run directory (store, artifacts, logs).
    pub run_dir: PathBuf,
    /// The Zenoh session.
    pub bus: BusConfig,
    /// Key-expression namespace (the sweep's name).
    pub namespace: String,
    /// Scheduler timings.
    pub scheduler: scheduler::Config,
    /// How often leases and backoffs are checked.
    pub tick: Duration,
    /// How long to keep answering `Finished` after the sweep is done, so peers hear it.
    pub linger: Duration,
}

/// Why the coordinator stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The store could not be opened, read or written.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The store's state does not fit the sweep.
    #[error(transparent)]
    Restore(#[from] scheduler::RestoreError),
    /// The artifact store failed.
    #[error(transparent)]
    Artifacts(#[from] artifacts::ArtifactError),
    /// The Zenoh session failed.
    #[error(transparent)]
    Bus(#[from] protocol::BusError),
    /// The namespace is not a valid key expression chunk.
    #[error(transparent)]
    Keys(#[from] protocol::KeyError),
}

/// The scheduler, its store, and the attempts whose uploads are admitted.
struct Core {
    scheduler: Scheduler,
    /// Checkpoints recorded per run, to prune the superseded ones once a run is trained.
    checkpoints: std::collections::HashMap<Id, Vec<protocol::Sha256>>,
    /// Superseded checkpoints the artifact store may delete.
    superseded: Vec<protocol::Sha256>,
    store: Store,
    active: Arc<Mutex<HashSet<Attempt>>>,
    started: Instant,
    notices: mpsc::UnboundedSender<Notice>,
    done: bool,
    /// Training progress not yet in the store's curves table: written in batches, at ticks,
    /// so progress never costs a transaction of its own.
    curves: Vec<CurvePoint>,
    /// The software each peer's hello named, recorded with every attempt it starts.
    software: std::collections::HashMap<Id, String>,
    /// The sweep's TensorBoard files, appended to as results are stored.
    tensorboard: Mirror,
}

impl Core {
    fn now_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }

    /// Feeds one event, persists, and returns the reply (if the event asked for one).
    fn step(&mut self, event: Event) -> Result<Option<Message>, ServeError> {
        let _span = event_span(&event).entered();
        let now = self.now_ms();
        let actions = self.scheduler.step(now, event);
        self.carry_out(now, actions)
    }

    /// As [`Core::step`] for a message nobody waits on (a progress put): a refusal of a late
    /// one (it raced the attempt's final report) is routine, so its warning becomes debug.
    /// Returns whether the scheduler accepted the message (acknowledged it).
    fn step_quietly(&mut self, event: Event) -> Result<bool, ServeError> {
        let _span = event_span(&event).entered();
        let now = self.now_ms();
        let mut actions = self.scheduler.step(now, event);
        for a in &mut actions {
            if let Action::Log { level, .. } = a {
                *level = Level::Debug;
            }
        }
        Ok(matches!(self.carry_out(now, actions)?, Some(Message::Ack)))
    }

    /// A progress put: to the scheduler (it renews the lease), and for a training attempt the
    /// scheduler accepts, to the curve buffer. Fenced attempts' progress is not recorded.
    fn progress(&mut self, p: Progress) -> Result<(), ServeError> {
        // A training attempt's work id is its run's id; evaluation progress has no losses.
        let point =
            (!p.losses.is_empty() && self.scheduler.status(p.attempt.work).is_some()).then(|| {
                CurvePoint {
                    run: p.attempt.work,
                    step: p.done,
                    lr: p.lr,
                    losses: p.losses.iter().map(|l| (l.name.clone(), l.value)).collect(),
                }
            });
        if self.step_quietly(Event::Progress(p))?
            && let Some(point) = point
        {
            self.curves.push(point);
            if self.curves.len() >= CURVE_BATCH {
                self.flush_curves()?;
            }
        }
        Ok(())
    }

    fn flush_curves(&mut self) -> Result<(), ServeError> {
        let points = std::mem::take(&mut self.curves);
        self.store.record_curves(&points)?;
        self.tensorboard.curves(&points);
        self.tensorboard.flush();
        Ok(())
    }

    fn tick(&mut self) -> Result<(), ServeError> {
        let now = self.now_ms();
        let actions = self.scheduler.tick(now);
        self.flush_curves()?;
        self.carry_out(now, actions).map(|_| ())
    }

    fn carry_out(&mut self, now: u64, actions: Vec<Action>) -> Result<Option<Message>, ServeError> {
        if actions.is_empty() {
            return Ok(None);
        }
        // Counting runs costs O(runs): only after a step that changed a run's status.
        let status_changed =
            actions.iter().any(|a| matches!(a, Action::Persist(Record::RunState { .. })));
        // Persist before anything leaves this process; an attempt's software with it.
        let software = &self.software;
        self.store.apply_with_software(now, &actions, &|peer| software.get(&peer).cloned())?;
        let mut reply = None;
        for action in actions {
            if let Action::Persist(record) = &action {
                self.tensorboard.record(record);
            }
            match action {
                Action::Reply(m) => reply = Some(m),
                Action::Persist(Record::AttemptStarted { attempt, .. }) => {
                    self.active.lock().unwrap_or_else(PoisonError::into_inner).insert(attempt);
                }
                Action::Persist(Record::AttemptEnded { attempt, .. }) => {
                    self.active.lock().unwrap_or_else(PoisonError::into_inner).remove(&attempt);
                }
                Action::Persist(Record::Checkpoint(c)) => {
                    self.checkpoints.entry(c.run).or_default().push(c.checkpoint.hash);
                }
                // Retention: a trained run keeps its final checkpoint (the latest, and the one
                // evaluated) and its best-validated one (evaluated too); the periodic ones only
                // served resumption.
                Action::Persist(Record::Trained { run, checkpoint, best, .. }) => {
                    let older = self.checkpoints.remove(&run).unwrap_or_default();
                    let keep = |h: &protocol::Sha256| {
                        *h == checkpoint.hash || best.is_some_and(|b| b.hash == *h)
                    };
                    self.superseded.extend(older.into_iter().filter(|h| !keep(h)));
                }
                Action::Persist(_) => {}
                Action::Log { level, kind, text } => {
                    match level {
                        Level::Debug => tracing::debug!(kind, "{text}"),
                        Level::Info => tracing::info!(kind, "{text}"),
                        Level::Warn => tracing::warn!(kind, "{text}"),
                    }
                    let _ = self.notices.send(Notice::Log { level, kind, text });
                }
                Action::SweepDone => self.done = true,
            }
        }
        if status_changed {
            let _ = self.notices.send(Notice::Counts(self.scheduler.counts()));
        }
        Ok(reply)
    }
}

/// The span of one scheduler step, naming what its event is about (the work id of its attempt,
/// the run of an evaluation result, the peer of a hello or work request), so every line the
/// step logs can be found by run, attempt or peer in `sweep.log`.
fn event_span(event: &Event) -> tracing::Span {
    let (kind, attempt, run, peer) = match event {
        Event::Hello(h) => ("hello", None, None, Some(h.peer)),
        Event::WorkRequest(w) => ("work request", None, None, Some(w.peer)),
        Event::Progress(p) => ("progress", Some(p.attempt), None, None),
        Event::CheckpointStored { attempt, .. } => {
            ("checkpoint stored", Some(*attempt), None, None)
        }
        Event::RunFinished(f) => ("run finished", Some(f.attempt), None, None),
        Event::RunFailed(f) => ("run failed", Some(f.attempt), None, None),
        Event::EvalResult(r) => ("eval result", Some(r.attempt), Some(r.run), None),
        Event::PeerGone(p) => ("peer gone", None, None, Some(*p)),
        Event::Tick => ("tick", None, None, None),
    };
    tracing::info_span!(
        "event",
        kind,
        work = attempt.map(|a| display(a.work)),
        attempt = attempt.map(|a| a.number),
        run = run.map(display),
        peer = peer.map(display),
    )
}

/// The recorded checkpoints of runs not yet trained, per run: the ones a later `Trained`
/// supersedes.
fn resumable_checkpoints(
    snapshot: &scheduler::Snapshot,
) -> std::collections::HashMap<Id, Vec<protocol::Sha256>> {
    let trained: HashSet<Id> =
        snapshot.runs.iter().filter(|r| r.final_checkpoint.is_some()).map(|r| r.id).collect();
    let mut known: std::collections::HashMap<Id, Vec<protocol::Sha256>> = Default::default();
    for c in snapshot.checkpoints.iter().filter(|c| !trained.contains(&c.run)) {
        known.entry(c.run).or_default().push(c.checkpoint.hash);
    }
    known
}

/// What the artifact store keeps on a restart: a trained run's final checkpoint, and every
/// recorded checkpoint of a run still to be trained (it may resume from any of them).
fn kept_checkpoints(snapshot: &scheduler::Snapshot) -> Vec<protocol::Sha256> {
    let finals = snapshot.runs.iter().filter_map(|r| r.final_checkpoint.map(|c| c.hash));
    let resumable = resumable_checkpoints(snapshot).into_values().flatten();
    let mut keep: Vec<protocol::Sha256> = finals.chain(resumable).collect();
    keep.sort_unstable();
    keep.dedup();
    keep
}

fn refusal(kind: RefusalKind, text: impl Into<String>) -> Message {
    Message::Refusal(Refusal { kind, text: text.into() })
}

/// Serves the sweep until every run is done or failed (then lingers so peers hear `Finished`),
/// or until `stop` turns true. Returns the final counts. `ready` turns true once every key
/// expression is served (local peers wait for it, so their first request is answered).
pub async fn serve(
    sweep: &str,
    runs: Vec<Run>,
    opts: &ServeOptions,
    notices: mpsc::UnboundedSender<Notice>,
    ready: watch::Sender<bool>,
    mut stop: watch::Receiver<bool>,
) -> Result<Counts, ServeError> {
    let mut store = Store::open(&opts.run_dir)?;
    let registered = store.register(sweep, &runs)?;
    let snapshot = store.load()?;
    let mut tensorboard = Mirror::new(&opts.run_dir, &runs);
    tensorboard.rewrite(&snapshot, &store.curves()?, &store.validation()?);
    let total = runs.len();
    let known = resumable_checkpoints(&snapshot);
    let kept_at_start = kept_checkpoints(&snapshot);
    let scheduler = Scheduler::restore(opts.scheduler.clone(), runs, snapshot)?;
    tracing::info!(added = registered.added, kept = registered.kept, "store opened");
    let active = Arc::new(Mutex::new(HashSet::new()));
    let mut core = Core {
        checkpoints: known,
        superseded: Vec::new(),
        scheduler,
        store,
        active: Arc::clone(&active),
        started: Instant::now(),
        notices: notices.clone(),
        done: false,
        curves: Vec::new(),
        software: std::collections::HashMap::new(),
        tensorboard,
    };
    // Restoring may itself produce records (abandoned attempts); a first tick persists them.
    core.tick()?;

    let keys = Keys::new(&opts.namespace)?;
    let bus = Arc::new(Bus::open(&opts.bus).await?);
    let mut opened = ArtifactStore::open(&opts.run_dir, StoreConfig::default())?;
    // A coordinator killed between storing a checkpoint file and recording it, or between
    // recording a run as trained and deleting its periodic checkpoints, left files nothing
    // else would ever delete.
    let pruned = opened.prune(&kept_at_start)?;
    if !pruned.is_empty() {
        tracing::info!(removed = pruned.len(), "removed checkpoints the store does not keep");
    }
    let artifacts = Arc::new(Mutex::new(opened));
    let (stored_tx, mut stored_rx) = mpsc::unbounded_channel::<StoredCheckpoint>();
    let artifact_task = {
        let (bus, keys, active) = (Arc::clone(&bus), keys.clone(), Arc::clone(&active));
        let artifacts = Arc::clone(&artifacts);
        tokio::spawn(async move {
            let admit = move |a: &Attempt| {
                active.lock().unwrap_or_else(PoisonError::into_inner).contains(a)
            };
            if let Err(error) = artifacts::serve(&bus, &keys, artifacts, admit, stored_tx).await {
                tracing::error!(%error, "artifact store stopped");
            }
        })
    };
    let mut hello = bus.serve(&keys.hello()).await?;
    // One server per role key: access control binds each role's identities to its keys, and
    // what arrives on a key must be that role's business (`work_event`, `report_event`).
    let mut work_t = bus.serve(&keys.work_for(Role::Trainer)).await?;
    let mut work_e = bus.serve(&keys.work_for(Role::Evaluator)).await?;
    let mut report_t = bus.serve(&keys.report_for(Role::Trainer)).await?;
    let mut report_e = bus.serve(&keys.report_for(Role::Evaluator)).await?;
    let mut progress = bus.subscribe(&keys.progress_any()).await?;
    let mut peers = bus.watch(&keys.peer_alive_any()).await?;
    let _ = notices.send(Notice::Serving { runs: total, counts: core.scheduler.counts() });
    let _ = ready.send(true);
    let mut ticker = tokio::time::interval(opts.tick);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut done_at: Option<Instant> = None;
    let result = loop {
        if core.done && done_at.is_none() {
            done_at = Some(Instant::now());
        }
        if done_at.is_some_and(|t| t.elapsed() >= opts.linger) {
            break Ok(());
        }
        let outcome: Result<(), ServeError> = tokio::select! {
            // Unbiased, so no source starves another (a biased order let reports or work
            // requests wait past their leases under 1,000 peers: examples/scale.rs). The one
            // ordering that matters, a checkpoint's stored notice before the `RunFinished` that
            // names it, holds because reports drain the notices first: the artifact store
            // queues the notice before it acknowledges the last chunk, and the trainer sends
            // `RunFinished` only after that ack.
            Some(s) = stored_rx.recv() => on_stored(&mut core, &artifacts, s),
            _ = protocol::peer::stopped(&mut stop) => break Ok(()),
            Some(r) = report_t.next() => {
                drain_stored(&mut core, &artifacts, &mut stored_rx)?;
                on_report(&mut core, Role::Trainer, r).await
            }
            Some(r) = report_e.next() => on_report(&mut core, Role::Evaluator, r).await,
            Some((_, m)) = progress.next() => {
                if let Message::Progress(p) = m
                    && check_progress(&p).is_ok()
                {
                    let _ = notices.send(Notice::Progress(p.clone()));
                    core.progress(p)?;
                }
                Ok(())
            }
            Some(l) = peers.next() => {
                if let Liveness::Gone(k) = l && let Some(p) = keys.parse_peer(&k) {
                    core.step(Event::PeerGone(p))?;
                }
                Ok(())
            }
            _ = ticker.tick() => core.tick(),
            Some(r) = hello.next() => {
                let reply = match r.message.clone() {
                    Message::Hello(h) => match check_hello(&h) {
                        Ok(()) => {
                            core.software.insert(h.peer, h.software.clone());
                            core.step(Event::Hello(h))?
                        }
                        Err(text) => Some(refusal(RefusalKind::Invalid, text)),
                    },
                    other => Some(refusal(RefusalKind::Invalid, format!("{} sent on hello", other.kind()))),
                };
                answer(r, reply).await;
                Ok(())
            }
            Some(r) = work_t.next() => on_work(&mut core, Role::Trainer, r).await,
            Some(r) = work_e.next() => on_work(&mut core, Role::Evaluator, r).await,
        };
        if let Err(e) = outcome {
            break Err(e);
        }
        if !core.superseded.is_empty() {
            let doomed = std::mem::take(&mut core.superseded);
            match artifacts.lock().unwrap_or_else(PoisonError::into_inner).remove(&doomed) {
                Ok(removed) => tracing::debug!(removed = removed.len(), "pruned checkpoints"),
                Err(error) => tracing::warn!(%error, "could not prune checkpoints"),
            }
        }
    };
    artifact_task.abort();
    // The last progress of the sweep, buffered since the last tick.
    let result = result.and_then(|()| core.flush_curves());
    let counts = core.scheduler.counts();
    drop((hello, work_t, work_e, report_t, report_e, progress, peers));
    if let Ok(bus) = Arc::try_unwrap(bus) {
        let _ = bus.close().await;
    }
    result.map(|()| counts)
}

/// A stored checkpoint's notice from the artifact store, to the scheduler.
fn on_stored(
    core: &mut Core,
    artifacts: &Mutex<ArtifactStore>,
    s: StoredCheckpoint,
) -> Result<(), ServeError> {
    let path = artifacts
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .path(&s.checkpoint.hash)
        .display()
        .to_string();
    core.step(Event::CheckpointStored { attempt: s.attempt, checkpoint: s.checkpoint, path })?;
    Ok(())
}

/// Every stored-checkpoint notice already queued, before a trainer's report is handled.
fn drain_stored(
    core: &mut Core,
    artifacts: &Mutex<ArtifactStore>,
    stored: &mut mpsc::UnboundedReceiver<StoredCheckpoint>,
) -> Result<(), ServeError> {
    while let Ok(s) = stored.try_recv() {
        on_stored(core, artifacts, s)?;
    }
    Ok(())
}

async fn on_work(core: &mut Core, role: Role, r: protocol::bus::Request) -> Result<(), ServeError> {
    let reply = match work_event(role, &r.message) {
        Ok(event) => core.step(event)?,
        Err(text) => Some(refusal(RefusalKind::Invalid, text)),
    };
    answer(r, reply).await;
    Ok(())
}

async fn on_report(
    core: &mut Core,
    role: Role,
    r: protocol::bus::Request,
) -> Result<(), ServeError> {
    let scheduler = &core.scheduler;
    let reply = match report_event(role, r.message.clone(), |work| scheduler.status(work).is_some())
    {
        Ok(event) => core.step(event)?,
        Err(text) => Some(refusal(RefusalKind::Invalid, text)),
    };
    answer(r, reply).await;
    Ok(())
}

/// The key chunk of a role, for refusals.
fn role_name(role: Role) -> &'static str {
    match role {
        Role::Trainer => "trainer",
        Role::Evaluator => "evaluator",
    }
}

/// The event of a request on `role`'s work key: a work request of that role only, so an
/// identity that access control confines to one role's keys cannot ask for the other's work.
fn work_event(role: Role, message: &Message) -> Result<Event, String> {
    match message {
        Message::WorkRequest(w) if w.role == role => Ok(Event::WorkRequest(w.clone())),
        Message::WorkRequest(w) => Err(format!(
            "a work request for a {:?} sent on the {} work key; ask on your role's key",
            w.role,
            role_name(role)
        )),
        other => Err(format!("{} sent on work", other.kind())),
    }
}

/// The event of a report on `role`'s report key: trainers finish and fail runs, evaluators
/// score and fail evaluation tasks (`is_run` tells a run's id from a task's); progress is
/// either's. Anything else is refused, so an identity confined to one role's keys cannot
/// report for the other role.
fn report_event(
    role: Role,
    message: Message,
    is_run: impl Fn(Id) -> bool,
) -> Result<Event, String> {
    let name = role_name(role);
    match (role, message) {
        (Role::Trainer, Message::RunFinished(m)) => Ok(Event::RunFinished(m)),
        (Role::Evaluator, Message::EvalResult(m)) => Ok(Event::EvalResult(m)),
        (_, Message::RunFailed(mut m)) => {
            if is_run(m.attempt.work) != (role == Role::Trainer) {
                let what = if role == Role::Trainer { "a run" } else { "an evaluation task" };
                return Err(format!(
                    "RunFailed on the {name} report key for {}, which is not {what}",
                    m.attempt.work
                ));
            }
            m.failure.text = clean_text(&m.failure.text, MAX_FAILURE_TEXT);
            Ok(Event::RunFailed(m))
        }
        (_, Message::Progress(p)) => check_progress(&p).map(|()| Event::Progress(p)),
        (_, other @ (Message::RunFinished(_) | Message::EvalResult(_))) => {
            Err(format!("{} is not a {name}'s report", other.kind()))
        }
        (_, other) => Err(format!("{} is not a report", other.kind())),
    }
}

/// Longest software string a hello may carry.
const MAX_SOFTWARE: usize = 128;
/// Loss terms one progress message may carry, and the longest name of one.
const MAX_LOSS_TERMS: usize = 64;
const MAX_LOSS_NAME: usize = 32;
/// Longest failure text kept (longer ones are cut).
const MAX_FAILURE_TEXT: usize = 4096;

/// Text a peer sends ends up in logs, the terminal and the store, never in a path; still, no
/// control characters (terminal escapes, NUL) and bounded lengths.
fn check_hello(hello: &protocol::PeerHello) -> Result<(), String> {
    let s = &hello.software;
    if s.len() > MAX_SOFTWARE || s.chars().any(char::is_control) {
        return Err(format!(
            "hello: software must be at most {MAX_SOFTWARE} bytes without control characters, got {} bytes: {:?}",
            s.len(),
            clean_text(s, 64)
        ));
    }
    Ok(())
}

/// Loss term names become column and series names of reports: short plain identifiers only.
fn check_progress(p: &Progress) -> Result<(), String> {
    if p.losses.len() > MAX_LOSS_TERMS {
        return Err(format!("progress: {} loss terms, at most {MAX_LOSS_TERMS}", p.losses.len()));
    }
    for term in &p.losses {
        let n = &term.name;
        let plain = n.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
        if n.is_empty() || n.len() > MAX_LOSS_NAME || !plain || n.starts_with('.') {
            return Err(format!(
                "progress: loss term name {:?} must be 1 to {MAX_LOSS_NAME} characters from A-Z a-z 0-9 _ - . (not starting with .)",
                clean_text(n, 64)
            ));
        }
    }
    Ok(())
}

/// `text` without control characters (newlines and tabs become spaces) and cut to `max` bytes
/// on a character boundary.
fn clean_text(text: &str, max: usize) -> String {
    let mut out = String::new();
    for c in text.chars() {
        let c = if c.is_control() { ' ' } else { c };
        if out.len() + c.len_utf8() > max {
            out.push('…');
            break;
        }
        out.push(c);
    }
    out
}

async fn answer(request: protocol::bus::Request, reply: Option<Message>) {
    let reply = reply.unwrap_or(Message::Ack);
    if let Err(error) = request.reply(&reply).await {
        tracing::debug!(%error, "reply not sent");
    }
}

/// The coordinator's id for this process: a fresh one per start, so peers notice a restart.
pub fn coordinator_id() -> Id {
    Id::random()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use protocol::{
        Attempt, CheckpointRef, ConfusionMatrix, Device, EvalResult, Failure, FailureKind,
        LossTerm, PeerHello, RunFailed, RunFinished, Sha256, WorkRequest,
    };

    use super::*;

    const RUN: Id = Id([1; 16]);
    const TASK: Id = Id([2; 16]);

    fn is_run(id: Id) -> bool {
        id == RUN
    }

    #[test]
    fn a_restart_keeps_final_checkpoints_and_those_of_runs_still_training() {
        use crate::scheduler::{RunStatus, StoredCheckpoint as Recorded, StoredRun};
        let ckpt = |b: u8, step| CheckpointRef { hash: Sha256([b; 32]), step, size: 1 };
        let recorded = |run, b, step| Recorded {
            run,
            attempt: Attempt { work: run, number: 1 },
            checkpoint: ckpt(b, step),
            path: String::new(),
        };
        let (trained, training) = (Id([7; 16]), Id([8; 16]));
        let snapshot = scheduler::Snapshot {
            runs: vec![
                StoredRun {
                    id: trained,
                    status: RunStatus::Trained,
                    final_checkpoint: Some(ckpt(12, 4)),
                    best_checkpoint: None,
                },
                StoredRun {
                    id: training,
                    status: RunStatus::Training,
                    final_checkpoint: None,
                    best_checkpoint: None,
                },
            ],
            attempts: Vec::new(),
            // The trained run's periodic checkpoints (10, 11) were recorded but, the coordinator
            // having died before pruning them, are still listed.
            checkpoints: vec![
                recorded(trained, 10, 2),
                recorded(trained, 11, 3),
                recorded(trained, 12, 4),
                recorded(training, 20, 2),
                recorded(training, 21, 4),
            ],
            metrics: Vec::new(),
        };
        let hashes = |bs: &[u8]| bs.iter().map(|&b| Sha256([b; 32])).collect::<Vec<_>>();
        assert_eq!(kept_checkpoints(&snapshot), hashes(&[12, 20, 21]));
        let resumable = resumable_checkpoints(&snapshot);
        assert_eq!(resumable.len(), 1, "a trained run's checkpoints are superseded already");
        assert_eq!(resumable[&training], hashes(&[20, 21]));
    }

    fn finished() -> Message {
        let checkpoint = CheckpointRef { hash: Sha256([3; 32]), step: 1, size: 1 };
        Message::RunFinished(RunFinished {
            attempt: Attempt { work: RUN, number: 1 },
            checkpoint,
            best: None,
            validation: Vec::new(),
        })
    }

    fn result() -> Message {
        Message::EvalResult(EvalResult {
            attempt: Attempt { work: TASK, number: 1 },
            run: RUN,
            target_index: 0,
            checkpoint_kind: protocol::CheckpointKind::Final,
            confusion: ConfusionMatrix { classes: 1, counts: vec![1] },
            scans: 1,
        })
    }

    fn failed(work: Id, text: &str) -> Message {
        Message::RunFailed(RunFailed {
            attempt: Attempt { work, number: 1 },
            failure: Failure { kind: FailureKind::Data, text: text.into() },
        })
    }

    fn progress(names: &[&str]) -> Progress {
        Progress {
            attempt: Attempt { work: RUN, number: 1 },
            done: 1,
            total: 2,
            losses: names.iter().map(|n| LossTerm { name: n.to_string(), value: 1.0 }).collect(),
            lr: 0.1,
            scans_per_s: 1.0,
        }
    }

    #[test]
    fn each_role_key_takes_only_that_roles_requests() {
        for role in [Role::Trainer, Role::Evaluator] {
            let own = Message::WorkRequest(WorkRequest { peer: RUN, role });
            assert!(matches!(work_event(role, &own), Ok(Event::WorkRequest(_))));
            let other = if role == Role::Trainer { Role::Evaluator } else { Role::Trainer };
            let err = work_event(other, &own).err().unwrap();
            assert!(err.contains("ask on your role's key"), "{err}");
            assert_eq!(work_event(role, &Message::Ack).err().unwrap(), "Ack sent on work");
        }
    }

    #[test]
    fn each_role_key_takes_only_that_roles_reports() {
        let t = Role::Trainer;
        let e = Role::Evaluator;
        assert!(matches!(report_event(t, finished(), is_run), Ok(Event::RunFinished(_))));
        assert!(matches!(report_event(e, result(), is_run), Ok(Event::EvalResult(_))));
        assert_eq!(
            report_event(e, finished(), is_run).err().unwrap(),
            "RunFinished is not a evaluator's report"
        );
        assert_eq!(
            report_event(t, result(), is_run).err().unwrap(),
            "EvalResult is not a trainer's report"
        );
        // Failures: trainers fail runs, evaluators fail evaluation tasks.
        assert!(matches!(report_event(t, failed(RUN, "x"), is_run), Ok(Event::RunFailed(_))));
        assert!(matches!(report_event(e, failed(TASK, "x"), is_run), Ok(Event::RunFailed(_))));
        let err = report_event(e, failed(RUN, "x"), is_run).err().unwrap();
        assert!(err.contains("which is not an evaluation task"), "{err}");
        let err = report_event(t, failed(TASK, "x"), is_run).err().unwrap();
        assert!(err.contains("which is not a run"), "{err}");
        for role in [t, e] {
            let p = Message::Progress(progress(&["wce"]));
            assert!(matches!(report_event(role, p, is_run), Ok(Event::Progress(_))));
            let err = report_event(role, Message::Ack, is_run).err().unwrap();
            assert_eq!(err, "Ack is not a report");
        }
    }

    #[test]
    fn failure_texts_lose_control_characters_and_are_bounded() {
        let hostile = format!("bad\u{1b}[2J\0line\n{}", "é".repeat(5000));
        let Ok(Event::RunFailed(m)) = report_event(Role::Trainer, failed(RUN, &hostile), is_run)
        else {
            panic!("a failure is recorded, cleaned")
        };
        let text = m.failure.text;
        assert!(text.starts_with("bad [2J line "), "{}", &text[..20]);
        assert!(!text.chars().any(char::is_control));
        assert!(text.len() <= MAX_FAILURE_TEXT + '…'.len_utf8() && text.ends_with('…'));
        assert_eq!(clean_text("ok", 10), "ok");
        assert_eq!(clean_text("abcdef", 3), "abc…");
    }

    #[test]
    fn hostile_loss_names_and_software_strings_are_refused() {
        assert!(check_progress(&progress(&["wce", "total", "l_fc", "sifc-2", "a.b"])).is_ok());
        let long = "x".repeat(MAX_LOSS_NAME + 1);
        for bad in ["", "../etc/passwd", "/abs", "a/b", "nul\0", ".hidden", "sp ace", &long, "é"] {
            let err = check_progress(&progress(&[bad])).err().unwrap();
            assert!(err.contains("loss term name"), "{bad:?}: {err}");
            assert!(!err.contains('\0'));
        }
        let many: Vec<String> = (0..=MAX_LOSS_TERMS).map(|i| format!("l{i}")).collect();
        let many: Vec<&str> = many.iter().map(String::as_str).collect();
        assert!(check_progress(&progress(&many)).err().unwrap().contains("65 loss terms"));

        let hello = |software: &str| PeerHello {
            peer: RUN,
            role: Role::Trainer,
            device: Device::Cpu,
            cores: 1,
            slots: 1,
            datasets: Vec::new(),
            software: software.into(),
        };
        assert!(check_hello(&hello("sweep 0.1.0")).is_ok());
        for bad in ["sweep\u{1b}[31m", "a\0b", &"v".repeat(MAX_SOFTWARE + 1)] {
            let err = check_hello(&hello(bad)).err().unwrap();
            assert!(err.starts_with("hello: software must be"), "{err}");
            assert!(!err.chars().any(|c| c == '\0' || c == '\u{1b}'), "{err:?}");
        }
    }
}
