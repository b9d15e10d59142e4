//! What orchestration costs per run, over the wire: the real coordinator ([`serve`], with its
//! SQLite store and artifact store in a temporary run directory) on a loopback Zenoh endpoint,
//! and simulated trainer and evaluator peers in the same process, each with its own [`Bus`]
//! session connected to that endpoint and speaking the real protocol through
//! [`protocol::peer::Client`] with a no-op method:
//!
//! - a trainer asks for work, declares its attempt's liveliness token, uploads a small fake
//!   checkpoint (4 KiB by default, unique per run) with [`transfer::upload`] and reports
//!   `RunFinished` at once;
//! - an evaluator asks for work, declares its token, fetches the checkpoint with
//!   [`transfer::fetch`] and reports an all-zero 10 × 10 confusion matrix.
//!
//! Printed: dispatch latency over the wire (WorkRequest sent → assignment received, median and
//! p99, for the requests that got work), the time of each other protocol step, the sweep's wall
//! time divided by its runs, and the process's resident memory (coordinator and peers share the
//! process). At the end the store is read back: every run must be done, trained and scored
//! exactly once per target, and the store must pass its integrity check.
//!
//! Two ablations leave out a step real peers take, to attribute the cost: `--no-attempt-tokens`
//! (no liveliness token per attempt) and `--no-fetch` (evaluators score without fetching).
//!
//! `cargo run --release -p coordinator --example orchestration_overhead -- [--runs N]`
//! (see `--help` for the peer counts, checkpoint size and the scheduler's idle retry).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use clap::Parser;
use coordinator::scheduler::{self, AttemptOutcome, Counts, RunStatus};
use coordinator::serve::{Notice, ServeOptions, coordinator_id, serve};
use coordinator::spec;
use coordinator::store::Store;
use protocol::peer::{Client, PeerError};
use protocol::transfer::{self, TransferOptions};
use protocol::{
    Bus, BusConfig, ConfusionMatrix, Device, EvalResult, Id, Keys, Message, PeerHello, Role,
    RunFinished, Work,
};
use tokio::sync::{mpsc, watch};

/// Orchestration overhead of the coordinator over loopback Zenoh, with no-op peers.
#[derive(Parser, Debug)]
struct Args {
    /// Runs in the sweep (each evaluated on two targets).
    #[arg(long, default_value_t = 200)]
    runs: u64,
    /// Simulated trainer peers.
    #[arg(long, default_value_t = 4)]
    trainers: usize,
    /// Simulated evaluator peers.
    #[arg(long, default_value_t = 2)]
    evaluators: usize,
    /// Size of each fake checkpoint in bytes.
    #[arg(long, default_value_t = 4096)]
    checkpoint_bytes: usize,
    /// What `Work::Idle` tells a peer to wait, in ms (the scheduler's default is 1000).
    #[arg(long)]
    idle_retry_ms: Option<u64>,
    /// Ablation: peers declare no attempt liveliness tokens (real peers do).
    #[arg(long)]
    no_attempt_tokens: bool,
    /// Ablation: evaluators do not fetch the checkpoint (real evaluators do).
    #[arg(long)]
    no_fetch: bool,
}

/// What the simulated peers do.
#[derive(Clone, Copy)]
struct PeerOptions {
    checkpoint_bytes: usize,
    tokens: bool,
    fetch: bool,
}

/// Timings one peer collected.
#[derive(Default)]
struct Samples {
    /// WorkRequest → `Train` or `Evaluate`.
    dispatch: Vec<Duration>,
    /// WorkRequest → `Idle` (the peer then waits `retry_after_ms`).
    idle: Vec<Duration>,
    /// Declaring the attempt's liveliness token.
    token: Vec<Duration>,
    /// Uploading the checkpoint (trainers).
    upload: Vec<Duration>,
    /// Fetching the checkpoint (evaluators).
    fetch: Vec<Duration>,
    /// `RunFinished` or `EvalResult` sent → `Ack`.
    report: Vec<Duration>,
    /// `RunFinished` refused because the coordinator had not yet recorded the stored checkpoint,
    /// and sent again.
    early_reports: u64,
}

