//! The coordinator at cluster scale: the real coordinator ([`serve`], with its SQLite store and
//! artifact store in a temporary run directory) in a process of its own, so that its memory and
//! CPU are measured alone, and 1,000 simulated peers (800 trainers and 200 evaluators by default)
//! in a few other processes, driving a 100k-run sweep over loopback Zenoh.
//!
//! A peer here is what a `sweep peer` slot is on the bus: its own Zenoh session (client mode by
//! default, connected to the coordinator's endpoint), its own peer id, its own liveliness token
//! and its own [`protocol::peer::Client`], doing the real protocol with the no-op method of
//! `common/sim_peer.rs` (4 KiB checkpoint uploaded by trainers, fetched by evaluators, an
//! all-zero confusion matrix reported). `--peer-processes` of them share one OS process and its
//! tokio runtime (Zenoh's own runtimes are per process too); nothing else is shared.
//!
//! The program re-executes itself: `--coordinator` is the coordinator process, `--peer-process`
//! a process of peers; without either it is the driver, which starts them, samples the
//! coordinator's `/proc/<pid>/status` (VmRSS, VmHWM) and `/proc/<pid>/stat` (utime + stime)
//! while the sweep runs, gathers the peers' timings and finally reads the store back: every run
//! done, trained once, scored once per target, and the store's integrity check clean.
//!
//! `cargo run --release -p coordinator --example scale` (100,000 runs, 1,000 peers);
//! `-- --runs 2000 --trainers 160 --evaluators 40` is the small mode.

#[path = "common/sim_peer.rs"]
mod sim_peer;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc as std_mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use clap::{Parser, ValueEnum};
use coordinator::scheduler::{self, RunStatus};
use coordinator::serve::{Notice, ServeOptions, coordinator_id, serve};
use coordinator::store::Store;
use protocol::bus::Mode;
use protocol::{BusConfig, Id, Keys, Role};
use sim_peer::{
    PeerOptions, Samples, TempDir, check_store, free_endpoint, ms, open_bus, peer, summary,
};
use tokio::sync::{mpsc, watch};

/// The sweep's name (and so its key-expression namespace).
const SWEEP: &str = "scale";

/// Sessions a process of peers opens at once.
const OPENING_AT_ONCE: usize = 8;

/// A cluster of simulated peers against the real coordinator in its own process.
#[derive(Parser, Debug)]
struct Args {
    /// Runs in the sweep (each evaluated on two targets).
    #[arg(long, default_value_t = 100_000)]
    runs: u64,
    /// Simulated trainer peers, in all.
    #[arg(long, default_value_t = 800)]
    trainers: usize,
    /// Simulated evaluator peers, in all.
    #[arg(long, default_value_t = 200)]
    evaluators: usize,
    /// OS processes the peers are spread over.
    #[arg(long, default_value_t = 4)]
    peer_processes: usize,
    /// How the peers' sessions join the coordinator's: `client` links each only to the
    /// coordinator; `peer` (what `sweep peer` uses) also lets them link to each other.
    #[arg(long, value_enum, default_value_t = PeerMode::Client)]
    peer_mode: PeerMode,
    /// Size of each fake checkpoint in bytes.
    #[arg(long, default_value_t = 4096)]
    checkpoint_bytes: usize,
    /// What `Work::Idle` tells a peer to wait, in ms (the scheduler's default is 1000).
    #[arg(long)]
    idle_retry_ms: Option<u64>,
    /// Give up when the sweep is not done after this many seconds.
    #[arg(long, default_value_t = 7200)]
    timeout_s: u64,
    /// Internal: be the coordinator process.
    #[arg(long, hide = true)]
    coordinator: bool,
    /// Internal: be a process of peers.
    #[arg(long, hide = true)]
    peer_process: bool,
    /// Internal: the coordinator's endpoint.
    #[arg(long, hide = true)]
    endpoint: Option<String>,
    /// Internal: the coordinator's run directory.
    #[arg(long, hide = true)]
    run_dir: Option<PathBuf>,
}

/// Zenoh mode of the peers' sessions.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum PeerMode {
    Client,
    Peer,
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
    if args.coordinator {
        coordinator_process(&args)
    } else if args.peer_process {
        peer_process(&args)
    } else {
        driver(&args)
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")
}

