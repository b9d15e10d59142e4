//! The evaluator peer: asks the coordinator for evaluation tasks, fetches the run's checkpoint by
//! hash (keeping the last one, since a run's targets usually come one after another), runs
//! inference over the target split on its own thread, and reports the confusion matrix.
//!
//! A refused report means the task was fenced; nothing more is sent for it. Told to stop, the
//! peer cancels the running inference and leaves: the lease hands the task to another peer.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use lidar::source::{Purpose, Source, dataset_of};
use protocol::peer::{Client, PeerError, failed};
use protocol::transfer::{self, TransferOptions};
use protocol::{EvalResult, EvalTask, FailureKind, Message, Progress, Sha256, Work};
use tokio::sync::mpsc;
use trainer::device::ComputeDevice;
use trainer::train::Checkpoint;

use crate::infer::{InferConfig, InferError, infer};

/// Scans per inference pass.
pub const EVAL_BATCH: usize = 2;

/// How an evaluator peer works.
#[derive(Clone, Debug)]
pub struct EvaluatorOptions {
    /// Where it computes.
    pub device: ComputeDevice,
    /// Where real datasets live (`<root>/<dataset name>`), unless the sweep names a path.
    pub data_root: Option<PathBuf>,
    /// Checkpoint transfer settings.
    pub transfer: TransferOptions,
}

impl EvaluatorOptions {
    /// CPU, no data root, default transfers.
    pub fn new(device: ComputeDevice) -> Self {
        EvaluatorOptions { device, data_root: None, transfer: TransferOptions::default() }
    }
}

enum FromInference {
    Progress(Progress),
    Done(Result<(protocol::ConfusionMatrix, u64), (FailureKind, String)>),
}

/// Serves evaluation work until the sweep is finished or the peer is told to stop. Everything it
/// logs is inside a `peer` span (peer id, role), and each task's inside an `attempt` span (run id,
/// attempt number, target), the inference thread's too.
#[tracing::instrument(name = "peer", skip_all, fields(peer = %client.peer(), role = "evaluator"))]
pub async fn serve(client: &mut Client, opts: &EvaluatorOptions) -> Result<(), PeerError> {
    let mut cache: Option<(Sha256, Arc<Checkpoint>)> = None;
    while let Some(work) = client.next_task().await? {
        if let Work::Evaluate(task) = work {
            evaluate(client, task, opts, &mut cache).await;
        }
    }
    Ok(())
}

