//! Store tests on real files in a temporary folder: round trips, reopening, sweep checks, WAL
//! concurrency, atomic steps and the integrity check.

use std::path::Path;

use protocol::{
    Attempt, CheckpointKind, CheckpointRef, ConfusionMatrix, FailureKind, Id, Sha256,
    ValidationScore,
};
use rusqlite::Connection;

use super::*;
use crate::scheduler::{Action, AttemptOutcome, Level, Record, RunStatus, StoredMetric};
use spec::{self, Run};

/// A folder under the system's temp dir, named after `tag`, removed on drop: a `tempfile`
/// folder behind the `new(tag)` the scheduler and report tests call.
pub(crate) struct TempDir(tempfile::TempDir);

impl TempDir {
    pub(crate) fn new(tag: &str) -> TempDir {
        let prefix = format!("coordinator-{tag}-");
        TempDir(tempfile::Builder::new().prefix(&prefix).tempdir().expect("temp dir"))
    }

    pub(crate) fn path(&self) -> &Path {
        self.0.path()
    }
}

fn runs(seeds: u64) -> Vec<Run> {
    let text = format!(
        "name: s\nprofile: smoke\nsource: synthetic-kitti\n\
         targets: [synthetic-kitti, synthetic-poss]\nseeds: {seeds}\n"
    );
    spec::parse(&text).unwrap().runs().collect()
}

fn id(run: &Run) -> Id {
    Id::from(run.id)
}

fn hash(byte: u8) -> Sha256 {
    Sha256([byte; 32])
}

fn persist(records: Vec<Record>) -> Vec<Action> {
    records.into_iter().map(Action::Persist).collect()
}

fn started(work: Id, number: u32, run: Id, target: Option<u32>, at_ms: u64) -> Record {
    Record::AttemptStarted {
        attempt: Attempt { work, number },
        run,
        target_index: target,
        peer: Id([9; 16]),
        at_ms,
    }
}

fn ended(work: Id, number: u32, outcome: AttemptOutcome, at_ms: u64) -> Record {
    Record::AttemptEnded { attempt: Attempt { work, number }, outcome, text: "t".into(), at_ms }
}

fn state(run: Id, status: RunStatus) -> Record {
    Record::RunState { run, status, note: None }
}

fn metric(run: Id, target: u32) -> Record {
    scored(run, target, CheckpointKind::Final)
}

fn scored(run: Id, target: u32, checkpoint_kind: CheckpointKind) -> Record {
    Record::Metric(StoredMetric {
        run,
        target_index: target,
        checkpoint_kind,
        confusion: ConfusionMatrix { classes: 2, counts: vec![7, 1, 2, u64::from(target) + 9] },
        scans: 3,
    })
}

/// A run trained by attempt 2 (attempt 1 lost), validated after steps 10 and 20 with its best
/// network at step 10, its final checkpoint scored on both targets, its best on target 0.
fn done_run_records(run: Id) -> Vec<Record> {
    let ckpt = CheckpointRef { hash: hash(1), step: 20, size: 123 };
    let best = CheckpointRef { hash: hash(2), step: 10, size: 45 };
    let task = |t| crate::scheduler::eval_task_id(run, t, CheckpointKind::Final);
    let (t0, t1) = (task(0), task(1));
    let validation =
        vec![ValidationScore { step: 10, miou: 0.5 }, ValidationScore { step: 20, miou: 0.25 }];
    vec![
        started(run, 1, run, None, 10),
        state(run, RunStatus::Training),
        ended(run, 1, AttemptOutcome::Lost, 20),
        state(run, RunStatus::Pending),
        started(run, 2, run, None, 30),
        state(run, RunStatus::Training),
        Record::Checkpoint(StoredCheckpoint {
            run,
            attempt: Attempt { work: run, number: 2 },
            checkpoint: ckpt,
            path: "ckpt/a".into(),
        }),
        ended(run, 2, AttemptOutcome::Finished, 40),
        Record::Trained { run, checkpoint: ckpt, best: Some(best), validation },
        state(run, RunStatus::Trained),
        started(t0, 1, run, Some(0), 50),
        started(t1, 1, run, Some(1), 50),
        state(run, RunStatus::Evaluating),
        ended(t0, 1, AttemptOutcome::Finished, 60),
        metric(run, 0),
        ended(t1, 1, AttemptOutcome::Finished, 60),
        metric(run, 1),
        scored(run, 0, CheckpointKind::Best),
        state(run, RunStatus::Done),
    ]
}