fn sweep(runs: u64) -> Result<spec::Sweep> {
    spec::parse(&sim_peer::sweep_text(SWEEP, runs))
        .map_err(|d| anyhow::anyhow!("the generated sweep is invalid: {d:?}"))
}

/// The coordinator process: serves the sweep; prints `serving` when it listens and
/// `done <seconds>` (since `serving`) once every run is terminal, then exits after the linger.
fn coordinator_process(args: &Args) -> Result<()> {
    let endpoint = args.endpoint.clone().context("--coordinator needs --endpoint")?;
    let run_dir = args.run_dir.clone().context("--coordinator needs --run-dir")?;
    let sweep = sweep(args.runs)?;
    let runs: Vec<spec::Run> = sweep.runs().collect();
    let total = runs.len();
    let mut config = scheduler::Config::new(sweep.name(), coordinator_id());
    if let Some(idle) = args.idle_retry_ms {
        config.idle_retry_ms = idle;
    }
    let opts = ServeOptions {
        run_dir,
        bus: BusConfig { listen: vec![endpoint], ..BusConfig::default() },
        namespace: sweep.name().to_string(),
        scheduler: config,
        tick: Duration::from_millis(250),
        linger: Duration::from_secs(2),
    };
    let name = sweep.name().to_string();
    runtime()?.block_on(async move {
        let (stop_tx, stop) = watch::channel(false);
        // A driver that dies closes our stdin: stop serving then rather than linger forever.
        std::thread::spawn(move || {
            let _ = std::io::stdin().read_to_end(&mut Vec::new());
            let _ = stop_tx.send(true);
        });
        let (notice_tx, mut notices) = mpsc::unbounded_channel();
        let (ready_tx, mut ready) = watch::channel(false);
        let serving =
            tokio::spawn(async move { serve(&name, runs, &opts, notice_tx, ready_tx, stop).await });
        ready.wait_for(|r| *r).await.context("the coordinator stopped before serving")?;
        let start = Instant::now();
        say("serving")?;
        while let Some(n) = notices.recv().await {
            if let Notice::Counts(c) = n
                && c.done + c.failed == total
            {
                say(&format!("done {} {} {}", start.elapsed().as_secs_f64(), c.done, c.failed))?;
                break;
            }
        }
        serving.await.context("coordinator task")??;
        anyhow::Ok(())
    })
}

fn say(line: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}

/// A process of `--trainers` + `--evaluators` peers; stops them when stdin closes, then prints
/// their timings, one `<kind> <ns>` line per sample.
fn peer_process(args: &Args) -> Result<()> {
    let endpoint = args.endpoint.clone().context("--peer-process needs --endpoint")?;
    let mode = match args.peer_mode {
        PeerMode::Client => Mode::Client,
        PeerMode::Peer => Mode::Peer,
    };
    let bus = BusConfig { mode, connect: vec![endpoint], ..BusConfig::default() };
    let keys = Keys::new(SWEEP)?;
    let options = PeerOptions { checkpoint_bytes: args.checkpoint_bytes, fetch: true };
    let (stop_tx, stop) = watch::channel(false);
    // The driver closes our stdin when the coordinator has exited: peers waiting out an Idle
    // reply or retrying a request to the gone coordinator stop then.
    std::thread::spawn(move || {
        let _ = std::io::stdin().read_to_end(&mut Vec::new());
        let _ = stop_tx.send(true);
    });
    let roles = std::iter::repeat_n(Role::Trainer, args.trainers)
        .chain(std::iter::repeat_n(Role::Evaluator, args.evaluators));
    let (samples, failures) = runtime()?.block_on(async move {
        // Sessions open a few at a time, each peer starting work as soon as its own is open.
        let opening = std::sync::Arc::new(tokio::sync::Semaphore::new(OPENING_AT_ONCE));
        let peers: Vec<_> = roles
            .map(|role| {
                let (bus, keys, stop, opening) =
                    (bus.clone(), keys.clone(), stop.clone(), opening.clone());
                tokio::spawn(async move {
                    let permit = opening.acquire_owned().await?;
                    let session = open_bus(&bus).await?;
                    drop(permit);
                    peer(role, session, keys, stop, options).await
                })
            })
            .collect();
        let mut samples = Samples::default();
        let mut failures = Vec::new();
        for p in peers {
            match p.await {
                Ok(Ok(s)) => samples.merge(s),
                Ok(Err(e)) => failures.push(format!("{e:#}")),
                Err(e) => failures.push(e.to_string()),
            }
        }
        (samples, failures)
    });
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for (kind, v) in [
        ("dispatch", &samples.dispatch),
        ("idle", &samples.idle),
        ("upload", &samples.upload),
        ("fetch", &samples.fetch),
        ("report", &samples.report),
        ("fenced_after", &samples.fenced_after),
    ] {
        for d in v {
            writeln!(out, "{kind} {}", d.as_nanos())?;
        }
    }
    writeln!(out, "early {}", samples.early_reports)?;
    writeln!(out, "fenced {}", samples.fenced)?;
    out.flush()?;
    if let Some(first) = failures.first() {
        bail!("{} of the peers failed; the first: {first}", failures.len());
    }
    Ok(())
}

