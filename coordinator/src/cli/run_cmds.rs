//! `sweep run`, `sweep peer` and `sweep status`: the orchestration commands.
//!
//! `sweep run FILE` is the coordinator. Without peer options it also starts local trainer and
//! evaluator peers in the same process, each with its own Zenoh session over loopback (the
//! embedded default); `--listen` and `--no-local-peers` make it a head node for `sweep peer`
//! processes on other machines.

use std::io::{IsTerminal, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use coordinator::scheduler::{self, Counts, Level, RunStatus};
use coordinator::serve::{Notice, ServeOptions, coordinator_id, serve};
use coordinator::store::Store;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use protocol::peer::Client;
use protocol::{Attempt, Bus, BusConfig, Id, Keys, Mode, PeerHello, Role};
use tokio::sync::{mpsc, watch};
use trainer::device::ComputeDevice;

use super::Verbosity;
use super::exit::{self, invalid};

/// Options shared by the coordinator and the peers for their Zenoh session.
#[derive(Args, Debug, Clone)]
pub struct BusArgs {
    /// A Zenoh JSON5 config file passed through (routers, TLS, user/password, access control).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Zenoh link lease in milliseconds: how fast a dead peer's tokens vanish.
    #[arg(long, value_name = "MS")]
    link_lease_ms: Option<u64>,
}

/// Arguments of `sweep run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// The sweep file.
    file: PathBuf,
    /// Set a key for every run, after the file (repeatable): a run key such as noise.ratio=0.2,
    /// or name, profile, source, targets, seeds, report.KEY. The value is YAML. A changed sweep
    /// needs its own run directory: `--set name=NEW` gives it one.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// The run directory (store, artifacts, log, reports). Default: runs/<sweep name>.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Endpoints to listen on for peers, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Serve work on endpoints other hosts can reach without a Zenoh config that requires
    /// credentials (user/password or mutual TLS): any host that reaches the port could then
    /// take work, fetch checkpoints and report results. For a trusted network only.
    #[arg(long)]
    insecure: bool,
    /// Start no local peers: wait for `sweep peer` processes.
    #[arg(long)]
    no_local_peers: bool,
    /// Local trainer peers (default on the CPU: one per 8 cores, at least two where there are two
    /// cores or more; on a GPU device: one per 8 cores, at least one).
    #[arg(long, value_name = "N")]
    trainers: Option<usize>,
    /// Local evaluator peers.
    #[arg(long, value_name = "N", default_value_t = 1)]
    evaluators: usize,
    /// Device of the local peers: cpu, vulkan:N (the N-th discrete GPU), vulkan:auto (the best
    /// Vulkan adapter, software ones included); gpu:N and cuda:N mean vulkan:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Where the local peers find real datasets the sweep file gives no path for:
    /// <DIR>/semantickitti, <DIR>/nuscenes, <DIR>/semanticposs.
    #[arg(long, value_name = "DIR")]
    data_root: Option<PathBuf>,
    /// Key-expression namespace; peers must use the same. Default: the sweep's name.
    #[arg(long)]
    namespace: Option<String>,
    /// Milliseconds an attempt may go unheard before it is fenced and its run handed on.
    #[arg(long, default_value_t = 30_000)]
    lease_ms: u64,
    /// Failed attempts after which a run is given up.
    #[arg(long, default_value_t = 3)]
    max_failures: u32,
    /// Train finished runs again, keeping their old results in the store's history: `stale`
    /// (trained by other code than this build), `failed`, or `all`. With --only, of those runs.
    #[arg(long, value_enum, value_name = "WHICH")]
    rerun: Option<RerunArg>,
    /// Train these runs again (repeatable): an id, id prefix or label (every seed of it). Their
    /// old results go to the store's history; other runs carry on as they are.
    #[arg(long, value_name = "RUN")]
    only: Vec<String>,
    /// Seconds between the plain progress lines written when stderr is not a terminal (a Slurm
    /// or `kubectl logs` file) and to the log file.
    #[arg(long, value_name = "SECS", default_value_t = 30)]
    progress_every: u64,
    #[command(flatten)]
    bus: BusArgs,
}

/// `--rerun`'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RerunArg {
    /// Finished runs trained by other code than this build.
    Stale,
    /// Runs that were given up on.
    Failed,
    /// Every run with a result.
    All,
}

/// A peer's role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RoleArg {
    /// Trains runs.
    Trainer,
    /// Evaluates trained runs on target domains.
    Evaluator,
}

/// Arguments of `sweep peer`.
#[derive(Args, Debug)]
pub struct PeerArgs {
    /// What this peer does.
    #[arg(long, value_enum)]
    role: RoleArg,
    /// The coordinator's (or a router's) endpoint, e.g. tcp/head-node:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// The sweep's namespace (its name, unless the coordinator was given --namespace).
    #[arg(long)]
    namespace: String,
    /// cpu, vulkan:N, vulkan:auto (gpu:N and cuda:N mean vulkan:N), or a comma-separated list
    /// (vulkan:0,vulkan:1,…): one slot per device.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// `all`: one slot per discrete GPU this node's GPU backend finds (instead of --device).
    #[arg(long, value_name = "all", conflicts_with = "device")]
    gpus: Option<String>,
    /// Where real datasets live: <DIR>/semantickitti, <DIR>/nuscenes, <DIR>/semanticposs.
    #[arg(long, value_name = "DIR")]
    data_root: Option<PathBuf>,
    /// Attempts run at once on the one --device (each slot is its own peer on the bus); a device
    /// list gives one slot per device instead.
    #[arg(long, default_value_t = 1)]
    slots: usize,
    #[command(flatten)]
    bus: BusArgs,
}