#[test]
fn open_creates_the_file_in_wal_mode() {
    let dir = TempDir::new("store");
    let folder = dir.path().join("runs").join("s");
    let store = Store::open(&folder).unwrap();
    assert_eq!(store.path(), folder.join("sweep.db"));
    let mode: String = store.conn.query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
    assert_eq!(mode, "wal");
    // A second connection sees the mode too: WAL is a property of the file.
    let other = Connection::open(store.path()).unwrap();
    let mode: String = other.query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
    assert_eq!(mode, "wal");
    assert!(folder.join("sweep.db-wal").exists(), "the write-ahead log file exists");
}

#[test]
fn records_survive_reopening() {
    let dir = TempDir::new("store");
    let runs = runs(2);
    let (r0, r1) = (id(&runs[0]), id(&runs[1]));
    {
        let mut store = Store::open(dir.path()).unwrap();
        assert_eq!(store.register("s", &runs).unwrap(), Registered { added: 2, kept: 0 });
        store.apply(100, &persist(done_run_records(r0))).unwrap();
        let mut actions =
            persist(vec![started(r1, 1, r1, None, 70), state(r1, RunStatus::Training)]);
        actions.push(Action::Log { level: Level::Info, kind: "assign", text: "r1 #1".into() });
        actions.push(Action::SweepDone);
        store.apply(110, &actions).unwrap();
    }
    let store = Store::open(dir.path()).unwrap();
    let snapshot = store.load().unwrap();
    let ckpt = CheckpointRef { hash: hash(1), step: 20, size: 123 };
    assert_eq!(
        snapshot.runs,
        vec![
            StoredRun {
                id: r0,
                status: RunStatus::Done,
                final_checkpoint: Some(ckpt),
                best_checkpoint: Some(CheckpointRef { hash: hash(2), step: 10, size: 45 }),
            },
            StoredRun {
                id: r1,
                status: RunStatus::Training,
                final_checkpoint: None,
                best_checkpoint: None,
            },
        ]
    );
    let mut attempts: Vec<(Id, u32, Option<u32>, Option<AttemptOutcome>)> = snapshot
        .attempts
        .iter()
        .map(|a| (a.attempt.work, a.attempt.number, a.target_index, a.outcome))
        .collect();
    attempts.sort_by_key(|a| (a.0, a.1));
    let task = |t| crate::scheduler::eval_task_id(r0, t, CheckpointKind::Final);
    let (t0, t1) = (task(0), task(1));
    let mut expected = vec![
        (r0, 1, None, Some(AttemptOutcome::Lost)),
        (r0, 2, None, Some(AttemptOutcome::Finished)),
        (t0, 1, Some(0), Some(AttemptOutcome::Finished)),
        (t1, 1, Some(1), Some(AttemptOutcome::Finished)),
        (r1, 1, None, None),
    ];
    expected.sort_by_key(|a| (a.0, a.1));
    assert_eq!(attempts, expected);
    assert_eq!(snapshot.checkpoints.len(), 1);
    assert_eq!(snapshot.checkpoints[0].path, "ckpt/a");
    assert_eq!(snapshot.checkpoints[0].attempt, Attempt { work: r0, number: 2 });
    let scores: Vec<(u32, CheckpointKind, Vec<u64>)> = snapshot
        .metrics
        .iter()
        .map(|m| (m.target_index, m.checkpoint_kind, m.confusion.counts.clone()))
        .collect();
    assert_eq!(
        scores,
        vec![
            (0, CheckpointKind::Best, vec![7, 1, 2, 9]),
            (0, CheckpointKind::Final, vec![7, 1, 2, 9]),
            (1, CheckpointKind::Final, vec![7, 1, 2, 10])
        ]
    );
    let validation = store.validation().unwrap();
    assert_eq!(
        validation,
        vec![
            (r0, ValidationScore { step: 10, miou: 0.5 }),
            (r0, ValidationScore { step: 20, miou: 0.25 })
        ]
    );
    let events = store.events(10).unwrap();
    assert_eq!(events.len(), 1, "only log lines become events");
    assert_eq!(
        (events[0].at_ms, events[0].kind.as_str(), events[0].text.as_str()),
        (110, "assign", "r1 #1")
    );
    assert_eq!(store.integrity_check().unwrap(), Vec::<String>::new());
    // The spec is stored as its canonical JSON.
    let spec: String = store
        .conn
        .query_row("SELECT spec FROM runs WHERE id = ?1", [r0.to_string()], |r| r.get(0))
        .unwrap();
    assert_eq!(spec, serde_json::to_string(&runs[0].spec).unwrap());
}

