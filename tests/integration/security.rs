//! The cluster setup of `cluster/README.md`, with real processes and sessions on loopback: the
//! coordinator is a `sweep run` process with `cluster/coordinator.json5` (a router that requires
//! user/password and enforces access control per role); peers are `sweep peer` processes or
//! sessions of this test logging in with the shipped identities or with bad ones.
//!
//! - Without the right credentials a peer opens no session: it takes no work, publishes nothing
//!   and fetches no checkpoint, while the same actions with the right ones succeed.
//! - An authenticated identity of one role cannot use the other role's keys: its requests never
//!   arrive, and what it sends on its own keys about the other role's work is refused.
//! - Two sweeps in two namespaces on one Zenoh network finish with only their own runs.
//! - Hostile names and strings from a peer are refused and touch nothing outside the run dir.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use coordinator::scheduler::{RunStatus, Snapshot};
use coordinator::store::Store;
use integration::{free_endpoint, sweep_binary, wait_until, workspace_path};
use protocol::transfer::{self, TransferOptions};
use protocol::*;

/// These tests start several processes each; one at a time keeps them within their waits.
static SERIAL: Mutex<()> = Mutex::new(());

const SWEEP: &str = "tests/sweeps/faults.yaml";
const LIMIT: Duration = Duration::from_secs(240);
/// How long a request that access control drops is waited for.
const DENIED: Duration = Duration::from_secs(2);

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
            .current_dir(workspace_path!(""))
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

    fn wait(&mut self, limit: Duration) -> ExitStatus {
        let status = wait_until(limit, || self.child.try_wait().unwrap());
        status.unwrap_or_else(|| {
            panic!("{} did not exit within {limit:?}; its log:\n{}", self.name, self.log())
        })
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A file of the cluster setup: the shipped one, except that its `REPLACE-ME` placeholder
/// passwords are test ones (a coordinator refuses to serve with the shipped credentials), in a
/// copy made once per test process.
fn cluster(file: &str) -> String {
    static COPY: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    let dir = COPY.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let credentials = dir.path().join("credentials.txt");
        for entry in std::fs::read_dir(workspace_path!("cluster")).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_str().unwrap().to_string();
            if !(name.ends_with(".json5") || name.ends_with(".txt")) {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap().replace("REPLACE-ME-", "test-only-");
            let text = text.replace("\"cluster/credentials.txt\"", &format!("{credentials:?}"));
            std::fs::write(dir.path().join(name), text).unwrap();
        }
        dir
    });
    dir.path().join(file).display().to_string()
}

/// A client config that logs in as `user` (or not at all).
fn login(dir: &Path, name: &str, user: Option<(&str, &str)>) -> PathBuf {
    let auth = match user {
        Some((u, p)) => {
            format!("transport: {{ auth: {{ usrpwd: {{ user: {u:?}, password: {p:?} }} }} }},")
        }
        None => String::new(),
    };
    let path = dir.join(format!("{name}.json5"));
    let text =
        format!("{{ mode: \"client\", scouting: {{ multicast: {{ enabled: false }} }}, {auth} }}");
    std::fs::write(&path, text).unwrap();
    path
}

/// The password of `user` in the shipped credentials file.
fn password(user: &str) -> String {
    let text = std::fs::read_to_string(cluster("credentials.txt")).unwrap();
    text.lines()
        .find_map(|l| l.trim().strip_prefix(user)?.strip_prefix(':').map(str::to_string))
        .unwrap_or_else(|| panic!("{user} is not in cluster/credentials.txt"))
}

/// A session of this test as a client of `endpoint` with the shipped config of `identity`.
async fn session_as(identity: &str, endpoint: &str) -> Result<Bus, BusError> {
    session(workspace_path!(&cluster(&format!("{identity}.json5"))), endpoint).await
}

async fn session(file: PathBuf, endpoint: &str) -> Result<Bus, BusError> {
    Bus::open(&BusConfig {
        connect: vec![endpoint.to_string()],
        config_file: Some(file),
        ..BusConfig::default()
    })
    .await
}

