//! Scripted scenarios for the scheduler, toyDB-style, plus unit and randomised tests.
//!
//! A script (`scripts/*.txt`) starts with header lines `! sweep ...` and `! config ...`, then
//! commands `> <now_ms> <command> <args>`, each followed by the actions it must produce, one per
//! line (log lines are left out). Lines starting with `#` are comments. Every step's actions are also applied to
//! a real [`Store`] in a temporary folder, `restart` rebuilds the scheduler from that store, and
//! every script ends with the store's integrity check.
//!
//! Commands: `hello PEER trainer|evaluator [slots=N] [datasets=a,b] [device=cpu|gpuN]`,
//! `ask PEER [as=ROLE]`,
//! `progress W#N`, `ckpt W#N step=S`, `finish W#N step=S`, `fail W#N KIND`,
//! `result W#N [scans=N] [classes=C] [target=T]`, `peer-gone PEER`, `tick`, `restart`, `counts`.
//! A work `W` is `r<index>` (training) or `r<index>/t<target>`.

use std::collections::HashMap;
use std::fmt::Write as _;

use lidar::rng::SplitMix64;
use protocol::run::RealDataset;
use protocol::{
    Attempt, CheckpointRef, ConfusionMatrix, Device, EvalResult, Failure, FailureKind, Id, Message,
    PeerHello, Progress, RefusalKind, Role, RunFailed, RunFinished, Sha256, Work, WorkRequest,
};
use sha2::Digest as _;
use uuid::Uuid;

use super::*;
use crate::store::Store;
use crate::store::tests::TempDir;
use protocol::CheckpointKind::{Best, Final};
use protocol::ValidationScore;
use spec::{self, Run};

/// The sweep a script runs: smoke profile, synthetic or real domains, `seeds` runs.
fn sweep_runs(source: &str, targets: &str, seeds: u64) -> Vec<Run> {
    let text = format!(
        "name: script\nprofile: smoke\nsource: {source}\ntargets: [{targets}]\nseeds: {seeds}\n"
    );
    let sweep = spec::parse(&text).unwrap_or_else(|d| panic!("bad script sweep {text}: {d:?}"));
    sweep.runs().collect()
}

fn peer_id(name: &str) -> Id {
    Id::from(Uuid::new_v5(&Uuid::NAMESPACE_OID, name.as_bytes()))
}

/// The checkpoint a script means by `step=S` of run `run`: a hash of both.
fn checkpoint(run: Id, step: u64) -> CheckpointRef {
    let digest = sha2::Sha256::digest(format!("{run}/{step}").as_bytes());
    CheckpointRef { hash: Sha256(digest.into()), step, size: 1000 + step }
}

fn dataset(name: &str) -> RealDataset {
    RealDataset::ALL[RealDataset::NAMES.iter().position(|n| *n == name).expect("dataset name")]
}

fn failure_kind(name: &str) -> FailureKind {
    let all = [
        FailureKind::InvalidConfig,
        FailureKind::Data,
        FailureKind::Diverged,
        FailureKind::Checkpoint,
        FailureKind::Interrupted,
        FailureKind::Internal,
    ];
    all.into_iter()
        .find(|k| AttemptOutcome::Failed(*k).name() == format!("failed/{name}"))
        .unwrap_or_else(|| panic!("unknown failure kind {name}"))
}

fn refusal_name(kind: RefusalKind) -> &'static str {
    match kind {
        RefusalKind::StaleAttempt => "stale-attempt",
        RefusalKind::Unknown => "unknown",
        RefusalKind::Invalid => "invalid",
        RefusalKind::NotAllowed => "not-allowed",
    }
}

/// A scheduler under a script, its store and the names that make actions readable.
struct Harness {
    config: Config,
    runs: Vec<Run>,
    sched: Scheduler,
    store: Store,
    dir: TempDir,
    names: HashMap<Id, String>,
    hashes: HashMap<Sha256, u64>,
}

impl Harness {
    fn new(config: Config, runs: Vec<Run>) -> Harness {
        let dir = TempDir::new("scheduler");
        let mut store = Store::open(dir.path()).unwrap();
        store.register(&config.sweep, &runs).unwrap();
        let mut names = HashMap::new();
        for run in &runs {
            let id = Id::from(run.id);
            names.insert(id, format!("r{}", run.index));
            for t in 0..run.spec.targets.len() as u32 {
                names.insert(eval_task_id(id, t, Final), format!("r{}/t{t}", run.index));
                names.insert(eval_task_id(id, t, Best), format!("r{}/b{t}", run.index));
            }
        }
        let sched = Scheduler::new(config.clone(), runs.clone());
        Harness { config, runs, sched, store, dir, names, hashes: HashMap::new() }
    }