#[test]
fn another_sweep_is_refused_and_changes_nothing() {
    let dir = TempDir::new("store");
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs(2)).unwrap();
    // Seeds [0] only: run 1 of the store is missing from this sweep.
    let error = store.register("s", &runs(1)).unwrap_err();
    let text = error.to_string();
    assert!(text.contains(&store.path().display().to_string()), "{text}");
    assert!(text.contains("1 run(s) that sweep `s` does not have"), "{text}");
    assert!(text.contains(&runs(2)[1].id.to_string()), "names the missing run: {text}");
    let error = store.register("other", &runs(2)).unwrap_err();
    assert!(matches!(&error, StoreError::OtherSweep { stored, .. } if stored == "s"), "{error}");
    assert!(error.to_string().contains("sweep.db belongs to sweep `s`, not `other`"), "{error}");
    let count: i64 = store.conn.query_row("SELECT COUNT(*) FROM runs", [], |r| r.get(0)).unwrap();
    assert_eq!(count, 2);
}

#[test]
fn a_sweep_that_adds_runs_keeps_the_old_ones() {
    let dir = TempDir::new("store");
    let (two, three) = (runs(2), runs(3));
    assert_eq!(two[..], three[..2], "seeds 0,1 are the first two runs of seeds 0,1,2");
    {
        let mut store = Store::open(dir.path()).unwrap();
        store.register("s", &two).unwrap();
        store.apply(5, &persist(done_run_records(id(&two[0])))).unwrap();
    }
    let mut store = Store::open(dir.path()).unwrap();
    assert_eq!(store.register("s", &three).unwrap(), Registered { added: 1, kept: 2 });
    // The same runs twice in one call are one run: the id is the key.
    let doubled: Vec<Run> = three.iter().chain(&three).cloned().collect();
    assert_eq!(store.register("s", &doubled).unwrap(), Registered { added: 0, kept: 3 });
    let snapshot = store.load().unwrap();
    let statuses: Vec<RunStatus> = snapshot.runs.iter().map(|r| r.status).collect();
    assert_eq!(statuses, vec![RunStatus::Done, RunStatus::Pending, RunStatus::Pending]);
    assert_eq!(snapshot.attempts.len(), 4, "the done run's attempts are kept");
}

#[test]
fn a_step_is_all_or_nothing() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let actions = persist(vec![
        started(r0, 1, r0, None, 1),
        state(r0, RunStatus::Training),
        // Attempt 2 was never started: the whole step must be rolled back.
        ended(r0, 2, AttemptOutcome::Finished, 2),
    ]);
    let error = store.apply(2, &actions).unwrap_err();
    assert!(matches!(error, StoreError::UnknownAttempt { attempt, .. } if attempt.number == 2));
    let snapshot = store.load().unwrap();
    assert!(snapshot.attempts.is_empty());
    assert_eq!(snapshot.runs[0].status, RunStatus::Pending);
    let stranger = Id([3; 16]);
    let error = store.apply(3, &persist(vec![state(stranger, RunStatus::Done)])).unwrap_err();
    assert!(error.to_string().contains(&format!("no run {stranger} to record a state")), "{error}");
    // Ending an attempt twice is refused: only a running attempt can end.
    store.apply(4, &persist(vec![started(r0, 1, r0, None, 4)])).unwrap();
    store.apply(5, &persist(vec![ended(r0, 1, AttemptOutcome::Expired, 5)])).unwrap();
    let again = store.apply(6, &persist(vec![ended(r0, 1, AttemptOutcome::Lost, 6)]));
    assert!(matches!(again, Err(StoreError::UnknownAttempt { .. })));
}