/// The coordinator of the cluster setup: `sweep run --zenoh-config cluster/coordinator.json5`.
fn secured_coordinator(dir: &Path, endpoint: &str, namespace: &str, lease_ms: u64) -> Proc {
    let run_dir = dir.join("run");
    let lease = lease_ms.to_string();
    let config = cluster("coordinator.json5");
    Proc::spawn(
        "coordinator",
        dir,
        &[
            "run",
            SWEEP,
            "--run-dir",
            run_dir.to_str().unwrap(),
            "--no-local-peers",
            "--zenoh-config",
            &config,
            "--listen",
            endpoint,
            "--namespace",
            namespace,
            "--lease-ms",
            &lease,
            "--link-lease-ms",
            "1000",
        ],
    )
}

fn peer(dir: &Path, name: &str, role: &str, config: &str, endpoint: &str, ns: &str) -> Proc {
    Proc::spawn(
        name,
        dir,
        &[
            "peer",
            "--role",
            role,
            "--zenoh-config",
            config,
            "--connect",
            endpoint,
            "--namespace",
            ns,
            "--link-lease-ms",
            "1000",
        ],
    )
}

/// The store as it is now (WAL readers see the last commit).
fn snapshot(run_dir: &Path) -> Option<Snapshot> {
    if !run_dir.join("sweep.db").is_file() {
        return None;
    }
    Store::open(run_dir).and_then(|s| s.load()).ok()
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

/// Asks `key` until a reply comes (routes take a moment to form); panics after 30 s.
async fn ask(bus: &Bus, key: &str, message: &Message) -> Result<Message, BusError> {
    for _ in 0..60 {
        match bus.query(key, message, Duration::from_millis(500)).await {
            Err(BusError::NoReply { .. }) => tokio::time::sleep(Duration::from_millis(100)).await,
            other => return other,
        }
    }
    panic!("nobody answered on {key}");
}

/// Whether a request on `key` goes unanswered for [`DENIED`] (access control dropped it).
async fn dropped(bus: &Bus, key: &str, message: &Message) -> bool {
    matches!(bus.query(key, message, DENIED).await, Err(BusError::NoReply { .. }))
}

fn refused(reply: Result<Message, BusError>, needle: &str) {
    match reply {
        Err(BusError::Refused { reason, .. }) => {
            assert!(reason.contains(needle), "refused, but for {reason:?}, not {needle:?}")
        }
        other => panic!("expected a refusal mentioning {needle:?}, got {other:?}"),
    }
}

fn hello(peer: Id, role: Role) -> Message {
    Message::Hello(PeerHello {
        peer,
        role,
        device: Device::Cpu,
        cores: 1,
        slots: 1,
        datasets: Vec::new(),
        software: "security-test".into(),
    })
}

fn quick() -> TransferOptions {
    TransferOptions {
        timeout: Duration::from_secs(2),
        retries: 1,
        restarts: 0,
        backoff: Duration::from_millis(10),
        ..TransferOptions::default()
    }
}

#[test]
fn only_peers_with_the_right_credentials_take_work_publish_or_fetch() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (d, run_dir) = (dir.path(), dir.path().join("run"));
    let endpoint = free_endpoint().unwrap();
    let ns = "sec-auth";
    let mut coordinator = secured_coordinator(d, &endpoint, ns, 60_000);
    let rt = runtime();
    // The router is up once an identity it knows can log in.
    let probe = rt.block_on(async {
        for _ in 0..200 {
            if let Ok(bus) = session_as("evaluator-01", &endpoint).await {
                return bus;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!("the coordinator never admitted evaluator-01:\n{}", coordinator.log());
    });

    // Trainers with a wrong password, an unknown user or no credentials cannot even open
    // their session: they exit naming the failure, having taken no work.
    let wrong = login(d, "wrong", Some(("trainer-01", "not-the-password")));
    let unknown = login(d, "unknown", Some(("intruder", &password("trainer-01"))));
    let anonymous = login(d, "anonymous", None);
    for (name, config) in [("wrong", &wrong), ("unknown", &unknown), ("anonymous", &anonymous)] {
        let mut p = peer(d, name, "trainer", config.to_str().unwrap(), &endpoint, ns);
        assert!(!p.wait(Duration::from_secs(60)).success(), "{name}: {}", p.log());
        let log = p.log();
        assert!(log.contains("cannot open Zenoh session"), "{name}: {log}");
        assert!(!log.contains("peer joined"), "{name}: {log}");
    }
    let s = snapshot(&run_dir).expect("the store exists");
    assert!(s.attempts.is_empty(), "work was handed out: {:?}", s.attempts);
    assert!(s.runs.iter().all(|r| r.status == RunStatus::Pending));

    // The same trainer with the shipped credentials trains both runs (no evaluator yet, so
    // they stay trained with their final checkpoints).
    let _trainer = peer(d, "trainer-01", "trainer", &cluster("trainer-01.json5"), &endpoint, ns);
    let s = wait_until(LIMIT, || {
        let s = snapshot(&run_dir)?;
        s.runs.iter().all(|r| r.status == RunStatus::Trained).then_some(s)
    })
    .unwrap_or_else(|| panic!("the trainer did not train both runs:\n{}", coordinator.log()));
    let final_checkpoint = s.runs[0].final_checkpoint.expect("a trained run has its checkpoint");

    // Fetching that checkpoint: impossible without credentials, done with them.
    let keys = Keys::new(ns).unwrap();
    rt.block_on(async {
        let anonymous = session(anonymous.clone(), &endpoint).await;
        assert!(matches!(anonymous, Err(BusError::Open { .. })), "an anonymous session opened");
        // A peer-mode session without credentials opens alone, but nothing reaches the store.
        let lonely =
            Bus::open(&BusConfig { connect: vec![endpoint.clone()], ..BusConfig::default() })
                .await
                .unwrap();
        let err = transfer::fetch(&lonely, &keys, &final_checkpoint, &quick()).await.unwrap_err();
        assert!(matches!(err, transfer::TransferError::GaveUp { .. }), "{err}");
        // Nor do its reports: a forged RunFinished for the trained run goes unanswered.
        let a = s.attempts.iter().find(|a| a.target_index.is_none()).unwrap().attempt;
        let forged = Message::RunFinished(RunFinished {
            attempt: a,
            checkpoint: final_checkpoint,
            best: None,
            validation: Vec::new(),
        });
        assert!(dropped(&lonely, &keys.report_for(Role::Trainer), &forged).await);
        let bytes = transfer::fetch(&probe, &keys, &final_checkpoint, &TransferOptions::default())
            .await
            .expect("an evaluator fetches the checkpoint");
        assert_eq!(transfer::digest(&bytes), final_checkpoint.hash);
    });

    let _evaluator =
        peer(d, "evaluator-01", "evaluator", &cluster("evaluator-01.json5"), &endpoint, ns);
    assert!(coordinator.wait(LIMIT).success(), "coordinator:\n{}", coordinator.log());
    let s = snapshot(&run_dir).unwrap();
    assert!(s.runs.iter().all(|r| r.status == RunStatus::Done), "{:?}", s.runs);
    assert_eq!(s.metrics.len(), 4, "2 runs × 2 targets scored");
    let trainers: BTreeSet<Id> =
        s.attempts.iter().filter(|a| a.target_index.is_none()).map(|a| a.peer).collect();
    assert_eq!(trainers.len(), 1, "only the authenticated trainer trained");
}

#[test]
fn access_control_keeps_each_role_to_its_own_keys() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (d, run_dir) = (dir.path(), dir.path().join("run"));
    let endpoint = free_endpoint().unwrap();
    let ns = "sec-acl";
    let coordinator = secured_coordinator(d, &endpoint, ns, 120_000);
    let keys = Keys::new(ns).unwrap();
    let store = || snapshot(&run_dir).expect("the store is readable");
    runtime().block_on(async {
        let connect = |identity: &'static str| {
            let endpoint = endpoint.clone();
            async move {
                let mut last = None;
                for _ in 0..200 {
                    match session_as(identity, &endpoint).await {
                        Ok(bus) => return bus,
                        Err(e) => last = Some(e),
                    }
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                panic!("{identity} could not log in: {last:?}");
            }
        };
        let trainer = connect("trainer-02").await;
        let evaluator = connect("evaluator-01").await;
        let (t_peer, e_peer) = (Id::random(), Id::random());
        let train_ask = Message::WorkRequest(WorkRequest { peer: e_peer, role: Role::Trainer });

        // An evaluator identity that says hello as a trainer still cannot claim training work:
        // the trainer work key drops its request, and its own key refuses a trainer's request.
        let welcome = ask(&evaluator, &keys.hello(), &hello(e_peer, Role::Trainer)).await;
        assert!(matches!(welcome, Ok(Message::Welcome(_))), "{welcome:?}");
        assert!(dropped(&evaluator, &keys.work_for(Role::Trainer), &train_ask).await);
        let reply = evaluator.query(&keys.work_for(Role::Evaluator), &train_ask, DENIED).await;
        refused(reply, "ask on your role's key");
        assert!(store().attempts.is_empty(), "an evaluator identity got training work");

        // A trainer identity gets it.
        let welcome = ask(&trainer, &keys.hello(), &hello(t_peer, Role::Trainer)).await;
        assert!(matches!(welcome, Ok(Message::Welcome(_))), "{welcome:?}");
        let ask_t = Message::WorkRequest(WorkRequest { peer: t_peer, role: Role::Trainer });
        let work = ask(&trainer, &keys.work_for(Role::Trainer), &ask_t).await;
        let Ok(Message::Work(Work::Train(assignment))) = work else {
            panic!("expected an assignment, got {work:?}")
        };
        let attempt = assignment.attempt;
        let s = store();
        assert_eq!(s.attempts.len(), 1);
        assert_eq!((s.attempts[0].attempt, s.attempts[0].peer), (attempt, t_peer));

        // The evaluator identity cannot upload checkpoint chunks or finish the run.
        let bytes = b"checkpoint bytes the coordinator only stores".to_vec();
        let err = transfer::upload(&evaluator, &keys, attempt, 3, &bytes, &quick()).await;
        assert!(matches!(err, Err(transfer::TransferError::GaveUp { .. })), "{err:?}");
        let checkpoint =
            transfer::Chunker::new(&bytes, 3, transfer::DEFAULT_CHUNK_BYTES).unwrap().checkpoint();
        let finished = Message::RunFinished(RunFinished {
            attempt,
            checkpoint,
            best: None,
            validation: Vec::new(),
        });
        assert!(dropped(&evaluator, &keys.report_for(Role::Trainer), &finished).await);
        let reply = evaluator.query(&keys.report_for(Role::Evaluator), &finished, DENIED).await;
        refused(reply, "RunFinished is not a evaluator's report");
        let s = store();
        assert!(s.checkpoints.is_empty(), "an evaluator's upload was stored");
        assert!(s.runs.iter().all(|r| r.status != RunStatus::Trained));
        assert!(s.attempts[0].outcome.is_none(), "the training attempt is untouched");

        // The trainer identity does both.
        let stored = transfer::upload(&trainer, &keys, attempt, 3, &bytes, &quick()).await;
        assert_eq!(stored.unwrap(), checkpoint);
        let reply = ask(&trainer, &keys.report_for(Role::Trainer), &finished).await;
        assert_eq!(reply.unwrap(), Message::Ack);
        let run = attempt.work;
        let trained = |s: &Snapshot| s.runs.iter().find(|r| r.id == run).map(|r| r.status);
        assert_eq!(trained(&store()), Some(RunStatus::Trained));

        // Evaluation: the evaluator identity takes the task; the trainer identity cannot score it.
        let ask_e = Message::WorkRequest(WorkRequest { peer: e_peer, role: Role::Evaluator });
        let welcome = ask(&evaluator, &keys.hello(), &hello(e_peer, Role::Evaluator)).await;
        assert!(matches!(welcome, Ok(Message::Welcome(_))), "{welcome:?}");
        let work = ask(&evaluator, &keys.work_for(Role::Evaluator), &ask_e).await;
        let Ok(Message::Work(Work::Evaluate(task))) = work else {
            panic!("expected an evaluation task, got {work:?}")
        };
        assert!(dropped(&trainer, &keys.work_for(Role::Evaluator), &ask_e).await);
        let result = Message::EvalResult(EvalResult {
            attempt: task.attempt,
            run: task.run,
            target_index: task.target_index,
            checkpoint_kind: task.checkpoint_kind,
            confusion: ConfusionMatrix { classes: 2, counts: vec![5, 1, 0, 7] },
            scans: 1,
        });
        assert!(dropped(&trainer, &keys.report_for(Role::Evaluator), &result).await);
        let reply = trainer.query(&keys.report_for(Role::Trainer), &result, DENIED).await;
        refused(reply, "EvalResult is not a trainer's report");
        // Nor fail it: a trainer's RunFailed must name a run.
        let fail = Message::RunFailed(RunFailed {
            attempt: task.attempt,
            failure: Failure { kind: FailureKind::Data, text: "forged".into() },
        });
        let reply = trainer.query(&keys.report_for(Role::Trainer), &fail, DENIED).await;
        refused(reply, "which is not a run");
        assert!(store().metrics.is_empty(), "a trainer identity scored a run");

        let reply = ask(&evaluator, &keys.report_for(Role::Evaluator), &result).await;
        assert_eq!(reply.unwrap(), Message::Ack);
        let s = store();
        assert_eq!(s.metrics.len(), 1);
        assert_eq!(s.metrics[0].confusion.counts, [5, 1, 0, 7]);
        assert_eq!((s.metrics[0].run, s.metrics[0].target_index), (run, task.target_index));
    });
    drop(coordinator);
}

#[test]
fn hostile_names_from_a_peer_are_refused_and_nothing_outside_the_run_dir_is_touched() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (d, run_dir) = (dir.path(), dir.path().join("run"));
    let endpoint = free_endpoint().unwrap();
    let ns = "sec-paths";
    // A file beside the run dir that a path escaping it would reach first.
    std::fs::write(d.join("sweep.db"), b"not the store").unwrap();
    let before = listing(d);
    let coordinator = secured_coordinator(d, &endpoint, ns, 120_000);
    let keys = Keys::new(ns).unwrap();
    runtime().block_on(async {
        let trainer = {
            let mut bus = None;
            for _ in 0..200 {
                if let Ok(b) = session_as("trainer-01", &endpoint).await {
                    bus = Some(b);
                    break;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            bus.expect("trainer-01 logs in")
        };
        let peer = Id::random();
        // Software strings with terminal escapes, NUL or no end are refused by name.
        for software in ["sweep\u{1b}]0;owned\u{7}", "a\0b", &"v".repeat(10_000)] {
            let Message::Hello(mut h) = hello(peer, Role::Trainer) else { unreachable!() };
            h.software = software.to_string();
            let reply = ask(&trainer, &keys.hello(), &Message::Hello(h)).await;
            refused(reply, "hello: software must be");
        }
        assert!(matches!(
            ask(&trainer, &keys.hello(), &hello(peer, Role::Trainer)).await,
            Ok(Message::Welcome(_))
        ));
        let ask_t = Message::WorkRequest(WorkRequest { peer, role: Role::Trainer });
        let Ok(Message::Work(Work::Train(a))) =
            ask(&trainer, &keys.work_for(Role::Trainer), &ask_t).await
        else {
            panic!("no assignment")
        };
        // Loss names that would be paths, with NUL, or very long, are refused.
        for name in ["../../escape", "/etc/passwd", "nul\0", &"n".repeat(4096)] {
            let p = Progress {
                attempt: a.attempt,
                done: 1,
                total: 2,
                losses: vec![LossTerm { name: name.to_string(), value: 1.0 }],
                lr: 0.1,
                scans_per_s: 1.0,
            };
            let reply = ask(&trainer, &keys.report_for(Role::Trainer), &Message::Progress(p)).await;
            refused(reply, "loss term name");
        }
        // Checkpoint names are SHA-256 values, never wire text: fetch keys that try to be
        // paths are refused, and no hash names a file outside the store.
        let fetch = Message::ChunkFetch(ChunkFetch { hash: Sha256([0; 32]), index: 0 });
        for tail in ["..", "..%2f..%2fsweep.db", "sweep.db", &"f".repeat(64 * 8)] {
            let key = format!("{}/ckpt/fetch/{tail}", keys.root());
            let reply = ask(&trainer, &key, &fetch).await;
            assert!(matches!(reply, Err(BusError::Refused { .. })), "{key}: {reply:?}");
        }
        let sneaky = Message::ChunkFetch(ChunkFetch { hash: Sha256([0; 32]), index: u32::MAX });
        let reply = ask(&trainer, &keys.checkpoint_fetch(&Sha256([0; 32])), &sneaky).await;
        assert!(matches!(reply, Err(BusError::Refused { .. })), "{reply:?}");
    });
    drop(coordinator);
    // Only the run dir and the process logs changed; the run dir holds the store's files only.
    let mut after = listing(d);
    after.retain(|p| !p.starts_with("run") && !p.ends_with(".log"));
    assert_eq!(after, before, "files appeared outside the run dir");
    assert_eq!(std::fs::read(d.join("sweep.db")).unwrap(), b"not the store");
    let run: BTreeSet<String> = listing(&run_dir);
    for p in &run {
        let ok = p.starts_with("sweep.") || p == "artifacts" || p == "artifacts/staging";
        assert!(ok, "unexpected file in the run dir: {p}");
    }
}

/// Every path under `root`, relative, as text.
fn listing(root: &Path) -> BTreeSet<String> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeSet<String>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            out.insert(path.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            if path.is_dir() {
                walk(root, &path, out);
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn two_sweeps_on_one_network_in_two_namespaces_finish_with_only_their_own_runs() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = std::fs::read_to_string(workspace_path!(SWEEP)).unwrap();
    // Two sweeps that differ in their seed, so their run ids differ too.
    let a_file = d.join("iso-a.yaml");
    let b_file = d.join("iso-b.yaml");
    std::fs::write(
        &a_file,
        base.replace("name: faults", "name: iso-a").replace("seeds: [0, 1]", "seeds: [0]"),
    )
    .unwrap();
    std::fs::write(
        &b_file,
        base.replace("name: faults", "name: iso-b").replace("seeds: [0, 1]", "seeds: [1]"),
    )
    .unwrap();
    let (ea, eb) = (free_endpoint().unwrap(), free_endpoint().unwrap());
    // B's session joins A's: one Zenoh network. Each starts its own local peers.
    let join = d.join("join-a.json5");
    std::fs::write(&join, format!("{{ connect: {{ endpoints: [{ea:?}] }} }}")).unwrap();
    let (a_dir, b_dir) = (d.join("run-a"), d.join("run-b"));
    let mut a = Proc::spawn(
        "coordinator-a",
        d,
        &["run", a_file.to_str().unwrap(), "--run-dir", a_dir.to_str().unwrap(), "--listen", &ea],
    );
    let mut b = Proc::spawn(
        "coordinator-b",
        d,
        &[
            "run",
            b_file.to_str().unwrap(),
            "--run-dir",
            b_dir.to_str().unwrap(),
            "--listen",
            &eb,
            "--zenoh-config",
            join.to_str().unwrap(),
        ],
    );
    // The network is one: from either side, both coordinators answer, each in its namespace.
    runtime().block_on(async {
        for (near, far_ns) in [(&ea, "iso-b"), (&eb, "iso-a")] {
            let bus = Bus::open(&BusConfig { connect: vec![near.clone()], ..BusConfig::default() })
                .await
                .unwrap();
            let keys = Keys::new(far_ns).unwrap();
            let probe = Message::Hello(PeerHello {
                slots: 0, // refused: the probe never joins the sweep
                ..match hello(Id::random(), Role::Trainer) {
                    Message::Hello(h) => h,
                    _ => unreachable!(),
                }
            });
            let reply = ask(&bus, &keys.hello(), &probe).await;
            refused(reply, "offers 0 slots");
        }
    });
    assert!(a.wait(LIMIT).success(), "coordinator A:\n{}", a.log());
    assert!(b.wait(LIMIT).success(), "coordinator B:\n{}", b.log());
    let (sa, sb) = (snapshot(&a_dir).unwrap(), snapshot(&b_dir).unwrap());
    let ids = |s: &Snapshot| s.runs.iter().map(|r| r.id).collect::<BTreeSet<Id>>();
    let peers = |s: &Snapshot| s.attempts.iter().map(|a| a.peer).collect::<BTreeSet<Id>>();
    assert!(ids(&sa).is_disjoint(&ids(&sb)), "the sweeps share runs");
    for (name, s) in [("A", &sa), ("B", &sb)] {
        assert_eq!(s.runs.len(), 1, "{name}");
        assert!(s.runs.iter().all(|r| r.status == RunStatus::Done), "{name}: {:?}", s.runs);
        assert!(s.attempts.iter().all(|a| ids(s).contains(&a.run)), "{name}");
        assert_eq!(s.metrics.len(), 2, "{name}: one run × 2 targets");
        // One local trainer and one local evaluator did all of its work.
        assert_eq!(peers(s).len(), 2, "{name}: {:?}", s.attempts);
    }
    assert!(peers(&sa).is_disjoint(&peers(&sb)), "a peer worked for both sweeps");
}

/// `sweep run` serves work only to hosts that must log in: an endpoint other hosts can reach
/// without credentials is refused unless `--insecure`, and the shipped placeholder credentials
/// are refused always. Nothing is started either way.
#[test]
fn an_open_or_placeholder_secured_coordinator_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        Command::new(sweep_binary()).args(args).current_dir(workspace_path!("")).output().unwrap()
    };
    let text = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).into_owned();
    let run_dir = dir.path().join("run");
    let run_dir = run_dir.to_str().unwrap();
    let port = integration::free_port().unwrap();
    let open = format!("tcp/0.0.0.0:{port}");
    let base = ["run", "tests/sweeps/faults.yaml", "--run-dir", run_dir, "--no-local-peers"];

    let refused = run(&[&base[..], &["--listen", &open]].concat());
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused));
    assert!(
        text(&refused).contains(&format!(
            "{open} can be reached from other hosts and the Zenoh config requires no credentials"
        )),
        "{}",
        text(&refused)
    );
    let shipped = run(&[&base[..], &["--zenoh-config", "cluster/coordinator.json5"]].concat());
    assert_eq!(shipped.status.code(), Some(2), "{}", text(&shipped));
    assert!(
        text(&shipped).contains(
            "still holds the shipped REPLACE-ME placeholder credentials \
             (cluster/credentials.txt line 1 (user trainer-01); cluster/credentials.txt line 2"
        ),
        "{}",
        text(&shipped)
    );
    assert!(!dir.path().join("run").join("sweep.db").exists(), "nothing was started");

    // --insecure serves anyway (and says so); stopped once it serves.
    let log = dir.path().join("insecure.log");
    let out = File::create(&log).unwrap();
    let mut child = Command::new(sweep_binary())
        .args([&base[..], &["--listen", &open, "--insecure"]].concat())
        .current_dir(workspace_path!(""))
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap();
    let said = wait_until(Duration::from_secs(60), || {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        text.contains("serving").then_some(text)
    });
    let _ = child.kill();
    let _ = child.wait();
    let said = said.unwrap_or_else(|| std::fs::read_to_string(&log).unwrap_or_default());
    assert!(said.contains("--insecure: serving work without credentials"), "{said}");
}
