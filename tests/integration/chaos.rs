//! The chaos soak: a sweep runs on a coordinator with three trainer and two evaluator processes
//! while a seeded random schedule SIGKILLs peers at random moments (each restarted as a fresh
//! process) and kills and restarts the coordinator. At the end every run must be trained once
//! and scored once per target, with metrics bitwise equal to the uninterrupted sweep's, a clean
//! store and no checkpoint left beyond the retention rule.
//!
//! `CHAOS_SEED=N` replays a schedule (timings still vary with the machine); the seed and the
//! timeline of kills are printed when the test fails.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant, SystemTime};

use coordinator::artifacts::{ArtifactStore, StoreConfig};
use coordinator::scheduler::{AttemptOutcome, RunStatus, Snapshot};
use coordinator::store::Store;
use lidar::rng::SplitMix64;
use protocol::{Id, Sha256};

use crate::cluster::{Cluster, Proc, Reference, SERIAL, metrics, reference};

const SWEEP: &str = "tests/sweeps/chaos.yaml";
/// The sweep's targets, in order (evaluator logs name them).
const TARGETS: [&str; 2] = ["synthetic-kitti", "synthetic-poss"];
/// Training steps per run, as the sweep file sets them.
const STEPS: u64 = 14;
const TRAINERS: usize = 3;
const EVALUATORS: usize = 2;
const MIN_KILLS: usize = 20;
const MIN_RESTARTS: usize = 2;
/// A work item is spared once it has this many counted failures: each doubles its backoff
/// (1, 2, 4 s), and more would make the soak's length a matter of luck.
const KILLS_PER_WORK: usize = 3;
/// Attempt lease: killed peers are fenced by their vanished liveliness token long before.
const LEASE_MS: u64 = 10_000;
const POLL: Duration = Duration::from_millis(100);

/// What a peer process said it started last.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Held {
    Training { run: Id, attempt: u32 },
    Evaluating { run: Id, target: u32 },
}

impl Held {
    fn describe(self) -> String {
        match self {
            Held::Training { run, attempt } => {
                format!("training {} attempt {attempt}", run.short())
            }
            Held::Evaluating { run, target } => {
                format!("evaluating {} on {}", run.short(), TARGETS[target as usize])
            }
        }
    }
}

/// The value of `key=` in a log line (a span's or an event's field), up to the next space or
/// the span's closing brace, without quotes.
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let at = [format!(" {key}="), format!("{{{key}=")]
        .iter()
        .filter_map(|k| line.find(k.as_str()))
        .min()?
        + key.len()
        + 2;
    let value = line[at..].split([' ', '}']).next()?;
    Some(value.trim_matches('"'))
}

/// The last work a peer's log says it started: `attempt{run=ID attempt=N}: trainer::peer:
/// training` (trainer peer) or `attempt{run=ID attempt=N target="NAME"}: evaluator::peer:
/// evaluating` (evaluator peer).
fn last_work(log: &str) -> Option<Held> {
    log.lines().rev().find_map(|line| {
        let run: Id = field(line, "run")?.parse().ok()?;
        if line.contains("trainer::peer: training") {
            let attempt = field(line, "attempt")?.parse().ok()?;
            Some(Held::Training { run, attempt })
        } else if line.contains("evaluator::peer: evaluating") {
            let name = field(line, "target")?;
            let target = TARGETS.iter().position(|t| *t == name)? as u32;
            Some(Held::Evaluating { run, target })
        } else {
            None
        }
    })
}

/// Log lines as the peers write them (inside their `peer` and `attempt` spans) give their work.
#[test]
fn last_work_reads_the_attempt_span() {
    let log = "2026-12-16T23:45:07Z  INFO peer{peer=e915636d-8a23-4d7f-b386-ab88a44a4e3b \
        role=\"trainer\"}:attempt{run=90293bc7-7de7-55d8-a7c3-cc81284b525d attempt=2}: \
        trainer::peer: training resume=None\n\
        2026-12-16T23:46:03Z  INFO peer{peer=c7b3a729-a173-4e81-b2c5-856c3922d31e \
        role=\"evaluator\"}:attempt{run=90293bc7-7de7-55d8-a7c3-cc81284b525d attempt=1 \
        target=\"synthetic-poss\"}: evaluator::peer: evaluating\n";
    let run: Id = "90293bc7-7de7-55d8-a7c3-cc81284b525d".parse().expect("an id");
    let first = log.lines().next().expect("a line");
    assert_eq!(last_work(first), Some(Held::Training { run, attempt: 2 }));
    assert_eq!(last_work(log), Some(Held::Evaluating { run, target: 1 }));
}