#[test]
fn a_second_connection_reads_while_the_first_writes() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let mut reader = Connection::open(store.path()).unwrap();
    let attempts =
        |c: &Connection| c.query_row("SELECT COUNT(*) FROM attempts", [], |r| r.get::<_, i64>(0));

    // The reader holds a read transaction: its snapshot stays fixed while the writer commits.
    let read = reader.transaction().unwrap();
    assert_eq!(attempts(&read).unwrap(), 0);
    store.apply(1, &persist(vec![started(r0, 1, r0, None, 1)])).unwrap();
    store.apply(2, &persist(vec![ended(r0, 1, AttemptOutcome::Lost, 2)])).unwrap();
    assert_eq!(attempts(&read).unwrap(), 0, "the reader's snapshot is unchanged");
    read.commit().unwrap();
    assert_eq!(attempts(&reader).unwrap(), 1, "a new read sees the commits");

    // And the writer's open transaction does not block a reader either.
    let write = store.conn.transaction().unwrap();
    write
        .execute("INSERT INTO events (at_ms, kind, text) VALUES (1, 'k', 'uncommitted')", [])
        .unwrap();
    let events: i64 = reader.query_row("SELECT COUNT(*) FROM events", [], |r| r.get(0)).unwrap();
    assert_eq!(events, 0, "uncommitted rows are invisible to the reader");
    write.commit().unwrap();
    let events: i64 = reader.query_row("SELECT COUNT(*) FROM events", [], |r| r.get(0)).unwrap();
    assert_eq!(events, 1);
}

#[test]
fn integrity_check_finds_each_broken_invariant() {
    let dir = TempDir::new("store");
    let runs = runs(3);
    let (r0, r1, r2) = (id(&runs[0]), id(&runs[1]), id(&runs[2]));
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    store.apply(1, &persist(done_run_records(r0))).unwrap();
    assert_eq!(store.integrity_check().unwrap(), Vec::<String>::new());

    // Bypass the scheduler to break each invariant once.
    let c = &store.conn;
    c.execute("DELETE FROM metrics WHERE run = ?1 AND target = 1", [r0.to_string()]).unwrap();
    c.execute(
        "INSERT INTO attempts (work, number, run, peer, state, started_ms) \
         VALUES (?1, 3, ?1, 'p', 'finished', 9)",
        [r0.to_string()],
    )
    .unwrap();
    c.execute(
        "INSERT INTO attempts (work, number, run, peer, state, started_ms) \
         VALUES (?1, 1, ?1, 'p', 'lost', 1), (?1, 3, ?1, 'p', 'running', 3)",
        [r1.to_string()],
    )
    .unwrap();
    c.execute("UPDATE runs SET state = 'evaluating' WHERE id = ?1", [r2.to_string()]).unwrap();
    let problems = store.integrity_check().unwrap();
    let expect = [
        format!("work done twice: {r0} completed by 2 attempts"),
        format!("work ran again after it finished: {r0} attempt 3 started after attempt 2"),
        format!("attempt numbers with gaps: {r1} has attempts 1..3 but 2 rows"),
        format!("trained run without checkpoint: {r2} is evaluating"),
        format!("done run without all scores: {r0} is done with 1 of 2 target scores"),
    ];
    for e in &expect {
        assert!(
            problems.iter().any(|p| p.starts_with(e.as_str())),
            "missing {e:?} in {problems:#?}"
        );
    }
    assert_eq!(problems.len(), expect.len(), "{problems:#?}");
}