    fn run_id(&self, index: u64) -> Id {
        let run = self.runs.iter().find(|r| r.index == index).expect("no such run index");
        Id::from(run.id)
    }

    /// `r3#2`, `r3/t1#2` (target 1, final checkpoint) or `r3/b1#2` (target 1, best).
    fn attempt(&self, text: &str) -> Attempt {
        let (work, number) = text.split_once('#').expect("work#number");
        let number = number.parse().expect("attempt number");
        let (run, target) = match (work.split_once("/t"), work.split_once("/b")) {
            (Some((run, t)), _) => (run, Some((t.parse::<u32>().expect("target"), Final))),
            (_, Some((run, t))) => (run, Some((t.parse::<u32>().expect("target"), Best))),
            _ => (work, None),
        };
        let run = self.run_id(run.trim_start_matches('r').parse().expect("run index"));
        let work = target.map_or(run, |(t, kind)| eval_task_id(run, t, kind));
        Attempt { work, number }
    }

    fn name(&self, id: Id) -> String {
        self.names.get(&id).cloned().unwrap_or_else(|| id.short())
    }

    fn step(&mut self, now: u64, event: Event) -> Vec<String> {
        let actions = self.sched.step(now, event);
        self.store.apply(now, &actions).unwrap();
        actions.iter().filter_map(|a| self.render(a)).collect()
    }

    fn render(&self, action: &Action) -> Option<String> {
        let step = |c: &CheckpointRef| {
            let step = self.hashes.get(&c.hash).copied();
            step.map_or_else(|| format!("{:?}", c.hash), |s| format!("step{s}"))
        };
        Some(match action {
            Action::Log { .. } => return None,
            Action::SweepDone => "sweep done".into(),
            Action::Reply(message) => match message {
                Message::Welcome(w) => format!("reply welcome lease={}", w.lease_ms),
                Message::Ack => "reply ack".into(),
                Message::Refusal(r) => format!("reply refused {}", refusal_name(r.kind)),
                Message::Work(Work::Idle { retry_after_ms }) => {
                    format!("reply idle {retry_after_ms}")
                }
                Message::Work(Work::Finished) => "reply finished".into(),
                Message::Work(Work::Train(a)) => format!(
                    "reply train {} #{} resume={}",
                    self.name(a.attempt.work),
                    a.attempt.number,
                    a.resume.as_ref().map_or("-".into(), step)
                ),
                Message::Work(Work::Evaluate(t)) => format!(
                    "reply eval {} #{} {} ckpt={}",
                    self.name(t.attempt.work),
                    t.attempt.number,
                    t.target.name(),
                    step(&t.checkpoint)
                ),
                other => format!("reply {}", other.kind()),
            },
            Action::Persist(record) => match record {
                Record::RunState { run, status, .. } => {
                    format!("persist {} -> {}", self.name(*run), status.name())
                }
                Record::AttemptStarted { attempt, peer, .. } => format!(
                    "persist start {} #{} on {}",
                    self.name(attempt.work),
                    attempt.number,
                    self.peer_name(*peer)
                ),
                Record::AttemptEnded { attempt, outcome, .. } => format!(
                    "persist end {} #{} {}",
                    self.name(attempt.work),
                    attempt.number,
                    outcome.name()
                ),
                Record::Checkpoint(c) => {
                    format!("persist checkpoint {} {}", self.name(c.run), step(&c.checkpoint))
                }
                Record::Trained { run, checkpoint, best, validation } => {
                    let best = match best {
                        Some(b) if b.hash == checkpoint.hash => " best=final".to_string(),
                        Some(b) => format!(" best={}", step(b)),
                        None => String::new(),
                    };
                    let scores = validation.len();
                    let scores =
                        if scores > 0 { format!(" validated={scores}") } else { String::new() };
                    format!(
                        "persist trained {} {}{best}{scores}",
                        self.name(*run),
                        step(checkpoint)
                    )
                }
                Record::Metric(m) => format!(
                    "persist metric {}/{}{} scans={}",
                    self.name(m.run),
                    if m.checkpoint_kind == Best { "b" } else { "t" },
                    m.target_index,
                    m.scans
                ),
            },
        })
    }