/// Attempts in the store by outcome, e.g. `300000 Finished, 12 Expired`.
fn attempt_outcomes(run_dir: &Path) -> Result<String> {
    let snapshot = Store::open(run_dir)?.load()?;
    let mut by: std::collections::BTreeMap<String, u64> = Default::default();
    for a in &snapshot.attempts {
        let key = a.outcome.map_or("open".to_string(), |o| format!("{o:?}"));
        *by.entry(key).or_default() += 1;
    }
    Ok(by.iter().map(|(k, n)| format!("{n} {k}")).collect::<Vec<_>>().join(", "))
}

/// Each failed run (at most five) with its attempts' outcomes.
fn failed_runs(run_dir: &Path) -> Result<Vec<String>> {
    let snapshot = Store::open(run_dir)?.load()?;
    Ok(snapshot
        .runs
        .iter()
        .filter(|r| r.status == RunStatus::Failed)
        .take(5)
        .map(|r| {
            let attempts: Vec<String> = snapshot
                .attempts
                .iter()
                .filter(|a| a.run == r.id)
                .map(|a| {
                    format!("target {:?} #{} {:?}", a.target_index, a.attempt.number, a.outcome)
                })
                .collect();
            format!("run {}: {}", r.id, attempts.join(", "))
        })
        .collect())
}

/// CPU time (utime + stime, in clock ticks) and `(VmRSS, VmHWM)` in KiB of a process.
#[derive(Clone, Copy, Debug, Default)]
struct Usage {
    ticks: u64,
    rss_kib: u64,
    hwm_kib: u64,
}

fn usage(pid: u32) -> Option<Usage> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) start at the state, field 3.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
    };
    Some(Usage { ticks, rss_kib: field("VmRSS:")?, hwm_kib: field("VmHWM:")? })
}

/// Clock ticks per second, for `/proc/<pid>/stat` times.
fn clock_ticks() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

fn mib(kib: u64) -> String {
    format!("{:.1} MiB", kib as f64 / 1024.0)
}

/// A child process killed if it is still running when this goes out of scope.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn spawn(exe: &Path, args: &[String]) -> Result<Reaped> {
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    Ok(Reaped(child))
}

/// `n` split into `parts` as evenly as possible.
fn share(n: usize, parts: usize, i: usize) -> usize {
    n / parts + usize::from(i < n % parts)
}