impl Samples {
    fn merge(&mut self, other: Samples) {
        self.dispatch.extend(other.dispatch);
        self.idle.extend(other.idle);
        self.token.extend(other.token);
        self.upload.extend(other.upload);
        self.fetch.extend(other.fetch);
        self.report.extend(other.report);
        self.early_reports += other.early_reports;
    }
}

/// The sweep: `runs` seeds of one smoke-profile run, two synthetic targets.
fn sweep_text(runs: u64) -> String {
    format!(
        "name: overhead\nprofile: smoke\nsource: synthetic-kitti\n\
         targets: [synthetic-kitti, synthetic-poss]\nseeds: {runs}\n"
    )
}

/// A checkpoint of `size` bytes that no other run has (the run id, then a counter pattern).
fn fake_checkpoint(run: Id, size: usize) -> Vec<u8> {
    let mut bytes: Vec<u8> = run.0.iter().copied().cycle().take(size.min(16)).collect();
    bytes.extend((bytes.len()..size).map(|i| (i % 251) as u8));
    bytes
}

/// One simulated peer: hello, then work until the coordinator says the sweep is finished.
async fn peer(
    role: Role,
    bus: BusConfig,
    keys: Keys,
    stop: watch::Receiver<bool>,
    o: PeerOptions,
) -> Result<Samples> {
    let checkpoint_bytes = o.checkpoint_bytes;
    let bus = Bus::open(&bus).await.context("peer session")?;
    let hello = PeerHello {
        peer: Id::random(),
        role,
        device: Device::Cpu,
        cores: 1,
        slots: 1,
        datasets: Vec::new(),
        software: "orchestration_overhead".into(),
    };
    let (mut client, _welcome) = Client::connect(bus, keys, hello, stop).await?;
    let opts = TransferOptions::default();
    let mut s = Samples::default();
    loop {
        let asked = Instant::now();
        let work = match client.next_work().await {
            Ok(w) => w,
            // Told to stop: the coordinator is gone (the sweep ended while this peer waited).
            Err(PeerError::Stopped) => return Ok(s),
            Err(e) => return Err(e.into()),
        };
        let took = asked.elapsed();
        match work {
            Work::Train(a) => {
                s.dispatch.push(took);
                let t = Instant::now();
                let _token =
                    if o.tokens { Some(client.attempt_token(&a.attempt).await?) } else { None };
                s.token.push(t.elapsed());
                let bytes = fake_checkpoint(a.attempt.work, checkpoint_bytes);
                let t = Instant::now();
                let checkpoint = transfer::upload(
                    client.bus(),
                    client.keys(),
                    a.attempt,
                    a.spec.steps,
                    &bytes,
                    &opts,
                )
                .await
                .with_context(|| format!("upload of run {}", a.attempt.work))?;
                s.upload.push(t.elapsed());
                let t = Instant::now();
                let finished = Message::RunFinished(RunFinished { attempt: a.attempt, checkpoint });
                // The store tells the coordinator's loop of the checkpoint before it answers the
                // last chunk, but the loop may pick up our report first; the refusal says so.
                let mut tries = 0;
                loop {
                    match client.report(&finished).await {
                        Ok(()) => break,
                        Err(PeerError::Refused(reason))
                            if reason.contains("upload it first") && tries < 100 =>
                        {
                            tries += 1;
                            s.early_reports += 1;
                            tokio::time::sleep(Duration::from_millis(5)).await;
                        }
                        Err(e) => return Err(e).context("RunFinished"),
                    }
                }
                s.report.push(t.elapsed());
            }
            Work::Evaluate(task) => {
                s.dispatch.push(took);
                let t = Instant::now();
                let _token =
                    if o.tokens { Some(client.attempt_token(&task.attempt).await?) } else { None };
                s.token.push(t.elapsed());
                if o.fetch {
                    let t = Instant::now();
                    let bytes =
                        transfer::fetch(client.bus(), client.keys(), &task.checkpoint, &opts)
                            .await
                            .with_context(|| format!("fetch for run {}", task.run))?;
                    s.fetch.push(t.elapsed());
                    ensure!(
                        bytes == fake_checkpoint(task.run, checkpoint_bytes),
                        "run {}: fetched checkpoint differs from the uploaded one",
                        task.run
                    );
                }
                let classes = evaluator::score::CLASSES;
                let result = EvalResult {
                    attempt: task.attempt,
                    run: task.run,
                    target_index: task.target_index,
                    confusion: ConfusionMatrix {
                        classes: u16::try_from(classes)?,
                        counts: vec![0; classes * classes],
                    },
                    scans: 0,
                };
                let t = Instant::now();
                client.report(&Message::EvalResult(result)).await.context("EvalResult")?;
                s.report.push(t.elapsed());
            }
            Work::Idle { retry_after_ms } => {
                s.idle.push(took);
                if client.pause(Duration::from_millis(retry_after_ms)).await.is_err() {
                    return Ok(s);
                }
            }
            Work::Finished => return Ok(s),
        }
    }
}