    fn peer_name(&self, id: Id) -> String {
        ["a", "b", "c", "d", "e", "g", "e1", "e2", "t1", "t2"]
            .into_iter()
            .find(|n| peer_id(n) == id)
            .map_or_else(|| id.short(), str::to_string)
    }

    fn counts(&self) -> String {
        let c = self.sched.counts();
        format!(
            "counts pending={} training={} trained={} evaluating={} done={} failed={}",
            c.pending, c.training, c.trained, c.evaluating, c.done, c.failed
        )
    }

    /// Runs one command line; returns the rendered actions.
    fn command(&mut self, line: &str) -> Vec<String> {
        let mut words = line.split_whitespace();
        let now: u64 = words.next().and_then(|w| w.parse().ok()).expect("> <now_ms> <command>");
        let command = words.next().expect("a command");
        let args: Vec<&str> = words.collect();
        let opt = |key: &str| {
            args.iter().find_map(|a| a.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        };
        let role = |name: &str| match name {
            "trainer" => Role::Trainer,
            "evaluator" => Role::Evaluator,
            other => panic!("unknown role {other}"),
        };
        let event = match command {
            "hello" => Event::Hello(PeerHello {
                peer: peer_id(args[0]),
                role: role(args[1]),
                device: match opt("device") {
                    None | Some("cpu") => Device::Cpu,
                    Some(gpu) => Device::Wgpu(gpu.trim_start_matches("gpu").parse().expect("gpuN")),
                },
                cores: 2,
                slots: opt("slots").map_or(1, |s| s.parse().expect("slots")),
                datasets: opt("datasets")
                    .map(|d| d.split(',').map(dataset).collect())
                    .unwrap_or_default(),
                software: "script".into(),
            }),
            "ask" => {
                let as_role = opt("as").map(role);
                let peer = peer_id(args[0]);
                let role = as_role.unwrap_or_else(|| {
                    if args[0].starts_with('e') { Role::Evaluator } else { Role::Trainer }
                });
                Event::WorkRequest(WorkRequest { peer, role })
            }
            "progress" => Event::Progress(Progress {
                attempt: self.attempt(args[0]),
                done: 1,
                total: 20,
                losses: Vec::new(),
                lr: 0.01,
                scans_per_s: 1.0,
            }),
            "ckpt" | "finish" => {
                let attempt = self.attempt(args[0]);
                let run = self
                    .names
                    .iter()
                    .find(|(_, n)| Some(n.as_str()) == args[0].split(['#', '/']).next());
                let run = *run.expect("run of the attempt").0;
                let step: u64 = opt("step").expect("step=").parse().expect("step");
                // `best=<step>`: the best-validated checkpoint; `validated=<n>`: n scores.
                let best = opt("best").map(|b| checkpoint(run, b.parse().expect("best")));
                let checkpoint = checkpoint(run, step);
                self.hashes.insert(checkpoint.hash, step);
                if command == "ckpt" {
                    Event::CheckpointStored { attempt, checkpoint, path: format!("ckpt/{step}") }
                } else {
                    // `validated=nan`: one score that is not a number.
                    let validation = match opt("validated") {
                        Some("nan") => vec![ValidationScore { step: 10, miou: f64::NAN }],
                        n => (1..=n.map_or(0, |n| n.parse().expect("count")))
                            .map(|s| ValidationScore { step: 10 * s, miou: 0.1 * s as f64 })
                            .collect(),
                    };
                    Event::RunFinished(RunFinished { attempt, checkpoint, best, validation })
                }
            }
            "fail" => Event::RunFailed(RunFailed {
                attempt: self.attempt(args[0]),
                failure: Failure { kind: failure_kind(args[1]), text: "script".into() },
            }),
            "result" => {
                let attempt = self.attempt(args[0]);
                let work = args[0].split('#').next().expect("r<i>/t<j>#n");
                let (kind, (run, target)) = match work.split_once("/t") {
                    Some(parts) => (Final, parts),
                    None => (Best, work.split_once("/b").expect("r<i>/t<j>#n or r<i>/b<j>#n")),
                };
                let run = self.run_id(run.trim_start_matches('r').parse().expect("run"));
                let target = opt("target").unwrap_or(target).parse().expect("target");
                let classes: u16 = opt("classes").map_or(10, |c| c.parse().expect("classes"));
                // A diagonal-heavy matrix whose counts depend on the target, so scores differ.
                let n = usize::from(classes.max(1));
                let counts = (0..n * n)
                    .map(|i| if i / n == i % n { 100 + u64::from(target) } else { 1 })
                    .collect();
                Event::EvalResult(EvalResult {
                    attempt,
                    run,
                    target_index: target,
                    checkpoint_kind: opt("kind").map_or(kind, |k| match k {
                        "final" => Final,
                        _ => Best,
                    }),
                    confusion: ConfusionMatrix { classes, counts },
                    scans: opt("scans").map_or(4, |s| s.parse().expect("scans")),
                })
            }
            "peer-gone" => Event::PeerGone(peer_id(args[0])),
            "tick" => Event::Tick,
            "counts" => return vec![self.counts()],
            "restart" => {
                // A new process: a new connection to the same file, nothing kept in memory.
                let dir = self.dir.path().to_owned();
                self.store = Store::open(&dir).unwrap();
                let snapshot = self.store.load().unwrap();
                self.sched =
                    Scheduler::restore(self.config.clone(), self.runs.clone(), snapshot).unwrap();
                return vec![self.counts()];
            }
            other => panic!("unknown command {other}"),
        };
        self.step(now, event)
    }
}

/// Parses `! config lease=.. max-failures=.. backoff=.. backoff-max=.. idle=..`.
fn config_of(line: &str) -> Config {
    let mut config = Config::new("script", Id(*Uuid::from_u128(7).as_bytes()));
    for word in line.split_whitespace() {
        let Some((key, value)) = word.split_once('=') else { continue };
        if key == "train_on" {
            let i = TrainOn::NAMES.iter().position(|n| *n == value).expect("train_on value");
            config.train_on = TrainOn::ALL[i];
            continue;
        }
        let value: u64 = value.parse().expect("config value");
        match key {
            "lease" => config.lease_ms = value,
            "max-failures" => config.max_failures = value as u32,
            "backoff" => config.backoff_ms = value,
            "backoff-max" => config.backoff_max_ms = value,
            "idle" => config.idle_retry_ms = value,
            other => panic!("unknown config key {other}"),
        }
    }
    config
}

/// Runs a script and compares its transcript with the expected one.
fn check(script: &str) {
    let mut config = config_of("");
    let mut sweep = ("synthetic-kitti".to_string(), "synthetic-kitti".to_string(), 1);
    let mut expected = String::new();
    let mut commands = Vec::new();
    for raw in script.lines() {
        // Only whole lines are comments: `#` also marks attempt numbers (`r0#1`, `r0 #1`).
        let line = if raw.trim_start().starts_with('#') { "" } else { raw };
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(header) = line.strip_prefix("! config") {
            config = config_of(header);
        } else if let Some(header) = line.strip_prefix("! sweep") {
            for word in header.split_whitespace() {
                match word.split_once('=') {
                    Some(("source", v)) => sweep.0 = v.to_string(),
                    Some(("targets", v)) => sweep.1 = v.replace(',', ", "),
                    Some(("seeds", v)) => sweep.2 = v.parse().expect("seeds"),
                    _ => panic!("bad sweep header word {word}"),
                }
            }
        } else if let Some(command) = line.strip_prefix('>') {
            commands.push(command.trim().to_string());
            let _ = writeln!(expected, "> {}", command.trim());
        } else {
            let _ = writeln!(expected, "{line}");
        }
    }
    let runs = sweep_runs(&sweep.0, &sweep.1, sweep.2);
    let mut harness = Harness::new(config, runs);
    let mut actual = String::new();
    for command in &commands {
        let _ = writeln!(actual, "> {command}");
        for line in harness.command(command) {
            let _ = writeln!(actual, "{line}");
        }
    }
    if actual != expected {
        let (n, (want, got)) = expected
            .lines()
            .chain(std::iter::repeat("<end>"))
            .zip(actual.lines().chain(std::iter::repeat("<end>")))
            .enumerate()
            .find(|(_, (a, b))| a != b)
            .expect("transcripts differ somewhere");
        panic!(
            "transcript differs at line {}:\n  expected: {want}\n  actual:   {got}\n\nwhole actual transcript:\n{actual}",
            n + 1
        );
    }
    let problems = harness.store.integrity_check().unwrap();
    assert!(problems.is_empty(), "store integrity: {problems:#?}");
}

#[test]
fn script_peer_joins_dies_and_returns_late() {
    check(include_str!("scripts/join_die_return.txt"));
}

#[test]
fn script_two_peers_race_for_one_run() {
    check(include_str!("scripts/race.txt"));
}

#[test]
fn script_lease_expires_under_a_silent_peer() {
    check(include_str!("scripts/lease.txt"));
}

#[test]
fn script_retries_with_backoff_up_to_max_failures() {
    check(include_str!("scripts/retries.txt"));
}

#[test]
fn script_finished_run_never_runs_again() {
    check(include_str!("scripts/finished.txt"));
}

#[test]
fn script_best_checkpoints_are_evaluated_beside_the_final_ones() {
    check(include_str!("scripts/best.txt"));
}

#[test]
fn script_evaluation_tasks_per_target() {
    check(include_str!("scripts/eval.txt"));
}

#[test]
fn script_capabilities_and_slots() {
    check(include_str!("scripts/capabilities.txt"));
    check(include_str!("scripts/train_on.txt"));
}

#[test]
fn script_restart_rebuilds_from_the_store() {
    check(include_str!("scripts/restart.txt"));
}

#[test]
fn a_script_with_a_wrong_expectation_fails() {
    let script = "> 0 hello a trainer\nreply welcome lease=30000\n> 1 ask a\nreply idle 1000\n";
    let result = std::panic::catch_unwind(|| check(script));
    let message = result.expect_err("the run was handed out, not idle");
    let text = message.downcast_ref::<String>().cloned().unwrap_or_default();
    assert!(text.contains("line 4"), "{text}");
}

#[test]
fn backoff_doubles_and_caps() {
    let mut config = config_of("backoff=100 backoff-max=450");
    assert_eq!(
        (1..=5).map(|f| config.backoff(f)).collect::<Vec<_>>(),
        vec![100, 200, 400, 450, 450]
    );
    config.backoff_max_ms = u64::MAX;
    assert_eq!(config.backoff(200), 100 << 40, "the exponent is capped, no overflow");
}

#[test]
fn names_round_trip() {
    for status in RunStatus::ALL {
        assert_eq!(RunStatus::parse(status.name()), Some(*status));
    }
    let outcomes = [
        AttemptOutcome::Finished,
        AttemptOutcome::Lost,
        AttemptOutcome::Expired,
        AttemptOutcome::Cancelled,
        AttemptOutcome::Abandoned,
        AttemptOutcome::Failed(FailureKind::InvalidConfig),
        AttemptOutcome::Failed(FailureKind::Data),
        AttemptOutcome::Failed(FailureKind::Diverged),
        AttemptOutcome::Failed(FailureKind::Checkpoint),
        AttemptOutcome::Failed(FailureKind::Interrupted),
        AttemptOutcome::Failed(FailureKind::Internal),
    ];
    let names: std::collections::HashSet<&str> = outcomes.iter().map(|o| o.name()).collect();
    assert_eq!(names.len(), outcomes.len(), "every outcome has its own name");
    for outcome in outcomes {
        assert_eq!(AttemptOutcome::parse(outcome.name()), Some(outcome));
    }
    assert_eq!(AttemptOutcome::parse("running"), None);
}

#[test]
fn eval_task_ids_are_stable_and_distinct() {
    let run = Id(*Uuid::from_u128(0x1234).as_bytes());
    let expected = Uuid::new_v5(&run.uuid(), b"eval/1");
    assert_eq!(eval_task_id(run, 1, Final).uuid(), expected);
    assert_eq!(eval_task_id(run, 1, Best).uuid(), Uuid::new_v5(&run.uuid(), b"eval-best/1"));
    assert_ne!(eval_task_id(run, 0, Final), eval_task_id(run, 1, Final));
    assert_ne!(eval_task_id(run, 0, Final), eval_task_id(run, 0, Best));
    assert_ne!(eval_task_id(run, 0, Final), run);
}

#[test]
fn restore_rejects_a_trained_run_without_checkpoint() {
    let runs = sweep_runs("synthetic-kitti", "synthetic-kitti", 1);
    let id = Id::from(runs[0].id);
    let snapshot = Snapshot {
        runs: vec![StoredRun {
            id,
            status: RunStatus::Evaluating,
            final_checkpoint: None,
            best_checkpoint: None,
        }],
        ..Snapshot::default()
    };
    let error = Scheduler::restore(config_of(""), runs.clone(), snapshot).unwrap_err();
    assert!(matches!(error, RestoreError::MissingCheckpoint { run, .. } if run == id));
    let snapshot = Snapshot {
        runs: vec![StoredRun {
            id,
            status: RunStatus::Done,
            final_checkpoint: Some(checkpoint(id, 20)),
            best_checkpoint: None,
        }],
        metrics: vec![StoredMetric {
            run: id,
            target_index: 1,
            checkpoint_kind: Final,
            confusion: ConfusionMatrix { classes: 1, counts: vec![1] },
            scans: 1,
        }],
        ..Snapshot::default()
    };
    let error = Scheduler::restore(config_of(""), runs, snapshot).unwrap_err();
    assert!(error.to_string().contains("target 1, but it has 1 target(s)"), "{error}");
}

/// Runs by status, counted one by one: what [`Scheduler::counts`] keeps as it goes.
fn recount(s: &Scheduler) -> Counts {
    let mut c = Counts::default();
    for run in &s.runs {
        *c.of(run.status) += 1;
    }
    c
}

/// Uniform in `0..n` (`n > 0`).
fn below(rng: &mut SplitMix64, n: usize) -> usize {
    rng.below(n as u64) as usize
}

/// Random peers doing random things, some of them stale or nonsense. After every step: no work
/// is held by two attempts, no peer holds more than its slots, every assignment quotes a fresh
/// attempt number, and work never starts again once done. At the end the store is consistent,
/// and the same seed replays to the same actions.
#[test]
fn random_schedules_keep_the_invariants() {
    let runs = sweep_runs("synthetic-kitti", "synthetic-kitti, synthetic-poss", 4);
    let mut seen: HashMap<&'static str, usize> = HashMap::new();
    for seed in 0..24u64 {
        let first = random_schedule(seed, &runs);
        let again = random_schedule(seed, &runs);
        assert_eq!(first, again, "seed {seed} replays differently");
        for action in &first {
            let kind = match action {
                Action::Reply(Message::Work(Work::Evaluate(_))) => "eval",
                Action::Reply(Message::Refusal(r)) if r.kind == RefusalKind::StaleAttempt => {
                    "stale"
                }
                Action::Persist(Record::RunState { status: RunStatus::Done, .. }) => "done",
                Action::Persist(Record::RunState { status: RunStatus::Failed, .. }) => "failed",
                Action::Persist(Record::AttemptEnded {
                    outcome: AttemptOutcome::Expired, ..
                }) => "expired",
                _ => continue,
            };
            *seen.entry(kind).or_default() += 1;
        }
    }
    // The random walk must reach the interesting states, or it proves nothing.
    for kind in ["eval", "stale", "done", "failed", "expired"] {
        assert!(seen.get(kind).is_some_and(|&n| n > 0), "no `{kind}` in any schedule: {seen:?}");
    }
}

fn random_schedule(seed: u64, runs: &[Run]) -> Vec<Action> {
    let mut config = config_of("lease=300 max-failures=3 backoff=20 backoff-max=80 idle=10");
    config.sweep = "random".into();
    let mut h = Harness::new(config, runs.to_vec());
    let mut rng = SplitMix64::new(seed);
    let peers = ["t1", "t2", "e1", "e2"];
    // Every attempt handed out so far, so the peers can quote old (stale) ones.
    let mut handed: Vec<(Attempt, Option<(Id, u32)>)> = Vec::new();
    let mut highest: HashMap<Id, u32> = HashMap::new();
    let mut done_work: std::collections::HashSet<Id> = std::collections::HashSet::new();
    let mut log = Vec::new();
    let mut now = 0;
    for _ in 0..160 {
        now += rng.below(60);
        let peer = peers[below(&mut rng, peers.len())];
        let asked = peer_id(peer);
        // Mostly one of the latest attempts (live ones), sometimes any old one (stale).
        let pick = |rng: &mut SplitMix64| {
            let n = handed.len();
            (n > 0).then(|| {
                if below(rng, 4) > 0 {
                    handed[n - 1 - below(rng, n.min(4))]
                } else {
                    handed[below(rng, n)]
                }
            })
        };
        let event = match below(&mut rng, 17) {
            0 | 1 => Event::Hello(PeerHello {
                peer: peer_id(peer),
                role: if peer.starts_with('t') { Role::Trainer } else { Role::Evaluator },
                device: Device::Cpu,
                cores: 1,
                slots: 1 + below(&mut rng, 2) as u32,
                datasets: Vec::new(),
                software: "random".into(),
            }),
            2..=5 => Event::WorkRequest(WorkRequest {
                peer: peer_id(peer),
                role: if peer.starts_with('t') { Role::Trainer } else { Role::Evaluator },
            }),
            6 | 7 => match pick(&mut rng) {
                Some((attempt, _)) => Event::Progress(Progress {
                    attempt,
                    done: 1,
                    total: 2,
                    losses: Vec::new(),
                    lr: 0.0,
                    scans_per_s: 0.0,
                }),
                None => Event::Tick,
            },
            8 | 9 => match pick(&mut rng) {
                Some((attempt, None)) => {
                    let step = 10 * (1 + rng.below(2));
                    Event::CheckpointStored {
                        attempt,
                        checkpoint: checkpoint(attempt.work, step),
                        path: String::new(),
                    }
                }
                _ => Event::Tick,
            },
            10..=12 => match pick(&mut rng) {
                Some((attempt, None)) => Event::RunFinished(RunFinished {
                    attempt,
                    checkpoint: checkpoint(attempt.work, 10 * (1 + rng.below(2))),
                    best: None,
                    validation: Vec::new(),
                }),
                Some((attempt, Some((run, target)))) => Event::EvalResult(EvalResult {
                    attempt,
                    run,
                    target_index: target,
                    checkpoint_kind: CheckpointKind::Final,
                    confusion: ConfusionMatrix { classes: 2, counts: vec![3, 1, 0, 5] },
                    scans: 2,
                }),
                None => Event::Tick,
            },
            13 => match pick(&mut rng) {
                Some((attempt, _)) => {
                    let kinds =
                        [FailureKind::Diverged, FailureKind::Interrupted, FailureKind::Data];
                    Event::RunFailed(RunFailed {
                        attempt,
                        failure: Failure { kind: kinds[below(&mut rng, 3)], text: String::new() },
                    })
                }
                None => Event::Tick,
            },
            // Every peer falls silent past the lease: their attempts expire.
            14 => {
                now += h.config.lease_ms + 1;
                Event::Tick
            }
            15 => Event::PeerGone(peer_id(peer)),
            _ => Event::Tick,
        };
        let actions = h.sched.step(now, event);
        h.store.apply(now, &actions).unwrap();
        for action in &actions {
            match action {
                Action::Reply(Message::Work(Work::Train(a))) => {
                    let last = highest.entry(a.attempt.work).or_default();
                    assert_eq!(
                        a.attempt.number,
                        *last + 1,
                        "seed {seed}: attempt numbers grow by 1"
                    );
                    *last = a.attempt.number;
                    assert!(
                        !done_work.contains(&a.attempt.work),
                        "seed {seed}: trained run handed out again"
                    );
                    handed.push((a.attempt, None));
                }
                Action::Reply(Message::Work(Work::Evaluate(t))) => {
                    let last = highest.entry(t.attempt.work).or_default();
                    assert_eq!(
                        t.attempt.number,
                        *last + 1,
                        "seed {seed}: attempt numbers grow by 1"
                    );
                    *last = t.attempt.number;
                    assert!(
                        !done_work.contains(&t.attempt.work),
                        "seed {seed}: scored task handed out again"
                    );
                    handed.push((t.attempt, Some((t.run, t.target_index))));
                }
                Action::Persist(Record::AttemptEnded {
                    attempt,
                    outcome: AttemptOutcome::Finished,
                    ..
                }) => {
                    done_work.insert(attempt.work);
                }
                _ => {}
            }
        }
        // Structural invariants of the state itself. A peer may say hello again with fewer
        // slots than it holds; it just gets nothing new until it is under them.
        let assigned = actions
            .iter()
            .any(|a| matches!(a, Action::Reply(Message::Work(Work::Train(_) | Work::Evaluate(_)))));
        if assigned {
            let peer = &h.sched.peers[&asked];
            assert!(peer.held.len() <= peer.slots as usize, "seed {seed}: a peer over its slots");
        }
        let mut holders: HashMap<WorkRef, usize> = HashMap::new();
        for peer in h.sched.peers.values() {
            for r in &peer.held {
                *holders.entry(*r).or_default() += 1;
            }
        }
        assert!(holders.values().all(|&n| n == 1), "seed {seed}: work held twice");
        assert_eq!(h.sched.counts(), recount(&h.sched), "seed {seed}: counts out of step");
        for r in &h.sched.active {
            let work = h.sched.runs[r.slot].work(r.target).unwrap();
            assert!(work.active.is_some(), "seed {seed}: active set out of step");
        }
        log.extend(actions);
    }
    let problems = h.store.integrity_check().unwrap();
    assert!(problems.is_empty(), "seed {seed}: {problems:#?}");
    // Restoring from the store reproduces the terminal states.
    let snapshot = h.store.load().unwrap();
    let restored = Scheduler::restore(h.config.clone(), runs.to_vec(), snapshot).unwrap();
    let (before, after) = (h.sched.counts(), restored.counts());
    assert_eq!(after, recount(&restored), "seed {seed}: restored counts out of step");
    assert_eq!((before.done, before.failed), (after.done, after.failed), "seed {seed}");
    log
}

#[test]
fn runs_that_train_on_gpus_only_say_so_while_no_gpu_trainer_is_connected() {
    let runs = sweep_runs("synthetic-kitti", "synthetic-kitti", 2);
    let mut config = Config::new("script", peer_id("coordinator"));
    config.train_on = TrainOn::Gpu;
    let mut s = Scheduler::new(config, runs);
    let logs = |actions: Vec<Action>, kind: &str| -> Vec<String> {
        actions
            .into_iter()
            .filter_map(|a| match a {
                Action::Log { kind: k, text, .. } if k == kind => Some(text),
                _ => None,
            })
            .collect()
    };
    let hello = |name: &str, device: Device| {
        Event::Hello(PeerHello {
            peer: peer_id(name),
            role: Role::Trainer,
            device,
            cores: 2,
            slots: 1,
            datasets: Vec::new(),
            software: "test".into(),
        })
    };
    // With train_on: any, no trainer at all is no reason to warn about devices.
    let any = sweep_runs("synthetic-kitti", "synthetic-kitti", 2);
    let mut plain = Scheduler::new(Config::new("script", peer_id("coordinator")), any);
    assert!(logs(plain.tick(10_000), "waiting").is_empty());
    let cpu = s.step(0, hello("t-cpu", Device::Cpu));
    assert!(
        logs(cpu, "hello").iter().any(|t| t.ends_with(
            "trains on the CPU, but this sweep trains on GPUs only (train_on: gpu): it gets no runs"
        )),
        "the CPU trainer is told why it gets nothing"
    );
    assert_eq!(
        logs(s.tick(10_000), "waiting"),
        ["2 run(s) train on a GPU only (train_on: gpu), and no connected trainer does: start \
          `sweep peer --role trainer --device vulkan:0` on a GPU node"]
    );
    assert!(logs(s.tick(20_000), "waiting").is_empty(), "said once");
    let gpu = s.step(21_000, hello("t-gpu", Device::Wgpu(0)));
    assert!(logs(gpu, "hello").iter().all(|t| !t.contains("gets no runs")));
    assert!(logs(s.tick(30_000), "waiting").is_empty(), "a GPU trainer is here now");
    s.step(31_000, Event::PeerGone(peer_id("t-gpu")));
    assert_eq!(logs(s.tick(40_000), "waiting").len(), 1, "said again once none is");
}

#[test]
fn work_no_connected_peer_can_read_is_reported_as_waiting_once_until_a_peer_can() {
    let runs = sweep_runs("semantickitti", "semantickitti", 2);
    let mut s = Scheduler::new(Config::new("script", peer_id("coordinator")), runs);
    let waiting = |actions: Vec<Action>| -> Vec<String> {
        actions
            .into_iter()
            .filter_map(|a| match a {
                Action::Log { kind: "waiting", text, level } => {
                    assert_eq!(level, Level::Warn);
                    Some(text)
                }
                _ => None,
            })
            .collect()
    };
    let hello = |name: &str, datasets: Vec<RealDataset>| {
        Event::Hello(PeerHello {
            peer: peer_id(name),
            role: Role::Trainer,
            device: Device::Cpu,
            cores: 2,
            slots: 1,
            datasets,
            software: "test".into(),
        })
    };
    // Peers starting beside the coordinator get time to say hello.
    assert!(waiting(s.tick(9_999)).is_empty());
    s.step(9_999, hello("t-synthetic", Vec::new()));
    assert_eq!(
        waiting(s.tick(10_000)),
        ["2 run(s) need semantickitti, and no connected trainer reads it: start `sweep peer \
          --role trainer --data-root DIR` on a node that has it (DIR/semantickitti), or give the \
          sweep file its path"]
    );
    assert!(waiting(s.tick(20_000)).is_empty(), "said once");
    s.step(21_000, hello("t-kitti", vec![RealDataset::SemanticKitti]));
    assert!(waiting(s.tick(30_000)).is_empty(), "a trainer can read it now");
    s.step(31_000, Event::PeerGone(peer_id("t-kitti")));
    assert_eq!(waiting(s.tick(40_000)).len(), 1, "said again once nobody can");
}
