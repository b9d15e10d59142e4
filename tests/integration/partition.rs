//! Network partitions, with real processes in network namespaces: every peer runs in a namespace
//! of its own (`ip netns`), joined to the root namespace, where the coordinator listens, by a veth
//! pair. Cutting a trainer's link for longer than the attempt lease must fence its attempt; the
//! run finishes on another peer from the last checkpoint, nothing the cut-off trainer sends late
//! counts, the metrics equal the uninterrupted sweep's, and once the link is back the trainer
//! rejoins and takes new work. An evaluator cut off mid-inference finishes its score while
//! unreachable; once its link is back the late score is delivered and refused, and the score
//! that counts is another evaluator's.
//!
//! Needs root and `ip` (iproute2); where namespaces cannot be made the test says why and passes.

use std::collections::BTreeSet;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use coordinator::scheduler::AttemptOutcome;
use integration::wait_until;
use protocol::{Attempt, Id};

use crate::cluster::{Cluster, LIMIT, SERIAL, check_finished, reference, run_with_checkpoint};

const SWEEP: &str = "tests/sweeps/partition.yaml";
/// The attempt lease: short, so a cut longer than it is quick to make, yet long enough that a
/// healthy attempt on this loaded box (only progress and checkpoints renew it) never expires.
const LEASE_MS: u64 = 8_000;

/// Runs `ip ARGS`; the error names the command and what `ip` said.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip {}`: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// One peer's namespace and the veth pair that joins it to the root namespace.
struct Netns {
    name: String,
    /// The root-namespace end of the veth pair: the link the test cuts.
    link: String,
    /// The root end's address, which the peer connects to.
    gateway: String,
}

/// Namespaces made for one test run, with names and /30 subnets unique to this process; all
/// removed when dropped, also when the test fails.
struct Namespaces(Vec<Netns>);

impl Namespaces {
    fn new(count: usize) -> Result<Namespaces, String> {
        let pid = std::process::id();
        let mut made = Namespaces(Vec::new());
        for n in 0..count {
            // 10.0.0.0/8 holds 2^22 /30 subnets: eight per process id below 2^19.
            let block = (((pid % (1 << 19)) * 8 + n as u32) * 4) | (10 << 24);
            let addr = |host: u32| std::net::Ipv4Addr::from(block + host).to_string();
            let ns = Netns {
                name: format!("sweep-{pid}-{n}"),
                link: format!("swr{pid}x{n}"),
                gateway: addr(1),
            };
            let inner = format!("swp{pid}x{n}");
            ip(&["netns", "add", &ns.name])?;
            let name = ns.name.clone();
            let (link, gateway) = (ns.link.clone(), ns.gateway.clone());
            made.0.push(ns);
            ip(&["link", "add", &link, "type", "veth", "peer", "name", &inner])?;
            ip(&["link", "set", &inner, "netns", &name])?;
            ip(&["addr", "add", &format!("{gateway}/30"), "dev", &link])?;
            ip(&["link", "set", &link, "up"])?;
            let peer_addr = format!("{}/30", addr(2));
            ip(&["-n", &name, "addr", "add", &peer_addr, "dev", &inner])?;
            ip(&["-n", &name, "link", "set", &inner, "up"])?;
            ip(&["-n", &name, "link", "set", "lo", "up"])?;
        }
        Ok(made)
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        for ns in &self.0 {
            // Deleting one end of a veth pair deletes both.
            let _ = ip(&["link", "del", &ns.link]);
            let _ = ip(&["netns", "del", &ns.name]);
        }
    }
}

/// Three namespaces and a cluster for `sweep` whose coordinator listens on every address (the
/// peers reach it through their gateways), or `None`, printing SKIPPED, where namespaces cannot
/// be made.
fn partitioned(sweep: &'static str, name: &'static str) -> Option<(Namespaces, Cluster)> {
    let namespaces = match Namespaces::new(3) {
        Ok(n) => n,
        Err(why) => {
            println!("SKIPPED: cannot make network namespaces (needs root and iproute2): {why}");
            return None;
        }
    };
    let mut c = Cluster::new(sweep, name);
    c.listen = format!("tcp/0.0.0.0:{}", port(&c));
    // Reachable from the namespaces without credentials: the test's own network.
    c.coordinator_args.push("--insecure".into());
    Some((namespaces, c))
}

/// The coordinator's port.
fn port(c: &Cluster) -> String {
    c.endpoint.rsplit(':').next().expect("tcp/ADDR:PORT").to_string()
}

/// The endpoint a peer in `ns` connects to.
fn endpoint_from(ns: &Netns, c: &Cluster) -> String {
    format!("tcp/{}:{}", ns.gateway, port(c))
}