/// Arguments of `sweep status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    /// A run directory, or a sweep file (its default run directory).
    path: PathBuf,
    /// `text` for reading; `json` for programs (every count and the last events).
    #[arg(long, value_enum, default_value_t = StatusFormat::Text)]
    format: StatusFormat,
    /// How many of the last events to show.
    #[arg(long, value_name = "N", default_value_t = 10)]
    events: usize,
}

/// Output format of `sweep status` (the names every command uses).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StatusFormat {
    /// Aligned lines, and the table when a sweep file is given.
    Text,
    /// One JSON object.
    Json,
}

fn bus_config(args: &BusArgs, mode: Mode, listen: Vec<String>, connect: Vec<String>) -> BusConfig {
    BusConfig {
        mode,
        listen,
        connect,
        multicast_scouting: false,
        config_file: args.zenoh_config.clone(),
        lease: args.link_lease_ms.map(Duration::from_millis),
    }
}

/// The run directory of a sweep: `runs/<name>` unless given.
pub fn default_run_dir(name: &str) -> PathBuf {
    Path::new("runs").join(name)
}

/// Local trainers when `--trainers` is not given. On the CPU a second trainer fills the first's
/// serial gaps (data loading, small GEMMs, the optimiser's bookkeeping): the ablation ran 1.26x
/// faster with two trainers than with one on a 2-core box when both shared one rayon pool, and
/// 1.26x faster again with each on its own share of the cores ([`trainer_threads`];
/// BENCHMARKS.md, "The ablation's time budget", "Trainers on their own threads"). On one GPU a
/// second trainer would double the device memory, which nothing has measured.
fn default_trainers(device: ComputeDevice, cores: usize) -> usize {
    let per_cores = cores / 8;
    if device == ComputeDevice::Cpu && cores >= 2 { per_cores.max(2) } else { per_cores.max(1) }
}

/// The rayon threads of each of `trainers` CPU trainers sharing a process on `cores` cores: an
/// equal share each (at least one), so that their forks never wait on one another's threads;
/// `None` (the shared pool) for one trainer or a GPU, whose host work is light.
fn trainer_threads(device: ComputeDevice, trainers: usize, cores: usize) -> Option<usize> {
    (device == ComputeDevice::Cpu && trainers > 1).then(|| (cores / trainers).max(1))
}

fn parse_device(text: &str) -> Result<ComputeDevice> {
    let devices = parse_devices(text)?;
    match devices.as_slice() {
        [one] => Ok(*one),
        _ => Err(invalid(format!("--device {text}: `sweep run` takes one device"))),
    }
}

/// `--device` as a list, each device built into this binary; an alias is said on stderr.
fn parse_devices(text: &str) -> Result<Vec<ComputeDevice>> {
    let devices =
        ComputeDevice::parse_list(text).map_err(|e| invalid(format!("--device {text}: {e}")))?;
    for part in text.split(',').map(str::trim) {
        if let Some(note) = ComputeDevice::alias_note(part) {
            eprintln!("note: {note}");
        }
    }
    for d in &devices {
        d.check_present().map_err(|e| invalid(format!("--device {e}")))?;
    }
    Ok(devices)
}

fn loopback_endpoint() -> Result<String> {
    let listener = TcpListener::bind("127.0.0.1:0").context("no free loopback port")?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}

/// The signal that stopped this process (0: none yet), for its exit status.
static STOPPED_BY: AtomicI32 = AtomicI32::new(0);

/// The signal number that stopped this process, if one did.
fn stopped_by() -> Option<i32> {
    Some(STOPPED_BY.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

/// The stop signal: SIGINT or SIGTERM (remembered for the exit status).
fn stop_on_signals() -> watch::Receiver<bool> {
    let (tx, rx) = watch::channel(false);
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut term), Ok(mut int)) =
                (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
            else {
                return;
            };
            let (number, name) = tokio::select! {
                _ = term.recv() => (15, "SIGTERM"),
                _ = int.recv() => (2, "SIGINT"),
            };
            STOPPED_BY.store(number, Ordering::SeqCst);
            tracing::warn!("{name} received: finishing up");
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            STOPPED_BY.store(2, Ordering::SeqCst);
            tracing::warn!("Ctrl-C received: finishing up");
        }
        let _ = tx.send(true);
    });
    rx
}