/// Counted failures of the work `held` is part of, if the store shows it still running.
fn running(s: &Snapshot, held: Held) -> Option<usize> {
    let (run, target, number) = match held {
        Held::Training { run, attempt } => (run, None, Some(attempt)),
        Held::Evaluating { run, target } => (run, Some(target), None),
    };
    let of_work = || s.attempts.iter().filter(move |a| a.run == run && a.target_index == target);
    let live =
        of_work().any(|a| a.outcome.is_none() && number.is_none_or(|n| n == a.attempt.number));
    live.then(|| of_work().filter(|a| a.outcome.is_some_and(|o| o.counts_as_failure())).count())
}

/// One peer seat: the process now in it, and the restart due once it was killed.
struct Seat {
    role: &'static str,
    name: String,
    generation: u32,
    proc: Option<Proc>,
    restart_at: Option<Instant>,
    /// It left by itself (the sweep told it so): not restarted.
    left: bool,
}

impl Seat {
    fn start(&mut self, c: &Cluster) {
        self.generation += 1;
        let name = format!("{}#{}", self.name, self.generation);
        self.proc = Some(c.peer(&name, self.role));
        self.restart_at = None;
    }
}

/// The seed and what happened; printed if the test fails.
struct Chronicle {
    seed: u64,
    start: Instant,
    lines: Vec<String>,
}

impl Chronicle {
    fn note(&mut self, text: String) {
        self.lines.push(format!("{:7.2}s  {text}", self.start.elapsed().as_secs_f64()));
    }
}

impl Drop for Chronicle {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "chaos soak failed with seed {} (replay: CHAOS_SEED={}); timeline:\n{}",
                self.seed,
                self.seed,
                self.lines.join("\n")
            );
        }
    }
}

/// How far the sweep is, 0 to 1: training weighs as much as six target evaluations (about
/// their share of the time), a run's training counts by its latest stored step.
fn progress(s: &Snapshot) -> f64 {
    let trained = |r: &coordinator::scheduler::StoredRun| {
        if matches!(r.status, RunStatus::Pending | RunStatus::Training) {
            let step = s.checkpoints.iter().filter(|k| k.run == r.id).map(|k| k.checkpoint.step);
            step.max().unwrap_or(0).min(STEPS) as f64 / STEPS as f64
        } else {
            1.0
        }
    };
    let training: f64 = s.runs.iter().map(trained).sum::<f64>() * 6.0;
    let total = s.runs.len() as f64 * (6.0 + TARGETS.len() as f64);
    (training + s.metrics.len() as f64) / total.max(1.0)
}

/// What the sweep still waits for, for the deadline's message.
fn pending(s: Option<&Snapshot>) -> String {
    let Some(s) = s else { return "the store is unreadable".into() };
    let mut out = Vec::new();
    for r in s.runs.iter().filter(|r| r.status != RunStatus::Done) {
        let attempts: Vec<String> = s
            .attempts
            .iter()
            .filter(|a| a.run == r.id)
            .map(|a| {
                let what = a.target_index.map_or("train".to_string(), |t| format!("eval {t}"));
                format!("{what}#{}: {:?}", a.attempt.number, a.outcome)
            })
            .collect();
        out.push(format!(
            "run {} is {:?}; attempts [{}]",
            r.id.short(),
            r.status,
            attempts.join(", ")
        ));
    }
    if out.is_empty() { "every run is done".into() } else { out.join("\n") }
}

fn seed() -> u64 {
    match std::env::var("CHAOS_SEED") {
        Ok(text) => text.parse().unwrap_or_else(|e| panic!("CHAOS_SEED={text}: {e}")),
        Err(_) => SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .expect("the clock is past 1970")
            .as_nanos() as u64,
    }
}

