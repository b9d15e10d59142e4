//! Faults survived, with real processes and sockets on loopback: the coordinator and its peers
//! are separate `sweep` processes; trainers are killed with SIGKILL or frozen with SIGSTOP, the
//! coordinator is killed and started again. After each, every run must be done exactly once
//! and its metrics must equal an uninterrupted run's (resume is bit-identical).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use coordinator::scheduler::{AttemptOutcome, RunStatus, Snapshot};
use coordinator::store::Store;
use integration::{free_endpoint, sweep_binary, wait_until, workspace_path};
use protocol::Id;

/// These tests load both cores; one at a time keeps their timings honest.
static SERIAL: Mutex<()> = Mutex::new(());

const SWEEP: &str = "tests/sweeps/faults.yaml";
const LIMIT: Duration = Duration::from_secs(240);

/// A `sweep` process with its output in a log file; killed when dropped.
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(name: &str, dir: &Path, args: &[&str]) -> Proc {
        let log = dir.join(format!("{name}.log"));
        let out = File::create(&log).unwrap();
        let child = Command::new(sweep_binary())
            .args(args)
            .current_dir(workspace_path(""))
            .env("RUST_LOG", "info,zenoh=error")
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        Proc { name: name.to_string(), child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .args([format!("-{signal}"), self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{signal} {}", self.name);
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn wait(&mut self, limit: Duration) -> ExitStatus {
        let status = wait_until(limit, || self.child.try_wait().unwrap());
        status.unwrap_or_else(|| {
            panic!("{} did not exit within {limit:?}; its log:\n{}", self.name, self.log())
        })
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.signal_quietly();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Proc {
    /// A stopped process cannot die until it is continued.
    fn signal_quietly(&self) {
        let _ = Command::new("kill")
            .args(["-CONT", &self.child.id().to_string()])
            .stderr(Stdio::null())
            .status();
    }
}

struct Cluster {
    dir: tempfile::TempDir,
    endpoint: String,
}

impl Cluster {
    fn new() -> Cluster {
        Cluster { dir: tempfile::tempdir().unwrap(), endpoint: free_endpoint().unwrap() }
    }

    fn run_dir(&self) -> PathBuf {
        self.dir.path().join("run")
    }

    fn coordinator(&self, name: &str, lease_ms: u64) -> Proc {
        let run_dir = self.run_dir();
        let lease = lease_ms.to_string();
        Proc::spawn(
            name,
            self.dir.path(),
            &[
                "run",
                SWEEP,
                "--run-dir",
                run_dir.to_str().unwrap(),
                "--no-local-peers",
                "--listen",
                &self.endpoint,
                "--lease-ms",
                &lease,
                "--link-lease-ms",
                "1000",
            ],
        )
    }

    fn peer(&self, name: &str, role: &str) -> Proc {
        Proc::spawn(
            name,
            self.dir.path(),
            &[
                "peer",
                "--role",
                role,
                "--connect",
                &self.endpoint,
                "--namespace",
                "faults",
                "--link-lease-ms",
                "1000",
            ],
        )
    }

    /// The store as it is now (it may be mid-write: WAL readers see the last commit).
    fn snapshot(&self) -> Option<Snapshot> {
        if !self.run_dir().join("sweep.db").is_file() {
            return None;
        }
        Store::open(&self.run_dir()).and_then(|s| s.load()).ok()
    }
}

type Metrics = BTreeMap<(Id, u32), Vec<u64>>;

fn metrics(snapshot: &Snapshot) -> Metrics {
    snapshot.metrics.iter().map(|m| ((m.run, m.target_index), m.confusion.counts.clone())).collect()
}

/// The metrics of the sweep run once, uninterrupted, with embedded peers.
fn reference() -> &'static Metrics {
    static REFERENCE: OnceLock<Metrics> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let c = Cluster::new();
        let run_dir = c.run_dir();
        let mut p = Proc::spawn(
            "reference",
            c.dir.path(),
            &["run", SWEEP, "--run-dir", run_dir.to_str().unwrap()],
        );
        assert!(p.wait(LIMIT).success(), "reference sweep failed:\n{}", p.log());
        let s = c.snapshot().unwrap();
        assert!(s.runs.iter().all(|r| r.status == RunStatus::Done));
        let m = metrics(&s);
        assert_eq!(m.len(), 4, "2 runs × 2 targets");
        m
    })
}

/// Training attempts per run, with their outcomes, in attempt order.
fn training_attempts(s: &Snapshot, run: Id) -> Vec<(u32, Option<AttemptOutcome>)> {
    let mut a: Vec<_> = s
        .attempts
        .iter()
        .filter(|a| a.run == run && a.target_index.is_none())
        .map(|a| (a.attempt.number, a.outcome))
        .collect();
    a.sort_by_key(|(n, _)| *n);
    a
}

/// Every run done, each trained to completion exactly once, metrics as uninterrupted, store sound.
fn check_finished(c: &Cluster) -> Snapshot {
    let s = c.snapshot().expect("the store is readable");
    for r in &s.runs {
        assert_eq!(r.status, RunStatus::Done, "run {} is {:?}", r.id, r.status);
        let finished = training_attempts(&s, r.id)
            .iter()
            .filter(|(_, o)| *o == Some(AttemptOutcome::Finished))
            .count();
        assert_eq!(finished, 1, "run {} trained to the end {finished} times", r.id);
    }
    assert_eq!(&metrics(&s), reference(), "metrics differ from the uninterrupted sweep");
    let problems = Store::open(&c.run_dir()).unwrap().integrity_check().unwrap();
    assert!(problems.is_empty(), "integrity: {problems:?}");
    s
}

/// The run a training attempt holds once it has stored a checkpoint past step 0.
fn run_with_checkpoint(c: &Cluster) -> Id {
    wait_until(LIMIT, || {
        let s = c.snapshot()?;
        s.checkpoints
            .iter()
            .find(|k| {
                k.checkpoint.step >= 2
                    && s.runs.iter().any(|r| r.id == k.run && r.status == RunStatus::Training)
            })
            .map(|k| k.run)
    })
    .expect("a training attempt stored a checkpoint")
}

#[test]
fn two_trainers_and_an_evaluator_run_the_sweep() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    reference();
    let c = Cluster::new();
    let mut coordinator = c.coordinator("coordinator", 30_000);
    let _t1 = c.peer("trainer-1", "trainer");
    let _t2 = c.peer("trainer-2", "trainer");
    let _e = c.peer("evaluator", "evaluator");
    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    let s = check_finished(&c);
    // Both trainers took a run: the two runs were trained side by side.
    let peers: std::collections::BTreeSet<Id> =
        s.attempts.iter().filter(|a| a.target_index.is_none()).map(|a| a.peer).collect();
    assert_eq!(peers.len(), 2, "each trainer trained one run");
}

#[test]
fn a_killed_trainers_run_finishes_on_another_peer_from_its_last_checkpoint() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    reference();
    let c = Cluster::new();
    let mut coordinator = c.coordinator("coordinator", 30_000);
    let mut doomed = c.peer("trainer-killed", "trainer");
    let run = run_with_checkpoint(&c);
    doomed.kill();
    let survivor = c.peer("trainer-2", "trainer");
    let _e = c.peer("evaluator", "evaluator");
    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    let s = check_finished(&c);
    let attempts = training_attempts(&s, run);
    assert_eq!(attempts[0].1, Some(AttemptOutcome::Lost), "the killed attempt: {attempts:?}");
    assert!(
        survivor.log().contains("resume=Some("),
        "the survivor resumed from a checkpoint:\n{}",
        survivor.log()
    );
}