fn hello(
    role: Role,
    device: ComputeDevice,
    datasets: Vec<protocol::run::RealDataset>,
) -> PeerHello {
    PeerHello {
        peer: Id::random(),
        role,
        device: device.to_wire(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
        slots: 1,
        datasets,
        software: coordinator::provenance::software(&device.to_string(), 128),
    }
}

/// Starts one peer task: connects, says hello, serves its role until the sweep is finished.
#[allow(clippy::too_many_arguments)]
fn spawn_peer(
    bus: BusConfig,
    keys: Keys,
    role: Role,
    device: ComputeDevice,
    data_root: Option<PathBuf>,
    datasets: Vec<protocol::run::RealDataset>,
    threads: Option<usize>,
    stop: watch::Receiver<bool>,
) -> tokio::task::JoinHandle<Result<()>> {
    tokio::spawn(async move {
        let bus = Bus::open(&bus).await.context("peer session")?;
        let h = hello(role, device, datasets);
        let (mut client, welcome) = Client::connect(bus, keys, h, stop).await?;
        tracing::info!(sweep = %welcome.sweep, ?role, "peer joined");
        match role {
            Role::Trainer => {
                let mut opts = trainer::peer::TrainerOptions::new(device);
                opts.data_root = data_root;
                opts.validators = Some(std::sync::Arc::new(evaluator::validate::SourceValidation));
                opts.threads = threads;
                trainer::peer::serve(&mut client, &opts).await?;
            }
            Role::Evaluator => {
                let mut opts = evaluator::peer::EvaluatorOptions::new(device);
                opts.data_root = data_root;
                evaluator::peer::serve(&mut client, &opts).await?;
            }
        }
        Ok(())
    })
}

/// Datasets present under a data root (a peer advertises them so real-data work finds it).
fn datasets_under(root: Option<&Path>) -> Vec<protocol::run::RealDataset> {
    protocol::run::RealDataset::ALL
        .iter()
        .copied()
        .filter(|d| root.is_some_and(|r| r.join(d.name()).is_dir()))
        .collect()
}

/// The real datasets of the sweep's source and targets that the local peers can read (at the
/// sweep's path, else under `data_root`), and for each one they cannot, why.
fn local_datasets(
    sweep: &spec::Sweep,
    data_root: Option<&Path>,
) -> (Vec<protocol::run::RealDataset>, Vec<String>) {
    use protocol::run::Domain;
    let mut readable = datasets_under(data_root);
    let mut problems = Vec::new();
    for domain in std::iter::once(sweep.source()).chain(sweep.targets()) {
        let Domain::Real { dataset, .. } = domain else { continue };
        match lidar::source::real_root(domain, data_root) {
            Ok(root) if root.is_dir() => {
                if !readable.contains(dataset) {
                    readable.push(*dataset);
                }
            }
            Ok(root) => {
                problems.push(format!("{}: {} is not a folder", dataset.name(), root.display()))
            }
            Err(_) => problems.push(format!(
                "{}: the sweep file gives no path and `sweep run` has no --data-root",
                dataset.name()
            )),
        }
    }
    problems.dedup();
    (readable, problems)
}

/// `sweep run FILE`.
/// Refuses to serve work to anyone who can reach the port: open endpoints without credentials
/// (unless `--insecure`), and credentials that still hold the shipped placeholders (always).
/// Returns the warning to log when `--insecure` serves openly.
fn refuse_exposure(bus: &BusConfig, insecure: bool) -> Result<Option<String>> {
    let exposure = bus.exposure().map_err(|e| invalid(e.to_string()))?;
    if !exposure.placeholders.is_empty() {
        return Err(invalid(format!(
            "the Zenoh config still holds the shipped {} placeholder credentials ({}): make \
             your own (cluster/README.md, step 1) before a coordinator serves work",
            protocol::bus::PLACEHOLDER,
            exposure.placeholders.join("; ")
        )));
    }
    if !exposure.open_endpoints.is_empty() && !exposure.authenticated && !insecure {
        return Err(invalid(format!(
            "{} can be reached from other hosts and the Zenoh config requires no credentials: \
             any host that reaches the port could take work, fetch checkpoints and report \
             results. Give --zenoh-config with user/password or mutual TLS (cluster/README.md), \
             listen on a loopback address, or pass --insecure on a network you trust",
            exposure.open_endpoints.join(", ")
        )));
    }
    Ok((!exposure.open_endpoints.is_empty() && !exposure.authenticated).then(|| {
        format!(
            "--insecure: serving work without credentials to any host that reaches {}",
            exposure.open_endpoints.join(", ")
        )
    }))
}

/// `--rerun` and `--only`: the chosen runs' results move to the store's history and the runs
/// become pending, before the coordinator restores from the store.
fn rerun_chosen(
    store: &mut Store,
    runs: &[spec::Run],
    rerun: Option<RerunArg>,
    only: &[String],
    verbose: Verbosity,
) -> Result<()> {
    use coordinator::provenance::{Rerun, to_rerun};
    if rerun.is_none() && only.is_empty() {
        return Ok(());
    }
    let rerun = rerun.map(|r| match r {
        RerunArg::Stale => Rerun::Stale,
        RerunArg::Failed => Rerun::Failed,
        RerunArg::All => Rerun::All,
    });
    let mut named: Option<std::collections::HashSet<Id>> = None;
    for selector in only {
        let picked =
            spec::select::select(runs, selector).map_err(|e| invalid(format!("--only {e}")))?;
        named.get_or_insert_default().extend(picked.iter().map(|r| Id::from(r.id)));
    }
    let snapshot = store.load()?;
    let software = store.training_software()?;
    let current = coordinator::provenance::code();
    let chosen: Vec<Id> = snapshot
        .runs
        .iter()
        .filter(|r| named.as_ref().is_none_or(|n| n.contains(&r.id)))
        .filter(|r| {
            let code = software.get(&r.id).map(String::as_str);
            to_rerun((r.status, code), rerun, &current)
        })
        .map(|r| r.id)
        .collect();
    let reason = rerun.map_or("only", Rerun::name);
    let archived = if chosen.is_empty() { 0 } else { store.rerun(&chosen, reason)? };
    if verbose > Verbosity::Quiet {
        let which = rerun.map_or(String::new(), |r| format!(" {}", r.name()));
        let scope =
            if only.is_empty() { String::new() } else { " of those named by --only".into() };
        eprintln!(
            "rerun: {} run(s){which}{scope} to train again; {archived} old result(s) kept in the \
             store's history",
            chosen.len()
        );
    }
    Ok(())
}

pub fn run(args: RunArgs, verbose: Verbosity) -> Result<ExitCode> {
    // The same diagnostics as `sweep validate`, on stderr.
    let loaded = super::spec_cmds::load_with_text(&args.file, &args.sets, &mut std::io::stderr())?;
    let Some((sweep, text)) = loaded else {
        return Ok(ExitCode::from(exit::INVALID));
    };
    let device = parse_device(&args.device)?;
    let local = !args.no_local_peers;
    let (datasets, unreadable) = local_datasets(&sweep, args.data_root.as_deref());
    // Only local peers will ever come: a dataset they cannot read would leave runs waiting
    // for good. (With --listen, a `sweep peer` with the data may still connect.)
    if local && args.listen.is_empty() && !unreadable.is_empty() {
        return Err(invalid(format!(
            "the local peers cannot read every dataset of {}:\n  {}",
            args.file.display(),
            unreadable.join("\n  ")
        )));
    }
    // The same for a device the sweep does not train on (`train_on`).
    let on_gpu = device != ComputeDevice::Cpu;
    if local && args.listen.is_empty() && !sweep.train_on().admits(on_gpu) {
        return Err(invalid(format!(
            "{} trains on {} only (train_on: {}), but the local trainers run on --device {device}: \
             give --device {}, or --listen and start `sweep peer` processes that do",
            args.file.display(),
            sweep.train_on().words(),
            sweep.train_on().name(),
            if on_gpu { "cpu" } else { "vulkan:N" },
        )));
    }
    // Who could reach the coordinator is settled before anything is written.
    let mut listen = args.listen.clone();
    let loopback = if local { Some(loopback_endpoint()?) } else { None };
    listen.extend(loopback.clone());
    if listen.is_empty() && args.bus.zenoh_config.is_none() {
        return Err(invalid(
            "--no-local-peers needs --listen ENDPOINT (or --zenoh-config) so peers can connect",
        ));
    }
    let bus = bus_config(&args.bus, Mode::Peer, listen, Vec::new());
    let insecure = refuse_exposure(&bus, args.insecure)?;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| default_run_dir(sweep.name()));
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("cannot create the run directory {}", run_dir.display()))?;
    let runs: Vec<spec::Run> = sweep.runs().collect();
    // The store keeps the file and the sets, so `sweep report DIR` needs nothing else; they are
    // recorded only once the store has accepted the runs (a store refuses a changed sweep).
    let mut store = Store::open(&run_dir)?;
    store.register(sweep.name(), &runs).map_err(|e| {
        let changed = matches!(e, coordinator::store::StoreError::RunsMissing { .. });
        let e = anyhow::Error::from(e);
        if changed && !args.sets.is_empty() {
            e.context(
                "a sweep changed by --set is another sweep: add --set name=NEW or --run-dir DIR",
            )
        } else {
            e
        }
    })?;
    let recorded = coordinator::store::SweepFile {
        path: args.file.display().to_string(),
        text,
        sets: args.sets.clone(),
    };
    store.record_sweep_file(sweep.name(), &recorded)?;
    rerun_chosen(&mut store, &runs, args.rerun, &args.only, verbose)?;
    let software = store.training_software()?;
    drop(store);
    let trained = coordinator::provenance::TrainedBy::count(
        runs.iter().filter_map(|r| software.get(&Id::from(r.id))),
        &coordinator::provenance::code(),
    );
    if trained.stale > 0 && verbose > Verbosity::Quiet {
        eprintln!(
            "note: {} finished run(s) here were trained by other code than this build ({}): \
             they count as done and their scores are reported as they were; `--rerun stale` \
             trains them again with this build (their old results stay in the store's history)",
            trained.stale, trained.current
        );
    }
    super::init_logging(verbose, Some(&run_dir.join("sweep.log")));
    if let Some(warning) = insecure {
        tracing::warn!("{warning}");
    }
    let namespace = args.namespace.clone().unwrap_or_else(|| sweep.name().to_string());
    let mut config = scheduler::Config::new(sweep.name(), coordinator_id());
    config.lease_ms = args.lease_ms;
    config.max_failures = args.max_failures;
    config.train_on = sweep.train_on();
    let opts = ServeOptions {
        run_dir: run_dir.clone(),
        bus,
        namespace: namespace.clone(),
        scheduler: config,
        tick: Duration::from_millis(250),
        linger: if local { Duration::from_millis(300) } else { Duration::from_secs(5) },
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let trainers = args.trainers.unwrap_or_else(|| default_trainers(device, cores));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let name = sweep.name().to_string();
    let counts = runtime.block_on(async move {
        let stop = stop_on_signals();
        let (tx, rx) = mpsc::unbounded_channel();
        let every = Duration::from_secs(args.progress_every.max(1));
        let ui = tokio::spawn(show_progress(rx, runs.len(), verbose, every));
        let keys = Keys::new(&namespace)?;
        let (ready_tx, mut ready) = watch::channel(false);
        let serving = serve(&name, runs, &opts, tx, ready_tx, stop.clone());
        tokio::pin!(serving);
        // Local peers start once the coordinator serves, so their first hello is answered.
        let early = tokio::select! {
            r = &mut serving => Some(r),
            _ = ready.wait_for(|r| *r) => None,
        };
        let mut peers = Vec::new();
        if let (None, Some(endpoint)) = (&early, &loopback) {
            let peer_bus = BusConfig {
                mode: Mode::Peer,
                listen: Vec::new(),
                connect: vec![endpoint.clone()],
                multicast_scouting: false,
                config_file: None,
                lease: None,
            };
            let roles = std::iter::repeat_n(Role::Trainer, trainers)
                .chain(std::iter::repeat_n(Role::Evaluator, args.evaluators));
            let threads = trainer_threads(device, trainers, cores);
            for role in roles {
                peers.push(spawn_peer(
                    peer_bus.clone(),
                    keys.clone(),
                    role,
                    device,
                    args.data_root.clone(),
                    datasets.clone(),
                    threads,
                    stop.clone(),
                ));
            }
        }
        let counts = match early {
            Some(r) => r,
            None => serving.await,
        };
        for p in peers {
            match tokio::time::timeout(Duration::from_secs(30), p).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => tracing::warn!(error = %e, "local peer ended with an error"),
                Ok(Err(e)) => tracing::warn!(error = %e, "local peer panicked"),
                Err(_) => tracing::warn!("local peer did not stop in time"),
            }
        }
        let _ = ui.await;
        anyhow::Ok(counts?)
    })?;
    runtime.shutdown_timeout(Duration::from_secs(2));
    let unfinished = counts.pending + counts.training + counts.trained + counts.evaluating;
    if verbose > Verbosity::Quiet {
        eprintln!(
            "{}: {} done, {} failed, {} unfinished; store {}",
            sweep.name(),
            counts.done,
            counts.failed,
            unfinished,
            run_dir.join("sweep.db").display()
        );
    }
    let out = run_dir.join("report");
    super::report_cmds::write_and_print(
        &run_dir,
        &sweep,
        &out,
        super::report_cmds::ReportFormat::Text,
        coordinator::report::Options::default(),
        verbose,
    )?;
    Ok(run_status(counts.failed, unfinished, stopped_by(), &args.file))
}