#[test]
fn a_trainer_cut_off_past_its_lease_is_fenced_and_rejoins_for_new_work() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some((namespaces, c)) = partitioned(SWEEP, "partition") else { return };
    let [ns_a, ns_b, ns_e] = &namespaces.0[..] else { unreachable!("three namespaces") };
    let reference = reference(SWEEP);
    let start = Instant::now();
    let mut timeline = Vec::new();
    let mut note = |text: String| {
        println!("{:6.2}s  {text}", start.elapsed().as_secs_f64());
        timeline.push(text);
    };

    let mut coordinator = c.coordinator("coordinator", LEASE_MS);
    let a = c.peer_in("trainer-a", "trainer", Some(&ns_a.name), &endpoint_from(ns_a, &c));
    let _e = c.peer_in("evaluator", "evaluator", Some(&ns_e.name), &endpoint_from(ns_e, &c));
    let run = run_with_checkpoint(&c);
    let s = c.snapshot().expect("the store is readable");
    let first = s.attempts.iter().find(|x| x.run == run).expect("trainer-a's attempt").clone();
    let a_peer: Id = first.peer;
    let cut_attempt: Attempt = first.attempt;

    ip(&["link", "set", &ns_a.link, "down"]).expect("the link can be cut");
    let cut_at = Instant::now();
    note(format!(
        "cut {} while trainer-a trains {} (attempt {})",
        ns_a.link,
        run.short(),
        cut_attempt.number
    ));

    let (outcome, before) = wait_until(LIMIT, || {
        let s = c.snapshot()?;
        let o = s.attempts.iter().find(|x| x.attempt == cut_attempt)?.outcome?;
        let kept: BTreeSet<_> = s
            .checkpoints
            .iter()
            .filter(|k| k.attempt == cut_attempt)
            .map(|k| (k.checkpoint.step, k.checkpoint.hash))
            .collect();
        Some((o, kept))
    })
    .expect("the cut-off attempt was fenced");
    let fenced_at = Instant::now();
    note(format!(
        "attempt fenced as {outcome:?} with checkpoints at steps {:?}",
        before.iter().map(|k| k.0).collect::<Vec<_>>()
    ));
    assert!(
        matches!(outcome, AttemptOutcome::Lost | AttemptOutcome::Expired),
        "the cut-off attempt ended as {outcome:?}"
    );

    // Once the retry backoff (1 s) is over the run is the first pending one: trainer-b takes it.
    std::thread::sleep(Duration::from_millis(1_500).saturating_sub(fenced_at.elapsed()));
    let b = c.peer_in("trainer-b", "trainer", Some(&ns_b.name), &endpoint_from(ns_b, &c));
    let takeover = wait_until(LIMIT, || {
        let s = c.snapshot()?;
        s.attempts
            .iter()
            .find(|x| x.run == run && x.target_index.is_none() && x.peer != a_peer)
            .map(|x| x.attempt)
    })
    .expect("another trainer took the cut-off run");
    note(format!("trainer-b took {} as attempt {}", run.short(), takeover.number));

    // The cut lasts longer than the lease, then the link comes back.
    std::thread::sleep(Duration::from_millis(LEASE_MS + 1_000).saturating_sub(cut_at.elapsed()));
    ip(&["link", "set", &ns_a.link, "up"]).expect("the link can be restored");
    note(format!("restored {} after {:.1?}", ns_a.link, cut_at.elapsed()));

    let rejoined = wait_until(LIMIT, || {
        let s = c.snapshot()?;
        s.attempts.iter().find(|x| x.peer == a_peer && x.attempt != cut_attempt).cloned()
    })
    .unwrap_or_else(|| panic!("trainer-a never rejoined for new work; its log:\n{}", a.log()));
    note(format!(
        "trainer-a took new work: run {} {} attempt {}",
        rejoined.run.short(),
        rejoined.target_index.map_or("training".into(), |t| format!("target {t}")),
        rejoined.attempt.number
    ));

    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    note(format!("sweep over after {:.1?} (reference {:.1?})", start.elapsed(), reference.wall));
    let s = check_finished(&c);
    let finisher = s
        .attempts
        .iter()
        .find(|x| {
            x.run == run && x.target_index.is_none() && x.outcome == Some(AttemptOutcome::Finished)
        })
        .expect("the run was trained");
    assert_ne!(finisher.peer, a_peer, "the cut-off run finished on another peer");
    let after: BTreeSet<_> = s
        .checkpoints
        .iter()
        .filter(|k| k.attempt == cut_attempt)
        .map(|k| (k.checkpoint.step, k.checkpoint.hash))
        .collect();
    assert_eq!(after, before, "a checkpoint of the fenced attempt was accepted after the fence");
    // Its stale attempt ended on the trainer's side: an upload or a report refused or lost.
    let a_log = a.log();
    let gave_up = a_log.lines().find(|l| {
        l.contains("checkpoint upload failed; abandoning the attempt")
            || l.contains("report refused (attempt fenced)")
    });
    assert!(gave_up.is_some(), "trainer-a never gave its fenced attempt up:\n{a_log}");
    println!("trainer-a: {}", gave_up.unwrap_or_default());
    assert!(
        s.attempts.iter().any(|x| x.peer == a_peer
            && x.attempt != cut_attempt
            && x.outcome == Some(AttemptOutcome::Finished)),
        "trainer-a's new work was completed: {timeline:?}\ntrainer-b:\n{}",
        b.log()
    );
}

