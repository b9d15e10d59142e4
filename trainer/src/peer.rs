//! The trainer peer: asks the coordinator for training work, trains each assignment on its own
//! thread (resuming from the checkpoint the assignment names), streams progress, uploads every
//! checkpoint, and reports the end of the attempt: the final checkpoint, and when the run was
//! validated its best-validated checkpoint (uploaded too, unless it is the final one) and its
//! validation scores.
//!
//! Faults: a refused upload or report means the attempt was fenced (the coordinator gave the run
//! to someone else), so training stops and nothing more is sent for it. When the peer is told to
//! stop (SIGINT/SIGTERM in `sweep peer`), the running attempt checkpoints where it is, uploads
//! that checkpoint, reports itself interrupted, and the peer leaves.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use protocol::peer::{Client, PeerError, failed};
use protocol::run::RunSpec;
use protocol::transfer::{self, TransferOptions};
use protocol::{
    Assignment, CheckpointRef, FailureKind, LossTerm, Message, Progress, RunFinished,
    ValidationScore, Work,
};
use tokio::sync::mpsc;

use crate::device::ComputeDevice;
use crate::train::{Checkpoint, TrainError, TrainEvent, TrainPlan, Validator, train};
use lidar::source::{Purpose, Source};

/// Builds a run's [`Validator`] on the training thread: inference on the source's validation
/// split, which the evaluator provides (`evaluator::validate`).
pub trait MakeValidator: Send + Sync + std::fmt::Debug {
    /// The validator of `spec`'s source, reading real data under `data_root` when given.
    fn make(&self, spec: &RunSpec, data_root: Option<&Path>) -> Result<Box<dyn Validator>, String>;
}

/// How a trainer peer works.
#[derive(Clone, Debug)]
pub struct TrainerOptions {
    /// Where it computes.
    pub device: ComputeDevice,
    /// Where real datasets live (`<root>/<dataset name>`), unless the sweep names a path.
    pub data_root: Option<PathBuf>,
    /// Checkpoint transfer settings.
    pub transfer: TransferOptions,
    /// Progress is published at most this often (the last step is always published).
    pub progress_every: Duration,
    /// Validates runs whose spec asks for it (`eval_every`); without one such runs fail as
    /// misconfigured.
    pub validators: Option<Arc<dyn MakeValidator>>,
    /// Each attempt computes on its own rayon pool of this many threads; `None`: the process's
    /// shared pool. Several CPU trainers in one process each get their share of the cores, so
    /// that none forks its row copies and small GEMMs onto threads the others are using, and no
    /// idle pool thread spins beside them (BENCHMARKS.md, "Trainers on their own threads").
    pub threads: Option<usize>,
}

impl TrainerOptions {
    /// CPU, no data root, default transfers, progress twice a second.
    pub fn new(device: ComputeDevice) -> Self {
        TrainerOptions {
            device,
            data_root: None,
            transfer: TransferOptions::default(),
            progress_every: Duration::from_millis(500),
            validators: None,
            threads: None,
        }
    }
}

/// What the training thread sends to the async side.
enum FromTraining {
    Progress(Progress),
    Checkpoint { step: u64, bytes: Vec<u8> },
    Done(Result<Trained, TrainError>),
}

/// How a training thread ended without an error.
struct Trained {
    /// Stopped early by the cancel flag.
    cancelled: bool,
    /// The validation scores.
    validation: Vec<ValidationScore>,
    /// The best-validated network.
    best: Best,
}

/// Where a finished run's best-validated network is.
enum Best {
    /// The run was not validated.
    None,
    /// The final checkpoint scored best.
    Final,
    /// An earlier network: its evaluable checkpoint's step and bytes, still to upload.
    Earlier { step: u64, bytes: Vec<u8> },
}

/// Serves training work until the coordinator says the sweep is finished or the peer is told to
/// stop. Everything it logs is inside a `peer` span (peer id, role), and each attempt's inside an
/// `attempt` span (run id, attempt number), the training thread's too.
#[tracing::instrument(name = "peer", skip_all, fields(peer = %client.peer(), role = "trainer"))]
pub async fn serve(client: &mut Client, opts: &TrainerOptions) -> Result<(), PeerError> {
    while let Some(work) = client.next_task().await? {
        if let Work::Train(assignment) = work {
            train_attempt(client, assignment, opts).await;
        }
    }
    Ok(())
}