/// The exit status of a finished `sweep run`: interrupted with work left beats failed runs,
/// which beat success.
fn run_status(failed: usize, unfinished: usize, signal: Option<i32>, file: &Path) -> ExitCode {
    match (unfinished, signal) {
        (0, _) if failed > 0 => ExitCode::from(exit::RUNS_FAILED),
        (0, _) => ExitCode::SUCCESS,
        (n, Some(signal)) => {
            eprintln!(
                "interrupted with {n} run(s) unfinished; `sweep run {}` resumes them",
                file.display()
            );
            exit::interrupted(signal)
        }
        (n, None) => {
            eprintln!("stopped with {n} run(s) unfinished");
            ExitCode::from(exit::STOPPED)
        }
    }
}

/// The progress display: on a terminal, a bar for the sweep and one per active attempt;
/// otherwise (a Slurm or `kubectl logs` file) a plain line every `every`. The same line goes to
/// the log file (at info) either way. `-q` shows nothing.
async fn show_progress(
    mut rx: mpsc::UnboundedReceiver<Notice>,
    total: usize,
    verbose: Verbosity,
    every: Duration,
) {
    let tty = std::io::stderr().is_terminal();
    let bars_shown = tty && verbose > Verbosity::Quiet;
    let multi = MultiProgress::with_draw_target(if bars_shown {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    });
    // Plain lines on stderr when no bars are drawn, unless -v already shows the log's copy.
    let plain = !tty && verbose == Verbosity::Normal;
    let say = |line: &str| {
        if bars_shown {
            multi.suspend(|| eprintln!("{line}"));
        } else if verbose > Verbosity::Quiet {
            eprintln!("{line}");
        }
    };
    let sweep_bar = multi.add(ProgressBar::new(total as u64));
    sweep_bar.set_style(
        ProgressStyle::with_template("sweep   [{bar:30}] {pos}/{len} runs  {msg}  {elapsed}")
            .expect("invariant: valid template")
            .progress_chars("=> "),
    );
    let attempt_style =
        ProgressStyle::with_template("{prefix:>8} [{bar:30}] {pos}/{len} {msg} eta {eta}")
            .expect("invariant: valid template")
            .progress_chars("=> ");
    let mut bars: std::collections::HashMap<Attempt, ProgressBar> = Default::default();
    let mut latest = Latest { runs: total, ..Latest::default() };
    let started = Instant::now();
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + every, every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let notice = tokio::select! {
            notice = rx.recv() => match notice {
                Some(n) => n,
                None => break,
            },
            _ = tick.tick() => {
                let line = latest.line(started.elapsed());
                tracing::info!(target: "progress", "{line}");
                if plain {
                    eprintln!("progress: {line}");
                }
                continue;
            }
        };
        match notice {
            Notice::Serving { runs, counts } => {
                sweep_bar.set_length(runs as u64);
                sweep_bar.set_position((counts.done + counts.failed) as u64);
                latest.runs = runs;
                latest.counts = counts;
                if !bars_shown && verbose > Verbosity::Quiet {
                    eprintln!("serving {runs} runs ({} already done)", counts.done);
                }
            }
            Notice::Counts(c) => {
                sweep_bar.set_position((c.done + c.failed) as u64);
                sweep_bar.set_message(counts_text(&c));
                latest.counts = c;
            }
            // A heartbeat (no loss terms, no speed) renews a lease and says nothing new.
            Notice::Progress(p) if p.losses.is_empty() && p.scans_per_s == 0.0 => {}
            Notice::Progress(p) => {
                // A newer attempt at the same work supersedes the earlier one (interrupted,
                // fenced or failed): its bar and line go.
                for old in superseded(bars.keys(), p.attempt) {
                    if let Some(b) = bars.remove(&old) {
                        b.finish_and_clear();
                    }
                }
                for old in superseded(latest.active.keys(), p.attempt) {
                    latest.active.remove(&old);
                }
                let bar = bars.entry(p.attempt).or_insert_with(|| {
                    let b = multi.add(ProgressBar::new(p.total));
                    b.set_style(attempt_style.clone());
                    b.set_prefix(p.attempt.work.short());
                    b
                });
                bar.set_length(p.total);
                bar.set_position(p.done);
                let message = attempt_text(&p);
                bar.set_message(message.clone());
                if p.done >= p.total {
                    bar.finish_and_clear();
                    bars.remove(&p.attempt);
                    latest.active.remove(&p.attempt);
                } else {
                    let text =
                        format!("{} {}/{} {message}", p.attempt.work.short(), p.done, p.total);
                    latest.active.insert(p.attempt, text);
                }
            }
            Notice::Log { level, kind, text } => {
                if level >= Level::Info
                    && matches!(
                        kind,
                        "done"
                            | "failed"
                            | "fenced"
                            | "trained"
                            | "retry"
                            | "lost"
                            | "expired"
                            | "waiting"
                    )
                {
                    say(&format!("{kind:>8}: {text}"));
                }
            }
        }
    }
    for (_, b) in bars {
        b.finish_and_clear();
    }
    sweep_bar.finish();
}