/// `(VmRSS, VmHWM)` of this process in KiB.
fn rss_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn free_endpoint() -> Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

fn ms(d: Duration) -> String {
    format!("{:.2} ms", d.as_secs_f64() * 1e3)
}

/// `median / p99 / max (n)` of a sample, or `-` when empty.
fn summary(samples: &mut [Duration]) -> String {
    if samples.is_empty() {
        return "-".into();
    }
    samples.sort();
    let n = samples.len();
    let p99 = samples[(n * 99).div_ceil(100).saturating_sub(1)];
    format!("median {}  p99 {}  max {}  (n={n})", ms(samples[n / 2]), ms(p99), ms(samples[n - 1]))
}

/// Every run done, trained once and scored once per target; the store sound.
fn check_store(run_dir: &Path, runs: u64, targets: usize) -> Result<()> {
    let store = Store::open(run_dir)?;
    let s = store.load()?;
    ensure!(s.runs.len() as u64 == runs, "store holds {} runs, not {runs}", s.runs.len());
    if let Some(r) = s.runs.iter().find(|r| r.status != RunStatus::Done) {
        bail!("run {} is {:?}", r.id, r.status);
    }
    let finished = |train: bool| {
        s.attempts
            .iter()
            .filter(|a| a.target_index.is_none() == train)
            .filter(|a| a.outcome == Some(AttemptOutcome::Finished))
            .count() as u64
    };
    ensure!(finished(true) == runs, "{} finished training attempts", finished(true));
    let evals = runs * targets as u64;
    ensure!(finished(false) == evals, "{} finished evaluations, not {evals}", finished(false));
    ensure!(s.metrics.len() as u64 == evals, "{} scores, not {evals}", s.metrics.len());
    let problems = store.integrity_check()?;
    ensure!(problems.is_empty(), "store integrity: {problems:?}");
    Ok(())
}

struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh=error,coordinator::serve=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let sweep = spec::parse(&sweep_text(args.runs))
        .map_err(|d| anyhow::anyhow!("the generated sweep is invalid: {d:?}"))?;
    let runs: Vec<spec::Run> = sweep.runs().collect();
    let targets = sweep.targets().len();
    let dir = TempDir(std::env::temp_dir().join(format!(
        "orchestration-overhead-{}-{}",
        std::process::id(),
        Id::random().short()
    )));
    std::fs::create_dir_all(&dir.0)?;
    let endpoint = free_endpoint()?;
    let mut config = scheduler::Config::new(sweep.name(), coordinator_id());
    if let Some(idle) = args.idle_retry_ms {
        config.idle_retry_ms = idle;
    }
    let idle_retry_ms = config.idle_retry_ms;
    let opts = ServeOptions {
        run_dir: dir.0.clone(),
        bus: BusConfig { listen: vec![endpoint.clone()], ..BusConfig::default() },
        namespace: sweep.name().to_string(),
        scheduler: config,
        tick: Duration::from_millis(250),
        linger: Duration::from_millis(300),
    };
    let keys = Keys::new(sweep.name())?;
    let total = runs.len();
    let name = sweep.name().to_string();
    let rss_start = rss_kib().0;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let (samples, wall, counts, rss_serving, rss_done) = runtime.block_on(async move {
        let (stop_tx, stop) = watch::channel(false);
        let (notice_tx, mut notices) = mpsc::unbounded_channel();
        let (ready_tx, mut ready) = watch::channel(false);
        let serving = {
            let stop = stop.clone();
            tokio::spawn(async move { serve(&name, runs, &opts, notice_tx, ready_tx, stop).await })
        };
        ready.wait_for(|r| *r).await.context("the coordinator stopped before serving")?;
        let rss_serving = rss_kib().0;
        // The sweep is over once the counts say every run is terminal.
        let (done_tx, done_rx) = tokio::sync::oneshot::channel::<Instant>();
        tokio::spawn(async move {
            let mut done_tx = Some(done_tx);
            while let Some(n) = notices.recv().await {
                if let Notice::Counts(c) = n
                    && c.done + c.failed == total
                    && let Some(tx) = done_tx.take()
                {
                    let _ = tx.send(Instant::now());
                }
            }
        });
        let start = Instant::now();
        let peer_options = PeerOptions {
            checkpoint_bytes: args.checkpoint_bytes,
            tokens: !args.no_attempt_tokens,
            fetch: !args.no_fetch,
        };
        let peer_bus = BusConfig { connect: vec![endpoint], ..BusConfig::default() };
        let roles = std::iter::repeat_n(Role::Trainer, args.trainers)
            .chain(std::iter::repeat_n(Role::Evaluator, args.evaluators));
        let peers: Vec<_> = roles
            .map(|role| {
                let (bus, keys, stop) = (peer_bus.clone(), keys.clone(), stop.clone());
                tokio::spawn(peer(role, bus, keys, stop, peer_options))
            })
            .collect();
        let done_at = tokio::time::timeout(Duration::from_secs(600), done_rx)
            .await
            .context("the sweep did not finish within 10 minutes")?
            .context("the coordinator stopped before the sweep was done")?;
        let wall = done_at - start;
        let rss_done = rss_kib();
        let counts: Counts = serving.await.context("coordinator task")??;
        // Peers that were waiting out an idle reply missed the coordinator's last `Finished`.
        let _ = stop_tx.send(true);
        let mut samples = Samples::default();
        for p in peers {
            samples.merge(p.await.context("peer task")??);
        }
        anyhow::Ok((samples, wall, counts, rss_serving, rss_done))
    })?;
    runtime.shutdown_timeout(Duration::from_secs(2));
    ensure!(counts.done == total, "coordinator ended with {counts:?}");
    check_store(&dir.0, args.runs, targets)?;

    let mut s = samples;
    let runs = args.runs as f64;
    println!(
        "orchestration_overhead: {} runs × {targets} targets, {} trainers + {} evaluators, \
         {} B checkpoints, idle retry {idle_retry_ms} ms{}{}",
        args.runs,
        args.trainers,
        args.evaluators,
        args.checkpoint_bytes,
        if args.no_attempt_tokens { ", no attempt tokens" } else { "" },
        if args.no_fetch { ", no fetch" } else { "" },
    );
    println!("  dispatch (WorkRequest → assignment)  {}", summary(&mut s.dispatch));
    println!("  WorkRequest → Idle                   {}", summary(&mut s.idle));
    println!("  attempt token declared               {}", summary(&mut s.token));
    println!("  checkpoint upload                    {}", summary(&mut s.upload));
    println!("  checkpoint fetch                     {}", summary(&mut s.fetch));
    println!("  report → Ack                         {}", summary(&mut s.report));
    println!(
        "  RunFinished sent before the coordinator recorded the checkpoint: {}",
        s.early_reports
    );
    println!(
        "  sweep wall time {:.2} s: {} per run ({:.1} runs/s); {} trainer-time per run",
        wall.as_secs_f64(),
        ms(wall.div_f64(runs)),
        runs / wall.as_secs_f64(),
        ms(wall.mul_f64(args.trainers as f64 / runs)),
    );
    println!(
        "  process RSS: {:.1} MiB at start, {:.1} MiB serving (no peers yet), \
         {:.1} MiB at the end, peak {:.1} MiB (coordinator and peers share the process)",
        rss_start as f64 / 1024.0,
        rss_serving as f64 / 1024.0,
        rss_done.0 as f64 / 1024.0,
        rss_done.1 as f64 / 1024.0
    );
    println!("  store checked: every run done, trained once, scored once per target");
    Ok(())
}
