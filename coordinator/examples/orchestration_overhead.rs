//! What orchestration costs per run, over the wire: the real coordinator ([`serve`], with its
//! SQLite store and artifact store in a temporary run directory) on a loopback Zenoh endpoint,
//! and simulated trainer and evaluator peers in the same process, each with its own [`Bus`]
//! session connected to that endpoint and speaking the real protocol through
//! [`protocol::peer::Client`] with a no-op method:
//!
//! - a trainer asks for work, uploads a small fake checkpoint (4 KiB by default, unique per run)
//!   with [`transfer::upload`] and reports `RunFinished` at once;
//! - an evaluator asks for work, fetches the checkpoint with [`transfer::fetch`] and reports an
//!   all-zero 10 × 10 confusion matrix.
//!
//! Like real peers, each holds only its own liveliness token, which stands for all its attempts.
//!
//! Printed: dispatch latency over the wire (WorkRequest sent → assignment received, median and
//! p99, for the requests that got work), the time of each other protocol step, the sweep's wall
//! time divided by its runs, and the process's resident memory (coordinator and peers share the
//! process). At the end the store is read back: every run must be done, trained and scored
//! exactly once per target, and the store must pass its integrity check.
//!
//! One ablation leaves out a step real peers take, to attribute the cost: `--no-fetch`
//! (evaluators score without fetching).
//!
//! `cargo run --release -p coordinator --example orchestration_overhead -- [--runs N]`
//! (see `--help` for the peer counts, checkpoint size and the scheduler's idle retry).

#[path = "common/sim_peer.rs"]
mod sim_peer;

use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use clap::Parser;
use coordinator::scheduler::{self, Counts};
use coordinator::serve::{Notice, ServeOptions, coordinator_id, serve};
use protocol::{BusConfig, Id, Keys, Role};
use sim_peer::{
    PeerOptions, Samples, TempDir, check_store, free_endpoint, ms, open_bus, peer, summary,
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
    /// Ablation: evaluators do not fetch the checkpoint (real evaluators do).
    #[arg(long)]
    no_fetch: bool,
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

fn main() -> Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh=error,coordinator::serve=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let sweep = spec::parse(&sim_peer::sweep_text("overhead", args.runs))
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
        let peer_options =
            PeerOptions { checkpoint_bytes: args.checkpoint_bytes, fetch: !args.no_fetch };
        let peer_bus = BusConfig { connect: vec![endpoint], ..BusConfig::default() };
        let roles = std::iter::repeat_n(Role::Trainer, args.trainers)
            .chain(std::iter::repeat_n(Role::Evaluator, args.evaluators));
        let peers: Vec<_> = roles
            .map(|role| {
                let (bus, keys, stop) = (peer_bus.clone(), keys.clone(), stop.clone());
                tokio::spawn(async move {
                    peer(role, open_bus(&bus).await?, keys, stop, peer_options).await
                })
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
         {} B checkpoints, idle retry {idle_retry_ms} ms{}",
        args.runs,
        args.trainers,
        args.evaluators,
        args.checkpoint_bytes,
        if args.no_fetch { ", no fetch" } else { "" },
    );
    println!("  dispatch (WorkRequest → assignment)  {}", summary(&mut s.dispatch));
    println!("  WorkRequest → Idle                   {}", summary(&mut s.idle));
    println!("  checkpoint upload                    {}", summary(&mut s.upload));
    println!("  checkpoint fetch                     {}", summary(&mut s.fetch));
    println!("  report → Ack                         {}", summary(&mut s.report));
    println!(
        "  RunFinished sent before the coordinator recorded the checkpoint: {}",
        s.early_reports
    );
    println!("  attempts fenced (report or upload refused): {}", s.fenced);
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
