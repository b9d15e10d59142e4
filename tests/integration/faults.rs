//! Faults survived, with real processes and sockets on loopback: the coordinator and its peers
//! are separate `sweep` processes; trainers are killed with SIGKILL or frozen with SIGSTOP, the
//! coordinator is killed and started again. After each, every run must be done exactly once
//! and its metrics must equal an uninterrupted run's (resume is bit-identical).

use coordinator::scheduler::{AttemptOutcome, RunStatus};
use integration::wait_until;
use protocol::Id;

use crate::cluster::{
    Cluster, LIMIT, SERIAL, check_finished, reference, run_with_checkpoint, training_attempts,
};

const SWEEP: &str = "tests/sweeps/faults.yaml";

fn cluster() -> Cluster {
    let r = reference(SWEEP);
    assert_eq!(r.metrics.len(), 4, "2 runs × 2 targets");
    Cluster::new(SWEEP, "faults")
}

#[test]
fn two_trainers_and_an_evaluator_run_the_sweep() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let c = cluster();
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
    let c = cluster();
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
    let c = cluster();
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
    let c = cluster();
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

/// Steps longer than the lease (here the paper's MinkUNet34 at full width on the debug build,
/// several seconds a step, against a 3 s lease: short enough to expire between steps, long enough
/// for a coordinator starved by a loaded CI box) keep their attempt: the peers' heartbeat renews
/// the lease while the work thread runs. A single fencing would show as a second attempt.
#[test]
fn steps_longer_than_the_lease_keep_their_attempt_alive() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("long.yaml"),
        "name: long\nprofile: smoke\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\n\
         base: {method: dglss, noise.ratio: 0.1, steps: 2, checkpoint_every: 10, \
         model.arch: minkunet34, model.width: 1.0, data.eval_scans: 1}\n",
    )
    .unwrap();
    let lease_ms = 3_000u64;
    let out = std::process::Command::new(integration::sweep_binary())
        .args(["run", "long.yaml", "--run-dir", "run", "--max-failures", "1"])
        .args(["--lease-ms", &lease_ms.to_string()])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let store = coordinator::store::Store::open(&dir.path().join("run")).unwrap();
    let s = store.load().unwrap();
    assert_eq!(s.runs[0].status, RunStatus::Done);
    let training: Vec<_> = s.attempts.iter().filter(|a| a.target_index.is_none()).collect();
    assert_eq!(training.len(), 1, "one training attempt, never fenced: {training:?}");
    assert_eq!(training[0].outcome, Some(AttemptOutcome::Finished));
    // The steps did take longer than the lease: from the assignment to "trained", the two took
    // more than two leases (the coordinator's clock, from its event log).
    let events = store.events(1_000).unwrap();
    let at = |kind: &str, text: &str| {
        events.iter().find(|e| e.kind == kind && e.text.contains(text)).map(|e| e.at_ms)
    };
    let assigned = at("assign", "run 0 ").expect("the training assignment");
    let trained = at("trained", "2 steps").expect("the run was trained");
    let took = trained - assigned;
    assert!(
        took > 2 * lease_ms,
        "training took {took} ms, not longer than 2 leases of {lease_ms} ms"
    );
}