#[tracing::instrument(
    name = "attempt",
    skip_all,
    fields(run = %task.run, attempt = task.attempt.number, target = task.target.name())
)]
async fn evaluate(
    client: &Client,
    task: EvalTask,
    opts: &EvaluatorOptions,
    cache: &mut Option<(Sha256, Arc<Checkpoint>)>,
) {
    let attempt = task.attempt;
    // No token per attempt: the peer's own liveliness token stands for every attempt it holds
    // (a dead peer's attempts are fenced with it), and a new token key per attempt made Zenoh's
    // key matching, and so every message, slower with each attempt a coordinator had seen.
    tracing::info!("evaluating");
    let checkpoint = match cache {
        Some((hash, c)) if *hash == task.checkpoint.hash => Arc::clone(c),
        _ => {
            let starting = protocol::peer::starting_progress(attempt, 0, 0);
            let period = protocol::peer::heartbeat_period(task.lease_ms);
            let fetch =
                transfer::fetch(client.bus(), client.keys(), &task.checkpoint, &opts.transfer);
            let fetched = client
                .with_heartbeat(&starting, period, fetch)
                .await
                .map_err(|e| e.to_string())
                .and_then(|b| Checkpoint::from_bytes(&b).map_err(|e| e.to_string()));
            match fetched {
                Ok(c) => {
                    let c = Arc::new(c);
                    *cache = Some((task.checkpoint.hash, Arc::clone(&c)));
                    c
                }
                Err(text) => {
                    return client.deliver(&failed(attempt, FailureKind::Checkpoint, text)).await;
                }
            }
        }
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let (tx, mut rx) = mpsc::unbounded_channel();
    let worker = {
        let (cancel, data_root, device) =
            (Arc::clone(&cancel), opts.data_root.clone(), opts.device);
        let task = task.clone();
        let span = tracing::Span::current();
        std::thread::Builder::new().name(format!("eval-{}", attempt.work.short())).spawn(
            move || {
                let _span = span.enter();
                let result = run_inference(&task, &checkpoint, device, data_root, &cancel, &tx);
                let _ = tx.send(FromInference::Done(result));
            },
        )
    };
    let worker = match worker {
        Ok(w) => w,
        Err(e) => {
            let text = format!("cannot start the inference thread: {e}");
            return client.deliver(&failed(attempt, FailureKind::Internal, text)).await;
        }
    };
    let mut stop = client.stop_signal();
    // A scan that takes longer than the lease (a big network on a slow device) must not fence
    // the attempt: its lease lives while the inference thread does.
    let mut last = protocol::peer::starting_progress(attempt, 0, 0);
    let mut heartbeat = tokio::time::interval(protocol::peer::heartbeat_period(task.lease_ms));
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let result = loop {
        tokio::select! {
            _ = heartbeat.tick() => {
                if !worker.is_finished() {
                    client.progress(protocol::peer::heartbeat(&last)).await;
                }
            }
            m = rx.recv() => match m {
                Some(FromInference::Progress(p)) => {
                    last = p.clone();
                    client.progress(p).await;
                }
                Some(FromInference::Done(r)) => break r,
                None => break Err((FailureKind::Internal, "the inference thread vanished".into())),
            },
            _ = protocol::peer::stopped(&mut stop), if !cancel.load(Ordering::Relaxed) => {
                cancel.store(true, Ordering::Relaxed);
            }
        }
    };
    let message = match result {
        Ok((confusion, scans)) => Message::EvalResult(EvalResult {
            attempt,
            run: task.run,
            target_index: task.target_index,
            checkpoint_kind: task.checkpoint_kind,
            confusion,
            scans,
        }),
        Err((kind, text)) => failed(attempt, kind, text),
    };
    client.deliver(&message).await;
}

fn run_inference(
    task: &EvalTask,
    checkpoint: &Checkpoint,
    device: ComputeDevice,
    data_root: Option<PathBuf>,
    cancel: &AtomicBool,
    tx: &mpsc::UnboundedSender<FromInference>,
) -> Result<(protocol::ConfusionMatrix, u64), (FailureKind, String)> {
    let device = device.burn().map_err(|t| (FailureKind::InvalidConfig, t))?;
    let net = checkpoint.network(&device).map_err(|e| (e.failure_kind(), e.to_string()))?;
    let source = Source::open(
        &task.target,
        Purpose::Evaluate,
        task.spec.data.eval_scans,
        data_root.as_deref(),
    )
    .map_err(|e| (FailureKind::Data, e.to_string()))?;
    let cfg =
        InferConfig::new(dataset_of(&task.target), task.spec.model.voxel_size as f32, EVAL_BATCH)
            .map_err(|e| (FailureKind::InvalidConfig, e.to_string()))?;
    let attempt = task.attempt;
    let inference = infer(
        &net.unet,
        &cfg,
        source.len(),
        |i| source.read(i),
        |p| {
            let _ = tx.send(FromInference::Progress(Progress {
                attempt,
                done: p.scans_done as u64,
                total: p.total as u64,
                losses: Vec::new(),
                lr: 0.0,
                scans_per_s: p.scans_done as f64 / p.elapsed.as_secs_f64().max(1e-9),
            }));
        },
        cancel,
    )
    .map_err(|e| match e {
        InferError::Cancelled { .. } => (FailureKind::Interrupted, e.to_string()),
        InferError::Load { .. } => (FailureKind::Data, e.to_string()),
        other => (FailureKind::Internal, other.to_string()),
    })?;
    Ok((inference.confusion.to_wire(), inference.scans as u64))
}