fn driver(args: &Args) -> Result<()> {
    ensure!(args.peer_processes > 0, "--peer-processes must be at least 1");
    ensure!(args.trainers > 0 && args.evaluators > 0, "need trainers and evaluators");
    let exe = std::env::current_exe().context("cannot find this program")?;
    let dir = TempDir(std::env::temp_dir().join(format!(
        "scale-{}-{}",
        std::process::id(),
        Id::random().short()
    )));
    std::fs::create_dir_all(&dir.0)?;
    let endpoint = free_endpoint()?;
    let hz = clock_ticks();
    let mut common = vec![
        "--runs".to_string(),
        args.runs.to_string(),
        "--endpoint".into(),
        endpoint.clone(),
        "--checkpoint-bytes".into(),
        args.checkpoint_bytes.to_string(),
    ];
    if let Some(idle) = args.idle_retry_ms {
        common.extend(["--idle-retry-ms".into(), idle.to_string()]);
    }

    let launched = Instant::now();
    let mut coord_args = common.clone();
    coord_args.extend(["--coordinator".into(), "--run-dir".into(), dir.0.display().to_string()]);
    let mut coord = spawn(&exe, &coord_args)?;
    let pid = coord.0.id();
    let (line_tx, lines) = std_mpsc::channel::<String>();
    let stdout = coord.0.stdout.take().context("coordinator stdout")?;
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line_tx.send(line).is_err() {
                break;
            }
        }
    });
    let first = lines
        .recv_timeout(Duration::from_secs(600))
        .context("the coordinator did not start serving")?;
    ensure!(first == "serving", "coordinator said {first:?}");
    let serving_after = launched.elapsed();
    let at_serving = usage(pid).context("coordinator /proc")?;

    // The peers.
    let mut peers: Vec<(Reaped, Option<ChildStdin>)> = Vec::new();
    for i in 0..args.peer_processes {
        let mut a = common.clone();
        a.extend([
            "--peer-process".into(),
            "--peer-mode".into(),
            format!("{:?}", args.peer_mode).to_lowercase(),
            "--trainers".into(),
            share(args.trainers, args.peer_processes, i).to_string(),
            "--evaluators".into(),
            share(args.evaluators, args.peer_processes, i).to_string(),
        ]);
        let mut p = spawn(&exe, &a)?;
        let stdin = p.0.stdin.take();
        peers.push((p, stdin));
    }
    let outputs: Vec<std::thread::JoinHandle<String>> = peers
        .iter_mut()
        .map(|(p, _)| {
            let mut out = p.0.stdout.take();
            std::thread::spawn(move || {
                let mut s = String::new();
                if let Some(o) = out.as_mut() {
                    let _ = o.read_to_string(&mut s);
                }
                s
            })
        })
        .collect();

    // Sample the coordinator while the sweep runs.
    let deadline = Instant::now() + Duration::from_secs(args.timeout_s);
    let mut peak_rss = at_serving.rss_kib;
    let mut trace: Vec<(f64, Usage)> = Vec::new();
    let mut last_trace = Instant::now();
    let (wall, done, failed) = loop {
        match lines.recv_timeout(Duration::from_millis(200)) {
            Ok(line) => {
                let fields: Vec<&str> = line.split(' ').collect();
                let [("done", secs, done, failed)] =
                    [(fields[0], fields.get(1), fields.get(2), fields.get(3))]
                else {
                    bail!("unexpected coordinator line {line:?}");
                };
                let parse =
                    |v: Option<&&str>| v.and_then(|v| v.parse::<f64>().ok()).context("done line");
                break (
                    Duration::from_secs_f64(parse(secs)?),
                    parse(done)? as u64,
                    parse(failed)? as u64,
                );
            }
            Err(std_mpsc::RecvTimeoutError::Timeout) => {}
            Err(std_mpsc::RecvTimeoutError::Disconnected) => {
                bail!("the coordinator exited before the sweep was done")
            }
        }
        if let Some(u) = usage(pid) {
            peak_rss = peak_rss.max(u.rss_kib);
            if last_trace.elapsed() >= Duration::from_secs(10) {
                trace.push((launched.elapsed().as_secs_f64(), u));
                last_trace = Instant::now();
            }
        }
        for (p, _) in &mut peers {
            if let Some(status) = p.0.try_wait()? {
                bail!("a peer process exited early ({status})");
            }
        }
        ensure!(Instant::now() < deadline, "the sweep was not done within {} s", args.timeout_s);
    };
    let at_done = usage(pid).context("coordinator /proc at the end")?;
    let peers_at_done: Vec<Usage> = peers.iter().filter_map(|(p, _)| usage(p.0.id())).collect();
    let status = coord.0.wait()?;
    ensure!(status.success(), "the coordinator failed: {status}");
    for (_, stdin) in &mut peers {
        drop(stdin.take());
    }
    let mut samples: [Vec<Duration>; 6] = Default::default();
    let (mut early, mut fenced) = (0, 0);
    for ((mut p, _), out) in peers.into_iter().zip(outputs) {
        let status = p.0.wait()?;
        ensure!(status.success(), "a peer process failed: {status}");
        let text = out.join().map_err(|_| anyhow::anyhow!("peer output reader panicked"))?;
        for line in text.lines() {
            let (kind, value) = line.split_once(' ').context("peer output line")?;
            let value: u64 = value.parse().context("peer output value")?;
            let slot = match kind {
                "dispatch" => 0,
                "idle" => 1,
                "upload" => 2,
                "fetch" => 3,
                "report" => 4,
                "fenced_after" => 5,
                "early" => {
                    early += value;
                    continue;
                }
                "fenced" => {
                    fenced += value;
                    continue;
                }
                _ => bail!("unknown peer output {kind}"),
            };
            samples[slot].push(Duration::from_nanos(value));
        }
    }
    let checked = Instant::now();
    let check = check_store(&dir.0, args.runs, 2);
    let check_took = checked.elapsed();
    let outcomes = attempt_outcomes(&dir.0)?;

    let cpu = |u: &Usage| u.ticks as f64 / hz;
    let serve_cpu = cpu(&at_done) - cpu(&at_serving);
    let runs = args.runs as f64;
    let [dispatch, idle, upload, fetch, report, fenced_after] = &mut samples;
    println!(
        "scale: {} runs × 2 targets, {} trainers + {} evaluators in {} processes ({:?} mode), \
         {} B checkpoints",
        args.runs,
        args.trainers,
        args.evaluators,
        args.peer_processes,
        args.peer_mode,
        args.checkpoint_bytes
    );
    println!(
        "  coordinator start (expand, register runs in the store, listen): {:.2} s, CPU {:.2} s, \
         RSS {}",
        serving_after.as_secs_f64(),
        cpu(&at_serving),
        mib(at_serving.rss_kib)
    );
    println!(
        "  sweep wall time (serving → all done) {:.2} s: {:.1} runs/s, {} per run",
        wall.as_secs_f64(),
        runs / wall.as_secs_f64(),
        ms(wall.div_f64(runs))
    );
    println!(
        "  coordinator CPU while serving {serve_cpu:.2} s ({:.1} % of one core): {} per run",
        100.0 * serve_cpu / wall.as_secs_f64(),
        ms(Duration::from_secs_f64(serve_cpu / runs))
    );
    println!(
        "  coordinator RSS: {} serving, {} at the end, peak {} (VmHWM {})",
        mib(at_serving.rss_kib),
        mib(at_done.rss_kib),
        mib(peak_rss.max(at_done.rss_kib)),
        mib(at_done.hwm_kib)
    );
    let peer_cpu: f64 = peers_at_done.iter().map(cpu).sum();
    let peer_rss: u64 = peers_at_done.iter().map(|u| u.rss_kib).sum();
    println!(
        "  peer processes at the end: CPU {peer_cpu:.2} s, RSS {} in all ({} per peer)",
        mib(peer_rss),
        mib(peer_rss / (args.trainers + args.evaluators) as u64)
    );
    println!("  dispatch (WorkRequest → assignment)  {}", summary(dispatch));
    println!("  WorkRequest → Idle                   {}", summary(idle));
    println!("  checkpoint upload                    {}", summary(upload));
    println!("  checkpoint fetch                     {}", summary(fetch));
    println!("  report → Ack                         {}", summary(report));
    println!("  RunFinished sent before the coordinator recorded the checkpoint: {early}");
    println!("  attempts the peers saw fenced: {fenced}; attempts in the store: {outcomes}");
    println!("  evaluation task received → refused as fenced  {}", summary(fenced_after));
    for (t, u) in &trace {
        println!(
            "  trace t={t:.0} s: coordinator CPU {:.1} s, RSS {}",
            cpu(u) - cpu(&at_serving),
            mib(u.rss_kib)
        );
    }
    println!("  runs done {done}, failed {failed}");
    for note in failed_runs(&dir.0)? {
        println!("  failed: {note}");
    }
    match check {
        Ok(()) => println!(
            "  store checked in {:.1} s: every run done, trained once, scored once per target, \
             integrity check clean",
            check_took.as_secs_f64()
        ),
        Err(e) => {
            println!("  STORE CHECK FAILED: {e:#}");
            return Err(e);
        }
    }
    Ok(())
}