#[test]
fn bad_rows_and_versions_are_errors_naming_the_file() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    {
        let mut store = Store::open(dir.path()).unwrap();
        store.register("s", &runs).unwrap();
        store.conn.execute("UPDATE runs SET state = 'sleeping'", []).unwrap();
        let error = store.load().unwrap_err();
        let text = error.to_string();
        assert!(text.contains("sweep.db: table runs, row"), "{text}");
        assert!(text.contains("unknown state `sleeping`"), "{text}");
        store.conn.execute("UPDATE meta SET value = '99' WHERE key = 'version'", []).unwrap();
    }
    let error = Store::open(dir.path()).unwrap_err();
    assert!(matches!(&error, StoreError::Version { found, .. } if found == "99"), "{error}");
    let want = format!("layout version 99, this build reads version {SCHEMA_VERSION}");
    assert!(error.to_string().contains(&want), "{error}");

    // A file where the run folder should be.
    let blocked = dir.path().join("file");
    std::fs::write(&blocked, b"x").unwrap();
    let error = Store::open(&blocked.join("sub")).unwrap_err();
    assert!(matches!(error, StoreError::Io { .. }), "{error}");
    assert!(error.to_string().contains("file/sub"), "{error}");
}

#[test]
fn failure_outcomes_and_notes_round_trip() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let outcome = AttemptOutcome::Failed(FailureKind::InvalidConfig);
    store
        .apply(
            1,
            &persist(vec![
                started(r0, 1, r0, None, 1),
                ended(r0, 1, outcome, 2),
                Record::RunState { run: r0, status: RunStatus::Failed, note: Some("why".into()) },
            ]),
        )
        .unwrap();
    let snapshot = Store::open(dir.path()).unwrap().load().unwrap();
    assert_eq!(snapshot.attempts[0].outcome, Some(outcome));
    assert_eq!(snapshot.runs[0].status, RunStatus::Failed);
    let note: String = store.conn.query_row("SELECT note FROM runs", [], |r| r.get(0)).unwrap();
    assert_eq!(note, "why");
}

fn file(path: &str, text: &str, sets: &[&str]) -> SweepFile {
    SweepFile {
        path: path.into(),
        text: text.into(),
        sets: sets.iter().map(|s| (*s).to_owned()).collect(),
    }
}

#[test]
fn the_sweep_file_round_trips_and_another_sweep_cannot_take_it() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let mut store = Store::open(dir.path()).unwrap();
    assert_eq!(store.sweep_file().unwrap(), None, "a new store has no sweep file");
    store.record_sweep_file("s", &file("sweeps/s.yaml", "name: s\n", &[])).unwrap();
    store.register("s", &runs).unwrap();
    // A later file of the same sweep (one that adds runs) replaces the text.
    let later = file("sweeps/s2.yaml", "name: s\nseeds: 2\n", &["steps=7", "noise.ratio=0.2"]);
    store.record_sweep_file("s", &later).unwrap();
    let err = store.record_sweep_file("other", &file("o.yaml", "name: other\n", &[])).unwrap_err();
    assert!(matches!(err, StoreError::OtherSweep { .. }), "{err}");
    assert!(err.to_string().contains("sweep.db"), "the error names the file: {err}");
    drop(store);
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.sweep_file().unwrap(), Some(later));
    assert_eq!(store.sweep_name().unwrap().as_deref(), Some("s"));
}

fn point(run: Id, step: u64, lr: f64, total: f64) -> CurvePoint {
    CurvePoint { run, step, lr, losses: vec![("wce".into(), total / 2.0), ("total".into(), total)] }
}