/// The attempts among `shown` at the same work as `newer` but another number: those `newer`
/// replaces on the screen.
fn superseded<'a>(shown: impl Iterator<Item = &'a Attempt>, newer: Attempt) -> Vec<Attempt> {
    shown.filter(|a| a.work == newer.work && a.number != newer.number).copied().collect()
}

fn counts_text(c: &Counts) -> String {
    format!("{} training, {} evaluating, {} failed", c.training, c.trained + c.evaluating, c.failed)
}

/// One attempt's latest progress, as its bar's message.
fn attempt_text(p: &protocol::Progress) -> String {
    match p.losses.iter().find(|l| l.name == "total").map(|l| l.value) {
        Some(l) => format!("loss {l:.3} lr {:.1e} {:.1} scans/s", p.lr, p.scans_per_s),
        None => format!("eval {:.1} scans/s", p.scans_per_s),
    }
}

/// What the plain progress line says: the latest counts and each active attempt's progress.
#[derive(Default)]
struct Latest {
    runs: usize,
    counts: Counts,
    active: std::collections::HashMap<Attempt, String>,
}

impl Latest {
    fn line(&self, elapsed: Duration) -> String {
        let c = &self.counts;
        let secs = elapsed.as_secs();
        let mut line = format!(
            "{:02}:{:02}:{:02} {}/{} runs done, {}",
            secs / 3600,
            secs / 60 % 60,
            secs % 60,
            c.done + c.failed,
            self.runs,
            counts_text(c)
        );
        let mut active: Vec<&String> = self.active.values().collect();
        active.sort();
        for text in active {
            line.push_str("; ");
            line.push_str(text);
        }
        line
    }
}