#[test]
fn a_restarted_coordinator_completes_the_sweep_without_rerunning_finished_runs() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    reference();
    let c = Cluster::new();
    let mut first = c.coordinator("coordinator-1", 30_000);
    let _t = c.peer("trainer", "trainer");
    let _e = c.peer("evaluator", "evaluator");
    let done_before = wait_until(LIMIT, || {
        let s = c.snapshot()?;
        let done: Vec<Id> =
            s.runs.iter().filter(|r| r.status == RunStatus::Done).map(|r| r.id).collect();
        (!done.is_empty() && done.len() < s.runs.len()).then_some((done, s))
    })
    .expect("one run finished while the other is not");
    first.kill();
    let mut second = c.coordinator("coordinator-2", 30_000);
    assert!(second.wait(LIMIT).success(), "restarted coordinator:\n{}", second.log());
    let s = check_finished(&c);
    for run in &done_before.0 {
        assert_eq!(
            training_attempts(&s, *run),
            training_attempts(&done_before.1, *run),
            "a run finished before the restart was not touched again"
        );
    }
}

#[test]
fn a_trainer_frozen_past_its_lease_is_fenced_and_its_late_messages_ignored() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    reference();
    let c = Cluster::new();
    let mut coordinator = c.coordinator("coordinator", 3_000);
    let frozen = c.peer("trainer-frozen", "trainer");
    let run = run_with_checkpoint(&c);
    frozen.signal("STOP");
    // Fenced: the attempt ends as lost (token gone with the link lease) or expired (lease).
    wait_until(LIMIT, || {
        let s = c.snapshot()?;
        training_attempts(&s, run).first().and_then(|(_, o)| *o)
    })
    .expect("the frozen attempt was fenced");
    let _t2 = c.peer("trainer-2", "trainer");
    let _e = c.peer("evaluator", "evaluator");
    // Let the second trainer take the run over, then wake the frozen one.
    wait_until(LIMIT, || {
        let s = c.snapshot()?;
        (training_attempts(&s, run).len() >= 2).then_some(())
    })
    .expect("another trainer took the run");
    frozen.signal("CONT");
    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    let s = check_finished(&c);
    let attempts = training_attempts(&s, run);
    assert!(
        matches!(attempts[0].1, Some(AttemptOutcome::Lost | AttemptOutcome::Expired)),
        "the frozen attempt: {attempts:?}"
    );
}