const EVAL_SWEEP: &str = "tests/sweeps/partition-eval.yaml";

#[test]
fn an_evaluator_cut_off_mid_evaluation_has_its_late_score_refused() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some((namespaces, c)) = partitioned(EVAL_SWEEP, "partition-eval") else { return };
    let [ns_t, ns_1, ns_2] = &namespaces.0[..] else { unreachable!("three namespaces") };
    let reference = reference(EVAL_SWEEP);
    let start = Instant::now();
    let note = |text: String| println!("{:6.2}s  {text}", start.elapsed().as_secs_f64());

    let mut coordinator = c.coordinator("coordinator", LEASE_MS);
    let _t = c.peer_in("trainer", "trainer", Some(&ns_t.name), &endpoint_from(ns_t, &c));
    let e1 = c.peer_in("evaluator-1", "evaluator", Some(&ns_1.name), &endpoint_from(ns_1, &c));
    wait_until(LIMIT, || e1.log().contains("evaluator::peer: evaluating").then_some(()))
        .expect("evaluator-1 started an evaluation");
    // Past the checkpoint's fetch, into the inference (16 scans: seconds).
    std::thread::sleep(Duration::from_millis(300));
    ip(&["link", "set", &ns_1.link, "down"]).expect("the link can be cut");
    let cut_at = Instant::now();
    let s = c.snapshot().expect("the store is readable");
    let cut = s
        .attempts
        .iter()
        .find(|x| x.target_index.is_some() && x.outcome.is_none())
        .expect("evaluator-1 holds an evaluation attempt")
        .clone();
    assert!(s.metrics.is_empty(), "the cut landed before the first score: {:?}", s.metrics);
    note(format!("cut {} while evaluator-1 evaluates {}", ns_1.link, cut.run.short()));

    let outcome = wait_until(LIMIT, || {
        c.snapshot()?.attempts.iter().find(|x| x.attempt == cut.attempt)?.outcome
    })
    .expect("the cut-off evaluation attempt was fenced");
    note(format!("attempt fenced as {outcome:?}"));
    assert!(
        matches!(outcome, AttemptOutcome::Lost | AttemptOutcome::Expired),
        "the cut-off attempt ended as {outcome:?}"
    );
    let e2 = c.peer_in("evaluator-2", "evaluator", Some(&ns_2.name), &endpoint_from(ns_2, &c));
    wait_until(LIMIT, || {
        let s = c.snapshot()?;
        s.attempts
            .iter()
            .any(|x| x.attempt.work == cut.attempt.work && x.peer != cut.peer)
            .then_some(())
    })
    .expect("evaluator-2 took the task over");
    std::thread::sleep(Duration::from_millis(LEASE_MS + 1_000).saturating_sub(cut_at.elapsed()));
    ip(&["link", "set", &ns_1.link, "up"]).expect("the link can be restored");
    note(format!("restored {} after {:.1?}", ns_1.link, cut_at.elapsed()));

    // What evaluator-1 computed while cut off arrives late and is turned down.
    let stale = format!("attempt {} of {} is fenced", cut.attempt.number, cut.attempt.work);
    let refused = wait_until(LIMIT, || {
        let log = e1.log();
        let line = log.lines().find(|l| l.contains("report refused") && l.contains(&stale));
        line.map(str::to_owned)
    })
    .unwrap_or_else(|| panic!("evaluator-1's late report was never refused:\n{}", e1.log()));
    note(format!("evaluator-1: {refused}"));
    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    note(format!("sweep over after {:.1?} (reference {:.1?})", start.elapsed(), reference.wall));
    let s = check_finished(&c);
    let scorer = s
        .attempts
        .iter()
        .find(|x| x.attempt.work == cut.attempt.work && x.outcome == Some(AttemptOutcome::Finished))
        .expect("the task was scored");
    // The score that counts is a later attempt's (evaluator-2's, or evaluator-1's after it
    // rejoined if evaluator-2's attempt was fenced in turn), never the cut-off one.
    assert!(
        scorer.attempt.number > cut.attempt.number,
        "the score came from attempt {} (the cut-off one is {}):\n{}",
        scorer.attempt.number,
        cut.attempt.number,
        e2.log()
    );
}