#[test]
fn curves_round_trip_and_a_redone_step_replaces_the_old_point() {
    let dir = TempDir::new("store");
    let runs = runs(2);
    let (r0, r1) = (id(&runs[0]), id(&runs[1]));
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    store.record_curves(&[point(r0, 10, 0.01, 2.0), point(r0, 20, 0.009, 1.5)]).unwrap();
    store.record_curves(&[point(r1, 5, 0.01, 3.0)]).unwrap();
    // A resumed attempt redoes step 20 with other values; a diverged loss is NaN.
    let mut nan = point(r0, 20, 0.0085, 1.25);
    nan.losses.push(("sifc".into(), f64::NAN));
    store.record_curves(&[nan, point(r0, 30, 0.008, 1.0)]).unwrap();
    store.record_curves(&[]).unwrap();
    drop(store);
    let curves = Store::open(dir.path()).unwrap().curves().unwrap();
    let r0_points: Vec<_> = curves.iter().filter(|p| p.run == r0).collect();
    assert_eq!(r0_points.iter().map(|p| p.step).collect::<Vec<_>>(), [10, 20, 30]);
    assert_eq!(r0_points[1].lr, 0.0085);
    assert_eq!(r0_points[1].losses[..2], [("wce".into(), 0.625), ("total".into(), 1.25)]);
    assert_eq!(r0_points[1].losses[2].0, "sifc");
    assert!(r0_points[1].losses[2].1.is_nan(), "NaN survives as NaN");
    assert_eq!(curves.iter().filter(|p| p.run == r1).count(), 1);
    assert_eq!(curves.len(), 4);
}

#[test]
fn a_curve_of_an_unknown_run_is_refused_and_the_batch_is_not_written() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let stranger = Id([7; 16]);
    let err =
        store.record_curves(&[point(r0, 1, 0.1, 1.0), point(stranger, 1, 0.1, 1.0)]).unwrap_err();
    assert!(matches!(err, StoreError::UnknownRun { run, .. } if run == stranger), "{err}");
    assert!(store.curves().unwrap().is_empty(), "the batch is one transaction");
}

#[test]
fn a_store_written_before_curves_existed_opens_and_gains_the_table() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    {
        let mut store = Store::open(dir.path()).unwrap();
        store.register("s", &runs).unwrap();
        store.apply(1, &persist(done_run_records(r0))).unwrap();
    }
    // Make the file look like one of the first layout: no curves table, no sweep file.
    let conn = Connection::open(dir.path().join(FILE_NAME)).unwrap();
    conn.execute_batch("DROP TABLE curves").unwrap();
    drop(conn);
    let mut store = Store::open(dir.path()).unwrap();
    assert_eq!(store.load().unwrap().metrics.len(), 3, "old rows are kept");
    assert!(store.curves().unwrap().is_empty());
    assert_eq!(store.sweep_file().unwrap(), None);
    store.record_curves(&[point(r0, 1, 0.1, 1.0)]).unwrap();
    assert_eq!(store.curves().unwrap().len(), 1);
}

#[test]
fn utc_text_matches_known_dates() {
    // Values from Python's datetime.fromtimestamp(s, UTC): the epoch, a leap day, the day
    // before 2100's missing leap day, and a time of day with milliseconds dropped.
    assert_eq!(utc_text(0), "1970-01-01T00:00:00Z");
    assert_eq!(utc_text(951_782_400_000), "2000-02-29T00:00:00Z");
    assert_eq!(utc_text(4_107_542_399_000), "2100-02-28T23:59:59Z");
    assert_eq!(utc_text(1_797_704_245_123), "2026-12-19T18:17:25Z");
}

#[test]
fn events_keep_the_wall_clock_time_they_were_written_at() {
    let dir = TempDir::new("store");
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs(1)).unwrap();
    let now = || {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis()
            as u64
    };
    let before = now();
    let line = Action::Log { level: Level::Info, kind: "assign", text: "r1 #1".into() };
    store.apply(7, &[line]).unwrap();
    let after = now();
    let events = store.events(1).unwrap();
    let wall = events[0].wall_ms.expect("a wall-clock time");
    assert!(before <= wall && wall <= after, "{before} <= {wall} <= {after}");
    assert_eq!(events[0].at_ms, 7);
}

