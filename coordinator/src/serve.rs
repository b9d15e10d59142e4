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
    Attempt, Bus, BusConfig, Id, Keys, Liveness, Message, Progress, Refusal, RefusalKind,
};
use tokio::sync::{mpsc, watch};

use crate::artifacts::{self, ArtifactStore, StoreConfig, StoredCheckpoint};
use crate::scheduler::{self, Action, Counts, Event, Level, Record, Scheduler};
use crate::spec::Run;
use crate::store::Store;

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
}

impl Core {
    fn now_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }

    /// Feeds one event, persists, and returns the reply (if the event asked for one).
    fn step(&mut self, event: Event) -> Result<Option<Message>, ServeError> {
        let now = self.now_ms();
        let actions = self.scheduler.step(now, event);
        self.carry_out(now, actions)
    }

    /// As [`Core::step`] for a message nobody waits on (a progress put): a refusal of a late
    /// one (it raced the attempt's final report) is routine, so its warning becomes debug.
    fn step_quietly(&mut self, event: Event) -> Result<(), ServeError> {
        let now = self.now_ms();
        let mut actions = self.scheduler.step(now, event);
        for a in &mut actions {
            if let Action::Log { level, .. } = a {
                *level = Level::Debug;
            }
        }
        self.carry_out(now, actions).map(|_| ())
    }

    fn tick(&mut self) -> Result<(), ServeError> {
        let now = self.now_ms();
        let actions = self.scheduler.tick(now);
        self.carry_out(now, actions).map(|_| ())
    }

    fn carry_out(&mut self, now: u64, actions: Vec<Action>) -> Result<Option<Message>, ServeError> {
        if actions.is_empty() {
            return Ok(None);
        }
        // Counting runs costs O(runs): only after a step that changed a run's status.
        let status_changed =
            actions.iter().any(|a| matches!(a, Action::Persist(Record::RunState { .. })));
        // Persist before anything leaves this process.
        self.store.apply(now, &actions)?;
        let mut reply = None;
        for action in actions {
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
                // evaluated); the periodic ones only served resumption.
                Action::Persist(Record::Trained { run, checkpoint }) => {
                    let older = self.checkpoints.remove(&run).unwrap_or_default();
                    self.superseded.extend(older.into_iter().filter(|h| *h != checkpoint.hash));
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
    let total = runs.len();
    let mut known: std::collections::HashMap<Id, Vec<protocol::Sha256>> = Default::default();
    for c in &snapshot.checkpoints {
        known.entry(c.run).or_default().push(c.checkpoint.hash);
    }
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
    };
    // Restoring may itself produce records (abandoned attempts); a first tick persists them.
    core.tick()?;

    let keys = Keys::new(&opts.namespace)?;
    let bus = Arc::new(Bus::open(&opts.bus).await?);
    let artifacts =
        Arc::new(Mutex::new(ArtifactStore::open(&opts.run_dir, StoreConfig::default())?));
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
    let mut work = bus.serve(&keys.work()).await?;
    let mut report = bus.serve(&keys.report()).await?;
    let mut progress = bus.subscribe(&keys.progress_any()).await?;
    let mut attempts = bus.watch(&keys.attempt_alive_any()).await?;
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
            // Biased, stored-checkpoint notices first: the artifact store queues the notice
            // before it acknowledges the last chunk, so a trainer's `RunFinished` (sent after
            // that ack) must never be handled before the notice it depends on.
            biased;
            Some(s) = stored_rx.recv() => {
                let path = artifacts.lock().unwrap_or_else(PoisonError::into_inner)
                    .path(&s.checkpoint.hash).display().to_string();
                core.step(Event::CheckpointStored { attempt: s.attempt, checkpoint: s.checkpoint, path })?;
                Ok(())
            }
            Some(r) = hello.next() => {
                let reply = match r.message.clone() {
                    Message::Hello(h) => core.step(Event::Hello(h))?,
                    other => Some(refusal(RefusalKind::Invalid, format!("{} sent on hello", other.kind()))),
                };
                answer(r, reply).await;
                Ok(())
            }
            Some(r) = work.next() => {
                let reply = match r.message.clone() {
                    Message::WorkRequest(w) => core.step(Event::WorkRequest(w))?,
                    other => Some(refusal(RefusalKind::Invalid, format!("{} sent on work", other.kind()))),
                };
                answer(r, reply).await;
                Ok(())
            }
            Some(r) = report.next() => {
                let event = match r.message.clone() {
                    Message::RunFinished(m) => Some(Event::RunFinished(m)),
                    Message::RunFailed(m) => Some(Event::RunFailed(m)),
                    Message::EvalResult(m) => Some(Event::EvalResult(m)),
                    Message::Progress(m) => Some(Event::Progress(m)),
                    _ => None,
                };
                let reply = match event {
                    Some(e) => core.step(e)?,
                    None => Some(refusal(RefusalKind::Invalid, format!("{} is not a report", r.message.kind()))),
                };
                answer(r, reply).await;
                Ok(())
            }
            Some((_, m)) = progress.next() => {
                if let Message::Progress(p) = m {
                    let _ = notices.send(Notice::Progress(p.clone()));
                    core.step_quietly(Event::Progress(p))?;
                }
                Ok(())
            }
            Some(l) = attempts.next() => {
                match l {
                    Liveness::Alive(k) => if let Some(a) = keys.parse_attempt(&k) {
                        core.step(Event::AttemptAlive(a))?;
                    },
                    Liveness::Gone(k) => if let Some(a) = keys.parse_attempt(&k) {
                        core.step(Event::AttemptGone(a))?;
                    },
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
            _ = protocol::peer::stopped(&mut stop) => break Ok(()),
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
    let counts = core.scheduler.counts();
    drop((hello, work, report, progress, attempts, peers));
    if let Ok(bus) = Arc::try_unwrap(bus) {
        let _ = bus.close().await;
    }
    result.map(|()| counts)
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