/// `sweep peer`.
pub fn peer(args: PeerArgs, verbose: Verbosity) -> Result<ExitCode> {
    super::init_logging(verbose, None);
    let listed = match args.gpus.as_deref() {
        None => parse_devices(&args.device)?,
        Some("all") => ComputeDevice::all_gpus().map_err(invalid)?,
        Some(other) => {
            return Err(invalid(format!(
                "--gpus {other}: expected `all` (name devices with --device vulkan:0,vulkan:1)"
            )));
        }
    };
    if args.slots == 0 {
        return Err(invalid("--slots 0: a peer needs at least one slot"));
    }
    // One slot per listed device, or --slots slots on the one device.
    let devices: Vec<ComputeDevice> = match listed.as_slice() {
        [one] => vec![*one; args.slots],
        _ if args.slots != 1 => {
            return Err(invalid(format!(
                "--device {} lists {} devices, one slot each: leave out --slots {}",
                args.device,
                listed.len(),
                args.slots
            )));
        }
        _ => listed,
    };
    let role = match args.role {
        RoleArg::Trainer => Role::Trainer,
        RoleArg::Evaluator => Role::Evaluator,
    };
    let keys = Keys::new(&args.namespace).map_err(|e| invalid(format!("--namespace: {e}")))?;
    let bus = bus_config(&args.bus, Mode::Peer, Vec::new(), args.connect.clone());
    if args.connect.is_empty() && args.bus.zenoh_config.is_none() {
        return Err(invalid(
            "sweep peer needs --connect ENDPOINT (or --zenoh-config) to reach the coordinator",
        ));
    }
    let datasets = datasets_under(args.data_root.as_deref());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cpu_slots = devices.iter().filter(|d| **d == ComputeDevice::Cpu).count();
    runtime.block_on(async move {
        let stop = stop_on_signals();
        let tasks: Vec<_> = devices
            .into_iter()
            .map(|device| {
                spawn_peer(
                    bus.clone(),
                    keys.clone(),
                    role,
                    device,
                    args.data_root.clone(),
                    datasets.clone(),
                    trainer_threads(device, cpu_slots, cores),
                    stop.clone(),
                )
            })
            .collect();
        let mut failed = false;
        for t in tasks {
            match t.await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    eprintln!("error: {e:#}");
                    failed = true;
                }
                Err(e) => {
                    eprintln!("error: peer task: {e}");
                    failed = true;
                }
            }
        }
        Ok(match stopped_by() {
            // Stopped by the scheduler's SIGTERM (preemption) or Ctrl-C: its work is handed on.
            Some(signal) => exit::interrupted(signal),
            None if failed => ExitCode::from(exit::STOPPED),
            None => ExitCode::SUCCESS,
        })
    })
}