#[test]
fn a_sweep_survives_random_kills_of_peers_and_coordinator_restarts() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let reference: Reference = reference(SWEEP);
    let seed = seed();
    println!("chaos seed {seed}; the reference sweep took {:.1?}", reference.wall);
    let mut rng = SplitMix64::new(seed);
    let mut chronicle = Chronicle { seed, start: Instant::now(), lines: Vec::new() };

    let mut c = Cluster::new(SWEEP, "chaos");
    c.coordinator_args = vec!["--max-failures".into(), "10".into()];
    // Kills scale with the machine: about 45 over the length of an uninterrupted sweep, more
    // often when they fall behind the sweep's progress.
    let gap = (reference.wall / 45).clamp(Duration::from_millis(300), Duration::from_secs(3));
    // The coordinator dies at random points of the sweep's progress: early in training, in the
    // middle, and late (most runs trained, evaluations going on).
    let mut coordinator_kills: Vec<f64> = [(0.05, 0.2), (0.35, 0.5), (0.65, 0.8)]
        .iter()
        .map(|&(lo, hi)| rng.range_f64(lo, hi))
        .collect();
    coordinator_kills.reverse();
    chronicle.note(format!(
        "kill gap ~{gap:.1?}, coordinator kills at progress {coordinator_kills:.2?}"
    ));

    let mut coordinator_generation = 1;
    let mut coordinator = Some(c.coordinator("coordinator#1", LEASE_MS));
    let mut coordinator_since = Instant::now();
    let mut coordinator_restart_at: Option<Instant> = None;
    let mut seats: Vec<Seat> = (0..TRAINERS + EVALUATORS)
        .map(|i| {
            let (role, n) =
                if i < TRAINERS { ("trainer", i + 1) } else { ("evaluator", i + 1 - TRAINERS) };
            Seat {
                role,
                name: format!("{role}-{n}"),
                generation: 0,
                proc: None,
                restart_at: None,
                left: false,
            }
        })
        .collect();
    for seat in &mut seats {
        seat.start(&c);
    }
    let (mut kills, mut restarts) = (0usize, 0usize);
    let mut kills_by_role: BTreeMap<&str, usize> = BTreeMap::new();
    let mut next_kill = Instant::now() + gap.mul_f64(rng.range_f64(0.5, 1.5));
    // The hard bound: the soak takes about twice the uninterrupted sweep.
    let limit = reference.wall * 4 + Duration::from_secs(60);
    let start = Instant::now();

    loop {
        let now = Instant::now();
        if now - start > limit {
            panic!(
                "the soak did not finish within {limit:.0?} ({kills} kills, {restarts} \
                 coordinator restarts); still pending:\n{}",
                pending(c.snapshot().as_ref())
            );
        }
        match &mut coordinator {
            Some(p) => {
                if let Some(status) = p.exited() {
                    assert!(status.success(), "{} failed ({status}):\n{}", p.name, p.log());
                    chronicle.note(format!("{} exited: sweep over", p.name));
                    break;
                }
            }
            None => {
                if coordinator_restart_at.is_some_and(|t| now >= t) {
                    coordinator_generation += 1;
                    let name = format!("coordinator#{coordinator_generation}");
                    chronicle.note(format!("start {name}"));
                    coordinator = Some(c.coordinator(&name, LEASE_MS));
                    coordinator_since = now;
                    coordinator_restart_at = None;
                    restarts += 1;
                }
            }
        }
        for seat in &mut seats {
            if let Some(p) = &mut seat.proc
                && let Some(status) = p.exited()
            {
                assert!(status.success(), "{} exited by itself ({status}):\n{}", p.name, p.log());
                chronicle.note(format!("{} left: told the sweep is finished", p.name));
                seat.proc = None;
                seat.left = true;
            }
            if seat.proc.is_none() && !seat.left && seat.restart_at.is_some_and(|t| now >= t) {
                seat.start(&c);
                chronicle.note(format!("start {}#{}", seat.name, seat.generation));
            }
        }
        let Some(s) = c.snapshot() else {
            std::thread::sleep(POLL);
            continue;
        };
        let all_done = s.runs.iter().all(|r| r.status == RunStatus::Done);
        let progress = progress(&s);

        if let Some(p) = &mut coordinator
            && !all_done
            && coordinator_kills.last().is_some_and(|at| progress >= *at)
            && coordinator_since.elapsed() >= Duration::from_secs(1)
        {
            coordinator_kills.pop();
            p.kill();
            let done = s.runs.iter().filter(|r| r.status == RunStatus::Done).count();
            chronicle.note(format!(
                "SIGKILL {} (progress {progress:.2}: {done}/{} runs done, {} checkpoints, {} scores)",
                p.name,
                s.runs.len(),
                s.checkpoints.len(),
                s.metrics.len()
            ));
            coordinator = None;
            coordinator_restart_at = Some(now + Duration::from_secs_f64(rng.range_f64(0.3, 2.0)));
        }

        if now >= next_kill && !all_done {
            let busy: Vec<(usize, Held)> = seats
                .iter()
                .enumerate()
                .filter_map(|(i, seat)| {
                    let held = last_work(&seat.proc.as_ref()?.log())?;
                    (running(&s, held)? < KILLS_PER_WORK).then_some((i, held))
                })
                .collect();
            if busy.is_empty() {
                next_kill = now + gap.mul_f64(rng.range_f64(0.05, 0.3));
            } else {
                let (i, held) = busy[rng.below(busy.len() as u64) as usize];
                let seat = &mut seats[i];
                let mut p = seat.proc.take().expect("a busy seat has a process");
                p.kill();
                kills += 1;
                *kills_by_role.entry(seat.role).or_default() += 1;
                let failures = running(&s, held).unwrap_or(0);
                chronicle.note(format!(
                    "SIGKILL {} ({}; {failures} counted failure(s) before)",
                    p.name,
                    held.describe()
                ));
                seat.restart_at = Some(now + Duration::from_secs_f64(rng.range_f64(0.0, 0.8)));
                let behind = (kills as f64) < (MIN_KILLS + 6) as f64 * progress;
                let pace = if behind { 0.35 } else { 1.0 };
                next_kill = now + gap.mul_f64(pace * rng.range_f64(0.3, 1.7));
            }
        }
        std::thread::sleep(POLL);
    }
    let soak = start.elapsed();
    for seat in &mut seats {
        if let Some(p) = &mut seat.proc {
            p.kill();
        }
    }
    println!(
        "chaos soak: {kills} peer kills ({kills_by_role:?}), {restarts} coordinator restarts, \
         {soak:.1?} (reference {:.1?})",
        reference.wall
    );
    chronicle.note(format!("soak over after {soak:.1?}"));
    println!("seed {seed}; timeline:\n{}", chronicle.lines.join("\n"));

    assert!(kills >= MIN_KILLS, "only {kills} peer kills landed before the sweep finished");
    assert!(restarts >= MIN_RESTARTS, "only {restarts} coordinator restarts");
    check_soak(&c, &reference);
}