#[test]
fn a_version_2_store_is_upgraded_in_place_and_keeps_its_events() {
    let dir = TempDir::new("store");
    let path = dir.path().join(FILE_NAME);
    {
        // The version 2 layout of the events table, with one event, and nothing else.
        let conn = Connection::open(&path).unwrap();
        conn.execute_batch(
            "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
             INSERT INTO meta (key, value) VALUES ('version', '2');
             CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, at_ms INTEGER NOT NULL,
                 kind TEXT NOT NULL, text TEXT NOT NULL);
             CREATE TABLE attempts (work TEXT NOT NULL, number INTEGER NOT NULL,
                 run TEXT NOT NULL, target INTEGER, peer TEXT NOT NULL, state TEXT NOT NULL,
                 text TEXT NOT NULL DEFAULT '', started_ms INTEGER NOT NULL, ended_ms INTEGER,
                 PRIMARY KEY (work, number));
             INSERT INTO events (at_ms, kind, text) VALUES (5, 'old', 'from version 2');",
        )
        .unwrap();
    }
    let mut store = Store::open(dir.path()).unwrap();
    let version: String = store
        .conn
        .query_row("SELECT value FROM meta WHERE key = 'version'", [], |r| r.get(0))
        .unwrap();
    assert_eq!(version, SCHEMA_VERSION.to_string());
    store.register("s", &runs(1)).unwrap();
    let line = Action::Log { level: Level::Info, kind: "new", text: "from version 3".into() };
    store.apply(9, &[line]).unwrap();
    let events = store.events(10).unwrap();
    assert_eq!(events.len(), 2);
    assert_eq!((events[0].kind.as_str(), events[0].wall_ms), ("old", None));
    assert_eq!(events[1].kind, "new");
    assert!(events[1].wall_ms.is_some());
    // The attempts got their software column too.
    let column: i64 = store
        .conn
        .query_row(
            "SELECT COUNT(*) FROM pragma_table_info('attempts') WHERE name = 'software'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(column, 1);
    drop(store);
    // Opening it again finds version 3 and changes nothing.
    assert_eq!(Store::open(dir.path()).unwrap().events(10).unwrap(), events);
}

#[test]
fn the_software_of_each_runs_last_finished_training_attempt_is_kept() {
    let dir = TempDir::new("store");
    let runs = runs(2);
    let (r0, r1) = (id(&runs[0]), id(&runs[1]));
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let a = |work, number| Attempt { work, number };
    store
        .apply(
            1,
            &[
                Action::Persist(started(r0, 1, r0, None, 1)),
                Action::Persist(ended(r0, 1, AttemptOutcome::Lost, 2)),
                Action::Persist(started(r0, 2, r0, None, 3)),
                Action::Persist(ended(r0, 2, AttemptOutcome::Finished, 4)),
                Action::Persist(started(r1, 1, r1, None, 5)),
            ],
        )
        .unwrap();
    store.record_attempt_software(a(r0, 1), "old (git 1) cpu@x").unwrap();
    store.record_attempt_software(a(r0, 2), "new (git 2) cpu@y").unwrap();
    store.record_attempt_software(a(r1, 1), "new (git 2) cpu@y").unwrap();
    let software = store.training_software().unwrap();
    // r0's lost attempt does not count; r1 has not finished training.
    assert_eq!(software.len(), 1);
    assert_eq!(software[&r0], "new (git 2) cpu@y");
}

#[test]
fn an_attempts_software_is_stored_in_the_step_that_starts_it() {
    let dir = TempDir::new("store");
    let runs = runs(1);
    let r0 = id(&runs[0]);
    let mut store = Store::open(dir.path()).unwrap();
    store.register("s", &runs).unwrap();
    let peer = Id([9; 16]);
    let software = |p: Id| (p == peer).then(|| "sweep 1 (git 3) cpu@z".to_string());
    store
        .apply_with_software(
            1,
            &[
                Action::Persist(started(r0, 1, r0, None, 1)),
                Action::Persist(ended(r0, 1, AttemptOutcome::Finished, 2)),
            ],
            &software,
        )
        .unwrap();
    assert_eq!(store.training_software().unwrap()[&r0], "sweep 1 (git 3) cpu@z");
    // A step that fails stores neither the attempt nor its software.
    let bad = [
        Action::Persist(started(r0, 2, r0, None, 3)),
        Action::Persist(ended(Id([1; 16]), 1, AttemptOutcome::Finished, 4)),
    ];
    assert!(store.apply_with_software(2, &bad, &software).is_err());
    assert_eq!(store.load().unwrap().attempts.len(), 1);
}