/// `sweep status`.
pub fn status(args: StatusArgs) -> Result<ExitCode> {
    let (dir, sweep) = if args.path.is_file() {
        let sweep = spec::load(&args.path)?;
        (default_run_dir(sweep.name()), Some(sweep))
    } else {
        (args.path.clone(), None)
    };
    if !dir.join("sweep.db").is_file() {
        return Err(invalid(format!(
            "{}: no sweep.db here (has `sweep run` started this sweep?)",
            dir.display()
        )));
    }
    let store = Store::open(&dir)?;
    let snapshot = store.load()?;
    let events = store.events(args.events)?;
    let trained = coordinator::provenance::TrainedBy::count(
        store.training_software()?.values(),
        &coordinator::provenance::code(),
    );
    let mut summary = StatusSummary::of(&dir, &snapshot, trained, &events);
    let history = store.history()?;
    summary.history = History {
        results: history.len(),
        runs: history.iter().map(|h| h.run).collect::<std::collections::HashSet<_>>().len(),
    };
    let mut out = std::io::stdout().lock();
    match args.format {
        StatusFormat::Json => {
            serde_json::to_writer_pretty(&mut out, &summary)?;
            writeln!(out)?;
        }
        StatusFormat::Text => {
            summary.write_text(&mut out)?;
            if let Some(sweep) = sweep {
                let collected = coordinator::report::model::collect(&sweep, &snapshot);
                let paper = coordinator::report::paper::Paper::embedded();
                let report = coordinator::report::table::build(&collected, &paper);
                writeln!(out, "\n{}", coordinator::report::render::text(&report))?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// What `sweep status` shows, as text or JSON.
#[derive(serde::Serialize)]
struct StatusSummary {
    run_dir: String,
    runs: usize,
    by_status: std::collections::BTreeMap<&'static str, usize>,
    attempts: usize,
    attempts_running: usize,
    checkpoints: usize,
    metrics: usize,
    /// The code that trained the runs, and how many are stale (trained by other code).
    trained_by: coordinator::provenance::TrainedBy,
    /// Results of runs trained again (`sweep run --rerun` / `--only`), kept in the store.
    history: History,
    events: Vec<StatusEvent>,
}

#[derive(serde::Serialize, Default)]
struct History {
    /// History rows: one per old score (or per old run without one).
    results: usize,
    /// Runs they belong to.
    runs: usize,
}

#[derive(serde::Serialize)]
struct StatusEvent {
    /// UTC, RFC 3339; absent for events stored before stores kept wall-clock times.
    at: Option<String>,
    kind: String,
    text: String,
}

impl StatusSummary {
    fn of(
        dir: &Path,
        snapshot: &scheduler::Snapshot,
        trained_by: coordinator::provenance::TrainedBy,
        events: &[coordinator::store::EventRow],
    ) -> StatusSummary {
        let mut by_status: std::collections::BTreeMap<&'static str, usize> =
            RunStatus::ALL.iter().map(|s| (s.name(), 0)).collect();
        for r in &snapshot.runs {
            *by_status.entry(r.status.name()).or_insert(0) += 1;
        }
        StatusSummary {
            run_dir: dir.display().to_string(),
            runs: snapshot.runs.len(),
            by_status,
            attempts: snapshot.attempts.len(),
            attempts_running: snapshot.attempts.iter().filter(|a| a.outcome.is_none()).count(),
            checkpoints: snapshot.checkpoints.len(),
            metrics: snapshot.metrics.len(),
            trained_by,
            history: History::default(),
            events: events
                .iter()
                .map(|e| StatusEvent {
                    at: e.wall_ms.map(coordinator::store::utc_text),
                    kind: e.kind.clone(),
                    text: e.text.clone(),
                })
                .collect(),
        }
    }

    fn write_text(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "{}: {} runs", self.run_dir, self.runs)?;
        for s in RunStatus::ALL {
            writeln!(out, "  {:<11}{}", s.name(), self.by_status.get(s.name()).unwrap_or(&0))?;
        }
        writeln!(
            out,
            "attempts: {} in all, {} without an outcome",
            self.attempts, self.attempts_running
        )?;
        writeln!(out, "checkpoints: {}, metrics: {}", self.checkpoints, self.metrics)?;
        writeln!(out, "this build: {}", self.trained_by.current)?;
        for (code, n) in &self.trained_by.by_code {
            let mark = if *code == self.trained_by.current { "" } else { " (stale)" };
            writeln!(out, "  trained by {code}: {n}{mark}")?;
        }
        if self.history.results > 0 {
            writeln!(
                out,
                "history: {} old result(s) of {} run(s) trained again (sweep export: history)",
                self.history.results, self.history.runs
            )?;
        }
        for e in &self.events {
            let at = e.at.as_deref().unwrap_or("-");
            writeln!(out, "  {at:<20}  {:<8} {}", e.kind, e.text)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interruption_with_work_left_beats_failed_runs_which_beat_success() {
        let code =
            |failed, unfinished, signal| run_status(failed, unfinished, signal, Path::new("s"));
        assert_eq!(code(0, 0, None), ExitCode::SUCCESS);
        // A signal that came after the last run finished leaves nothing to resume.
        assert_eq!(code(0, 0, Some(2)), ExitCode::SUCCESS);
        assert_eq!(code(2, 0, None), ExitCode::from(exit::RUNS_FAILED));
        assert_eq!(code(2, 3, Some(15)), ExitCode::from(143));
        assert_eq!(code(0, 3, Some(2)), ExitCode::from(130));
        assert_eq!(code(0, 3, None), ExitCode::from(exit::STOPPED));
    }

    #[test]
    fn cpu_trainers_of_one_process_share_its_cores_and_one_keeps_the_shared_pool() {
        assert_eq!(trainer_threads(ComputeDevice::Cpu, 1, 2), None);
        assert_eq!(trainer_threads(ComputeDevice::Cpu, 2, 2), Some(1));
        assert_eq!(trainer_threads(ComputeDevice::Cpu, 2, 16), Some(8));
        assert_eq!(trainer_threads(ComputeDevice::Cpu, 3, 16), Some(5));
        assert_eq!(trainer_threads(ComputeDevice::Cpu, 4, 2), Some(1));
        assert_eq!(trainer_threads(ComputeDevice::Gpu(0), 2, 16), None);
    }

    #[test]
    fn two_cpu_trainers_by_default_from_two_cores_one_per_eight_cores_above() {
        let cpu = |cores| default_trainers(ComputeDevice::Cpu, cores);
        let gpu = |cores| default_trainers(ComputeDevice::Gpu(0), cores);
        assert_eq!([cpu(1), cpu(2), cpu(15), cpu(16), cpu(24), cpu(64)], [1, 2, 2, 2, 3, 8]);
        assert_eq!([gpu(1), gpu(2), gpu(15), gpu(16), gpu(64)], [1, 1, 1, 2, 8]);
        assert_eq!(default_trainers(ComputeDevice::GpuAuto, 2), 1);
    }

    #[test]
    fn the_plain_progress_line_has_the_time_the_counts_and_each_active_attempt() {
        let mut latest = Latest { runs: 8, ..Latest::default() };
        latest.counts =
            Counts { done: 2, failed: 1, training: 1, evaluating: 2, ..Counts::default() };
        let work = |n: u8| Attempt { work: Id([n; 16]), number: 1 };
        latest.active.insert(work(2), "bbbb 3/10 eval".into());
        latest.active.insert(work(1), "aaaa 40/100 loss 2.000".into());
        assert_eq!(
            latest.line(Duration::from_secs(3723)),
            "01:02:03 3/8 runs done, 1 training, 2 evaluating, 1 failed; aaaa 40/100 loss 2.000; \
             bbbb 3/10 eval"
        );
    }

    #[test]
    fn a_newer_attempt_at_the_same_work_supersedes_the_shown_one() {
        let at = |w: u8, number| Attempt { work: Id([w; 16]), number };
        let shown = [at(1, 1), at(2, 1), at(1, 3)];
        assert_eq!(superseded(shown.iter(), at(1, 2)), [at(1, 1), at(1, 3)]);
        assert!(superseded(shown.iter(), at(2, 1)).is_empty(), "the same attempt stays");
        assert!(superseded(shown.iter(), at(3, 1)).is_empty(), "other work stays");
    }
}