/// One training attempt, from its assignment to its report.
#[tracing::instrument(name = "attempt", skip_all, fields(run = %a.attempt.work, attempt = a.attempt.number))]
async fn train_attempt(client: &Client, a: Assignment, opts: &TrainerOptions) {
    let attempt = a.attempt;
    // No token per attempt: the peer's own liveliness token stands for every attempt it holds
    // (a dead peer's attempts are fenced with it), and a new token key per attempt made Zenoh's
    // key matching, and so every message, slower with each attempt a coordinator had seen.
    tracing::info!(resume = ?a.resume.map(|r| r.step), "training");
    let plan = match TrainPlan::new(&a.spec) {
        Ok(p) => p,
        Err(e) => return client.deliver(&failed(attempt, e.failure_kind(), e.to_string())).await,
    };
    let period = protocol::peer::heartbeat_period(a.lease_ms);
    let starting =
        protocol::peer::starting_progress(attempt, a.resume.map_or(0, |r| r.step), a.spec.steps);
    let resume = match a.resume {
        None => None,
        Some(r) => match client
            .with_heartbeat(&starting, period, fetch_checkpoint(client, &r, &opts.transfer))
            .await
        {
            Ok(c) => Some(c),
            Err(text) => {
                return client.deliver(&failed(attempt, FailureKind::Checkpoint, text)).await;
            }
        },
    };
    let device = match opts.device.burn() {
        Ok(d) => d,
        Err(text) => {
            return client.deliver(&failed(attempt, FailureKind::InvalidConfig, text)).await;
        }
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let (tx, mut rx) = mpsc::unbounded_channel();
    // Until the first step reports, the heartbeat says where the attempt starts.
    let mut last = starting;
    let mut heartbeat = tokio::time::interval(period);
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let pool = opts.threads.map(|n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(move |i| format!("train-{}-{i}", attempt.work.short()))
            .build()
    });
    let pool = match pool.transpose() {
        Ok(pool) => pool,
        Err(e) => {
            let text = format!("cannot start the training thread pool: {e}");
            return client.deliver(&failed(attempt, FailureKind::Internal, text)).await;
        }
    };
    let worker = {
        let (cancel, data_root, spec) = (Arc::clone(&cancel), opts.data_root.clone(), a.spec);
        let validators = opts.validators.clone();
        let every = opts.progress_every;
        let span = tracing::Span::current();
        std::thread::Builder::new().name(format!("train-{}", attempt.work.short())).spawn(
            move || {
                let _span = span.enter();
                let work = || {
                    let source = Source::open(
                        &spec.source,
                        Purpose::Train,
                        spec.data.train_scans,
                        data_root.as_deref(),
                    )?;
                    let validator = match (&validators, spec.eval_every) {
                        (_, 0) | (None, _) => None,
                        (Some(v), _) => Some(
                            v.make(&spec, data_root.as_deref())
                                .map_err(|detail| TrainError::Validation { step: 0, detail })?,
                        ),
                    };
                    let mut last = std::time::Instant::now() - every;
                    let outcome = train(
                        &plan,
                        Arc::new(source),
                        resume.as_ref(),
                        &device,
                        validator.as_deref(),
                        &cancel,
                        &mut |event| match event {
                            TrainEvent::Started { .. } => {}
                            TrainEvent::Step(r) => {
                                if last.elapsed() >= every || r.step == r.total {
                                    last = std::time::Instant::now();
                                    let _ = tx.send(FromTraining::Progress(Progress {
                                        attempt,
                                        done: r.step,
                                        total: r.total,
                                        losses: r
                                            .terms
                                            .iter()
                                            .map(|(n, v)| LossTerm { name: n.clone(), value: *v })
                                            .chain([LossTerm {
                                                name: "total".into(),
                                                value: r.loss,
                                            }])
                                            .collect(),
                                        lr: r.lr,
                                        scans_per_s: r.scans_per_s,
                                    }));
                                }
                            }
                            TrainEvent::Checkpoint(c) => {
                                let _ = tx.send(FromTraining::Checkpoint {
                                    step: c.step,
                                    bytes: c.to_bytes(),
                                });
                            }
                            TrainEvent::Validated { .. } => {}
                        },
                    )?;
                    let ck = &outcome.checkpoint;
                    let validation = ck
                        .validation
                        .iter()
                        .map(|v| ValidationScore { step: v.step, miou: v.miou })
                        .collect();
                    let best = match &ck.best {
                        None => Best::None,
                        Some(b) if b.at.step == ck.step => Best::Final,
                        Some(_) => {
                            let best = ck.best_checkpoint().expect("invariant: a best network");
                            Best::Earlier { step: best.step, bytes: best.to_bytes() }
                        }
                    };
                    Ok(Trained { cancelled: outcome.cancelled, validation, best })
                };
                let result = match pool {
                    None => work(),
                    Some(pool) => pool.install(|| {
                        let _span = span.enter();
                        work()
                    }),
                };
                let _ = tx.send(FromTraining::Done(result));
            },
        )
    };
    let worker = match worker {
        Ok(w) => w,
        Err(e) => {
            let text = format!("cannot start the training thread: {e}");
            return client.deliver(&failed(attempt, FailureKind::Internal, text)).await;
        }
    };
    let mut stop = client.stop_signal();
    let mut last_upload: Option<CheckpointRef> = None;
    let mut fenced = false;
    let result = loop {
        let message = tokio::select! {
            m = rx.recv() => m,
            // The lease lives while the training thread does, whatever a step takes; a frozen
            // or dead process sends nothing and is fenced.
            _ = heartbeat.tick(), if !fenced => {
                if !worker.is_finished() {
                    client.progress(protocol::peer::heartbeat(&last)).await;
                }
                continue;
            }
            _ = protocol::peer::stopped(&mut stop), if !cancel.load(Ordering::Relaxed) => {
                tracing::info!("stopping: checkpointing the running attempt");
                cancel.store(true, Ordering::Relaxed);
                continue;
            }
        };
        match message {
            None => break Err(TrainError::Checkpoint("the training thread vanished".into())),
            Some(FromTraining::Progress(p)) if !fenced => {
                last = p.clone();
                client.progress(p).await;
            }
            Some(FromTraining::Progress(_)) => {}
            Some(FromTraining::Checkpoint { step, bytes }) if !fenced => {
                match client
                    .with_heartbeat(&last, period, upload(client, attempt, step, &bytes, opts))
                    .await
                {
                    Ok(r) => last_upload = Some(r),
                    Err(e) => {
                        // Refused: fenced. Anything else: the lease will tell; stop either way,
                        // since a run whose checkpoints cannot be stored loses its work.
                        tracing::warn!(error = %e, "checkpoint upload failed; abandoning the attempt");
                        fenced = true;
                        cancel.store(true, Ordering::Relaxed);
                    }
                }
            }
            Some(FromTraining::Checkpoint { .. }) => {}
            Some(FromTraining::Done(r)) => break r,
        }
    };
    let _ = worker.join();
    if fenced {
        return;
    }
    let message = match (result, last_upload) {
        (Ok(t), Some(checkpoint)) if !t.cancelled => {
            let best = match t.best {
                Best::None => None,
                Best::Final => Some(checkpoint),
                Best::Earlier { step, bytes } => {
                    let upload = upload(client, attempt, step, &bytes, opts);
                    match client.with_heartbeat(&last, period, upload).await {
                        Ok(r) => Some(r),
                        Err(e) => {
                            tracing::warn!(error = %e, "best checkpoint upload failed");
                            return;
                        }
                    }
                }
            };
            Message::RunFinished(RunFinished {
                attempt,
                checkpoint,
                best,
                validation: t.validation,
            })
        }
        (Ok(t), None) if !t.cancelled => {
            failed(attempt, FailureKind::Internal, "no final checkpoint".into())
        }
        (Ok(_), at) => failed(
            attempt,
            FailureKind::Interrupted,
            format!("peer stopping; checkpoint at step {}", at.map_or(0, |c| c.step)),
        ),
        (Err(e), _) => failed(attempt, e.failure_kind(), e.to_string()),
    };
    client.deliver(&message).await;
}

/// Uploads one checkpoint file of `attempt` to the coordinator's artifact store.
async fn upload(
    client: &Client,
    attempt: protocol::Attempt,
    step: u64,
    bytes: &[u8],
    opts: &TrainerOptions,
) -> Result<CheckpointRef, transfer::TransferError> {
    transfer::upload(client.bus(), client.keys(), attempt, step, bytes, &opts.transfer).await
}

async fn fetch_checkpoint(
    client: &Client,
    r: &CheckpointRef,
    opts: &TransferOptions,
) -> Result<Checkpoint, String> {
    let bytes = transfer::fetch(client.bus(), client.keys(), r, opts)
        .await
        .map_err(|e| format!("cannot fetch the resume checkpoint: {e}"))?;
    Checkpoint::from_bytes(&bytes).map_err(|e| format!("resume checkpoint {}: {e}", r.hash.hex()))
}