/// Everything done exactly once, metrics bitwise as uninterrupted, the store sound, and only
/// the checkpoints retention keeps (each trained run's final one) left in the artifact store.
fn check_soak(c: &Cluster, reference: &Reference) {
    let s = c.snapshot().expect("the store is readable");
    assert_eq!(s.runs.len(), 6, "the chaos sweep has 6 runs");
    for r in &s.runs {
        assert_eq!(r.status, RunStatus::Done, "run {} is {:?}", r.id, r.status);
        for target in std::iter::once(None).chain((0..TARGETS.len() as u32).map(Some)) {
            let finished = s
                .attempts
                .iter()
                .filter(|a| a.run == r.id && a.target_index == target)
                .filter(|a| a.outcome == Some(AttemptOutcome::Finished))
                .count();
            assert_eq!(finished, 1, "run {} work {target:?} finished {finished} times", r.id);
        }
    }
    let keys: BTreeSet<(Id, u32)> = s.metrics.iter().map(|m| (m.run, m.target_index)).collect();
    assert_eq!(keys.len(), s.metrics.len(), "a run×target scored twice");
    assert_eq!(s.metrics.len(), 6 * TARGETS.len(), "one score per run×target");
    assert_eq!(metrics(&s), reference.metrics, "metrics differ from the uninterrupted sweep");
    let problems = Store::open(&c.run_dir())
        .expect("the store opens")
        .integrity_check()
        .expect("the check runs");
    assert!(problems.is_empty(), "integrity: {problems:?}");

    // Reopening clears uploads cut off by kills, as every coordinator start does.
    let store = ArtifactStore::open(&c.run_dir(), StoreConfig::default()).expect("artifacts open");
    let kept: BTreeSet<Sha256> =
        store.list().expect("artifacts list").into_iter().map(|(h, _)| h).collect();
    let finals: BTreeSet<Sha256> =
        s.runs.iter().filter_map(|r| r.final_checkpoint.map(|k| k.hash)).collect();
    let recorded: BTreeSet<Sha256> = s.checkpoints.iter().map(|k| k.checkpoint.hash).collect();
    let orphans: Vec<String> = kept
        .difference(&finals)
        .map(|h| format!("{} (recorded in the store: {})", h.hex(), recorded.contains(h)))
        .collect();
    assert!(orphans.is_empty(), "checkpoints kept beyond retention: {orphans:?}");
    assert_eq!(kept, finals, "a run's final checkpoint is missing from the artifact store");
    let staged = std::fs::read_dir(store.dir().join("staging")).expect("staging lists").count();
    assert_eq!(staged, 0, "staging files survived a reopen");
}
