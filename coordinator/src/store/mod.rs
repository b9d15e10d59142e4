//! The coordinator's store: one SQLite file in WAL mode, `<run dir>/sweep.db`, holding the runs
//! of a sweep (id, index, label, canonical spec JSON, status, final and best checkpoints), every
//! attempt (work id, number, peer, outcome, start and end), the stored checkpoints, the scores
//! (confusion matrix counts, scans, per target and checkpoint kind), the source-validation
//! scores per step, the training curves (loss terms and learning rate per step, from the trainers'
//! progress), an event log, and the history: the results of runs trained again (`sweep run
//! --rerun`, [`Store::rerun`]), one row per score. `meta` also keeps the sweep file's path and
//! text, so a report needs nothing but the run folder. (The history table came after layout 3
//! was fixed; every open creates it if missing, and builds that do not know it ignore it.)
//!
//! The store applies the scheduler's [`Record`]s, one transaction per step ([`Store::apply`]),
//! and hands them back as a [`Snapshot`] ([`Store::load`]) for [`crate::scheduler::Scheduler::
//! restore`]. It makes no scheduling decision: what a stored status means after a restart is the
//! scheduler's business. WAL mode lets `sweep status` read the file while the coordinator writes.
//!
//! A store belongs to one sweep: [`Store::register`] refuses the runs of another sweep, and
//! accepts a sweep that only adds runs (the run id is the key, so a grid point is never stored
//! twice).

#[cfg(test)]
pub(crate) mod tests;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use protocol::{
    Attempt, CheckpointKind, CheckpointRef, ConfusionMatrix, Id, Sha256, ValidationScore,
};
use rusqlite::{Connection, OptionalExtension, Transaction, TransactionBehavior, params};

use crate::scheduler::{
    Action, AttemptOutcome, Record, RunStatus, Snapshot, StoredAttempt, StoredCheckpoint,
    StoredMetric, StoredRun,
};
use spec::Run;

/// The store's file name inside a run folder.
pub const FILE_NAME: &str = "sweep.db";

/// The layout version this build reads and writes. Version 2 stores are upgraded in place on
/// open (version 3 added the events' wall-clock times and the attempts' software).
pub const SCHEMA_VERSION: i64 = 3;

/// An attempt's state column while it runs (otherwise its outcome's name).
const RUNNING: &str = "running";

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    idx INTEGER NOT NULL,
    label TEXT NOT NULL,
    spec TEXT NOT NULL,
    targets INTEGER NOT NULL,
    state TEXT NOT NULL,
    note TEXT,
    final_hash TEXT,
    final_step INTEGER,
    final_size INTEGER,
    best_hash TEXT,
    best_step INTEGER,
    best_size INTEGER
);
CREATE TABLE IF NOT EXISTS attempts (
    work TEXT NOT NULL,
    number INTEGER NOT NULL,
    run TEXT NOT NULL REFERENCES runs(id),
    target INTEGER,
    peer TEXT NOT NULL,
    state TEXT NOT NULL,
    text TEXT NOT NULL DEFAULT '',
    started_ms INTEGER NOT NULL,
    ended_ms INTEGER,
    software TEXT,
    PRIMARY KEY (work, number)
);
CREATE TABLE IF NOT EXISTS checkpoints (
    run TEXT NOT NULL REFERENCES runs(id),
    hash TEXT NOT NULL,
    step INTEGER NOT NULL,
    size INTEGER NOT NULL,
    path TEXT NOT NULL,
    work TEXT NOT NULL,
    number INTEGER NOT NULL,
    PRIMARY KEY (run, hash)
);
CREATE TABLE IF NOT EXISTS metrics (
    run TEXT NOT NULL REFERENCES runs(id),
    target INTEGER NOT NULL,
    checkpoint TEXT NOT NULL,
    classes INTEGER NOT NULL,
    counts TEXT NOT NULL,
    scans INTEGER NOT NULL,
    PRIMARY KEY (run, target, checkpoint)
);
CREATE TABLE IF NOT EXISTS validation (
    run TEXT NOT NULL REFERENCES runs(id),
    step INTEGER NOT NULL,
    miou REAL NOT NULL,
    PRIMARY KEY (run, step)
);
CREATE TABLE IF NOT EXISTS curves (
    run TEXT NOT NULL REFERENCES runs(id),
    step INTEGER NOT NULL,
    lr REAL,
    losses TEXT NOT NULL,
    PRIMARY KEY (run, step)
);
CREATE TABLE IF NOT EXISTS history (
    run TEXT NOT NULL REFERENCES runs(id),
    archived_ms INTEGER NOT NULL,
    reason TEXT NOT NULL,
    state TEXT NOT NULL,
    note TEXT,
    software TEXT,
    final_step INTEGER,
    best_step INTEGER,
    target INTEGER,
    checkpoint TEXT,
    classes INTEGER,
    counts TEXT,
    scans INTEGER
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ms INTEGER NOT NULL,
    kind TEXT NOT NULL,
    text TEXT NOT NULL,
    wall_ms INTEGER
);
";

/// Upgrades a version 2 store: its events get a wall-clock column and its attempts the code that
/// ran them (NULL for the old ones).
const FROM_2: &str = "ALTER TABLE events ADD COLUMN wall_ms INTEGER;
ALTER TABLE attempts ADD COLUMN software TEXT;";

/// What went wrong with the store; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The run folder could not be created.
    #[error("cannot create the run folder {path}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// SQLite failed.
    #[error("{path}: {what}")]
    Sqlite {
        /// The database file.
        path: PathBuf,
        /// What the store was doing.
        what: &'static str,
        /// What SQLite said.
        #[source]
        source: rusqlite::Error,
    },
    /// The file was written by a build with another layout.
    #[error("{path}: store layout version {found}, this build reads version {SCHEMA_VERSION}")]
    Version {
        /// The database file.
        path: PathBuf,
        /// The version in the file.
        found: String,
    },
    /// The file belongs to a sweep of another name.
    #[error("{path} belongs to sweep `{stored}`, not `{given}`; use another run folder")]
    OtherSweep {
        /// The database file.
        path: PathBuf,
        /// The sweep it belongs to.
        stored: String,
        /// The sweep being opened.
        given: String,
    },
    /// The file holds runs the sweep does not have: the sweep's grid changed other than by
    /// adding runs.
    #[error(
        "{path} holds {missing} run(s) that sweep `{sweep}` does not have (e.g. run {example}); \
         a changed sweep may only add runs: use another run folder or remove the file"
    )]
    RunsMissing {
        /// The database file.
        path: PathBuf,
        /// The sweep being opened.
        sweep: String,
        /// How many stored runs it lacks.
        missing: usize,
        /// One of them.
        example: String,
    },
    /// A row holds a value this build cannot read.
    #[error("{path}: table {table}, row {key}: {problem}")]
    Corrupt {
        /// The database file.
        path: PathBuf,
        /// The table.
        table: &'static str,
        /// The row's key.
        key: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A number does not fit SQLite's signed 64-bit integers.
    #[error("{path}: {what} {value} is too large to store")]
    TooLarge {
        /// The database file.
        path: PathBuf,
        /// Which number.
        what: &'static str,
        /// Its value.
        value: u64,
    },
    /// A record names a run the store does not hold.
    #[error("{path}: no run {run} to record {what} for")]
    UnknownRun {
        /// The database file.
        path: PathBuf,
        /// The run.
        run: Id,
        /// The record.
        what: &'static str,
    },
    /// A record ends an attempt the store has not seen running.
    #[error("{path}: no running attempt {} of work {} to end", .attempt.number, .attempt.work)]
    UnknownAttempt {
        /// The database file.
        path: PathBuf,
        /// The attempt.
        attempt: Attempt,
    },
}

impl StoreError {
    /// Whether the error is in what the user gave: a run folder of another sweep or another
    /// build's layout, or a sweep that changed other than by adding runs.
    #[must_use]
    pub fn is_input(&self) -> bool {
        matches!(
            self,
            StoreError::Version { .. }
                | StoreError::OtherSweep { .. }
                | StoreError::RunsMissing { .. }
        )
    }
}

/// What [`Store::register`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Registered {
    /// Runs new to the store.
    pub added: usize,
    /// Runs it already held (their status kept; index and label follow the sweep file).
    pub kept: usize,
}

/// One line of the event log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EventRow {
    /// When (the scheduler's clock: milliseconds since that coordinator process started).
    pub at_ms: u64,
    /// When, in milliseconds since the Unix epoch; `None` for events of version 2 stores.
    pub wall_ms: Option<u64>,
    /// The log line's kind.
    pub kind: String,
    /// The log line.
    pub text: String,
}

/// One point of a training curve: a run's loss terms and learning rate at a step.
#[derive(Clone, Debug, PartialEq)]
pub struct CurvePoint {
    /// The run.
    pub run: Id,
    /// Training steps done.
    pub step: u64,
    /// Learning rate at this step.
    pub lr: f64,
    /// Loss terms by name, in the trainer's order.
    pub losses: Vec<(String, f64)>,
}

/// One score (or, for a run that had none, its status alone) of a run trained again.
#[derive(Clone, Debug, PartialEq)]
pub struct HistoryRow {
    /// The run.
    pub run: Id,
    /// When it was moved to the history (Unix milliseconds).
    pub archived_wall_ms: u64,
    /// Why: `stale`, `failed`, `all` or `only`.
    pub reason: String,
    /// The run's status then.
    pub status: RunStatus,
    /// Its note then (a failed run's reason).
    pub note: Option<String>,
    /// The software of its finished training attempt, if it recorded one.
    pub software: Option<String>,
    /// Its final checkpoint's step.
    pub final_step: Option<u64>,
    /// Its best checkpoint's step.
    pub best_step: Option<u64>,
    /// One of its scores; `None` for a run that had none.
    pub score: Option<StoredMetric>,
}

/// Milliseconds since the Unix epoch, now.
fn now_unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}

/// The sweep file a store was registered from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SweepFile {
    /// Its path, as given to `sweep run`.
    pub path: String,
    /// Its text when the sweep was registered.
    pub text: String,
    /// The command line's `--set KEY=VALUE`s, applied after the text, in order.
    pub sets: Vec<String>,
}

/// An open store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Opens `<dir>/sweep.db`, creating the folder and the tables if needed, in WAL mode.
    pub fn open(dir: &Path) -> Result<Store, StoreError> {
        std::fs::create_dir_all(dir)
            .map_err(|source| StoreError::Io { path: dir.to_owned(), source })?;
        let path = dir.join(FILE_NAME);
        let conn = Connection::open(&path).map_err(|source| StoreError::Sqlite {
            path: path.clone(),
            what: "cannot open the database",
            source,
        })?;
        let mut store = Store { conn, path };
        store.init()?;
        Ok(store)
    }

    // Every transaction here writes, so each begins IMMEDIATE: it takes the write lock first
    // (waiting up to the busy timeout) instead of reading and then failing at once with "database
    // is locked" when another process wrote in between (WAL's stale read snapshot).
    fn init(&mut self) -> Result<(), StoreError> {
        let path = self.path.as_path();
        let err = sql(path, "cannot set up the database");
        self.conn.busy_timeout(Duration::from_secs(5)).map_err(err)?;
        let mode: String = self
            .conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |row| row.get(0))
            .map_err(err)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::Sqlite {
                path: path.to_owned(),
                what: "cannot switch to WAL mode",
                source: rusqlite::Error::InvalidQuery,
            });
        }
        self.conn.pragma_update(None, "synchronous", "NORMAL").map_err(err)?;
        self.conn.pragma_update(None, "foreign_keys", true).map_err(err)?;
        let tx =
            self.conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(err)?;
        tx.execute_batch(SCHEMA).map_err(err)?;
        let version: Option<String> = tx
            .query_row("SELECT value FROM meta WHERE key = 'version'", [], |r| r.get(0))
            .optional()
            .map_err(err)?;
        match version {
            None => {
                tx.execute(
                    "INSERT INTO meta (key, value) VALUES ('version', ?1)",
                    [SCHEMA_VERSION.to_string()],
                )
                .map_err(err)?;
            }
            Some(found) if found == SCHEMA_VERSION.to_string() => {}
            Some(found) if found == "2" => {
                tx.execute_batch(FROM_2).map_err(sql(path, "cannot upgrade a version 2 store"))?;
                tx.execute(
                    "UPDATE meta SET value = ?1 WHERE key = 'version'",
                    [SCHEMA_VERSION.to_string()],
                )
                .map_err(err)?;
            }
            Some(found) => return Err(StoreError::Version { path: path.to_owned(), found }),
        }
        tx.commit().map_err(err)
    }

    /// The database file.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A mapper of SQLite errors to [`StoreError::Sqlite`] naming this file.
    fn err(&self, what: &'static str) -> impl Fn(rusqlite::Error) -> StoreError + Copy + '_ {
        sql(&self.path, what)
    }

    /// Records the sweep's runs. A new store takes the sweep's name and runs; an existing one
    /// must belong to a sweep of the same name whose runs it all finds in `runs` (new runs are
    /// added, existing ones keep their state). Otherwise nothing changes and the error names
    /// the file.
    pub fn register(&mut self, sweep: &str, runs: &[Run]) -> Result<Registered, StoreError> {
        let path = self.path.as_path();
        let err = |what| sql(path, what);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(err("cannot start a transaction"))?;
        let stored: Option<String> = tx
            .query_row("SELECT value FROM meta WHERE key = 'sweep'", [], |r| r.get(0))
            .optional()
            .map_err(err("cannot read the sweep name"))?;
        match stored {
            Some(stored) if stored != sweep => {
                return Err(StoreError::OtherSweep {
                    path: self.path.clone(),
                    stored,
                    given: sweep.to_string(),
                });
            }
            Some(_) => {}
            None => {
                tx.execute("INSERT INTO meta (key, value) VALUES ('sweep', ?1)", [sweep])
                    .map_err(err("cannot write the sweep name"))?;
            }
        }
        let given: HashSet<String> = runs.iter().map(|r| r.id.to_string()).collect();
        let mut missing: Vec<String> = Vec::new();
        let mut existing = HashSet::new();
        {
            let mut stmt = tx.prepare("SELECT id FROM runs").map_err(err("cannot read runs"))?;
            let ids =
                stmt.query_map([], |r| r.get::<_, String>(0)).map_err(err("cannot read runs"))?;
            for id in ids {
                let id = id.map_err(err("cannot read runs"))?;
                if !given.contains(&id) {
                    missing.push(id.clone());
                }
                existing.insert(id);
            }
        }
        if !missing.is_empty() {
            missing.sort();
            return Err(StoreError::RunsMissing {
                path: self.path.clone(),
                sweep: sweep.to_string(),
                missing: missing.len(),
                example: missing.swap_remove(0),
            });
        }
        let mut added = 0;
        let mut seen = HashSet::new();
        {
            let mut insert = tx
                .prepare(
                    "INSERT INTO runs (id, idx, label, spec, targets, state) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6) \
                     ON CONFLICT (id) DO UPDATE SET idx = excluded.idx, label = excluded.label",
                )
                .map_err(err("cannot add runs"))?;
            for run in runs {
                let id = run.id.to_string();
                if !seen.insert(id.clone()) {
                    continue;
                }
                let spec = serde_json::to_string(&run.spec).map_err(|e| StoreError::Corrupt {
                    path: self.path.clone(),
                    table: "runs",
                    key: id.clone(),
                    problem: format!("its spec does not serialise: {e}"),
                })?;
                let status = RunStatus::Pending.name();
                insert
                    .execute(params![
                        id,
                        int(path, "run index", run.index)?,
                        run.label,
                        spec,
                        int(path, "target count", run.spec.targets.len() as u64)?,
                        status
                    ])
                    .map_err(err("cannot add runs"))?;
                added += usize::from(!existing.contains(&id));
            }
        }
        tx.commit().map_err(err("cannot commit the runs"))?;
        Ok(Registered { added, kept: seen.len() - added })
    }

    /// Keeps the sweep file's path, text and `--set`s in `meta` (replacing older ones: a sweep
    /// that adds runs is the newer file). Refuses, naming the file, when the store belongs to
    /// another sweep.
    pub fn record_sweep_file(&mut self, sweep: &str, given: &SweepFile) -> Result<(), StoreError> {
        let file = self.path.as_path();
        let err = |what| sql(file, what);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(err("cannot start a transaction"))?;
        let stored: Option<String> = tx
            .query_row("SELECT value FROM meta WHERE key = 'sweep'", [], |r| r.get(0))
            .optional()
            .map_err(err("cannot read the sweep name"))?;
        if let Some(stored) = stored
            && stored != sweep
        {
            return Err(StoreError::OtherSweep {
                path: self.path.clone(),
                stored,
                given: sweep.to_string(),
            });
        }
        let mut put = tx
            .prepare("INSERT OR REPLACE INTO meta (key, value) VALUES (?1, ?2)")
            .map_err(err("cannot record the sweep file"))?;
        let sets = serde_json::to_string(&given.sets).map_err(|e| StoreError::Corrupt {
            path: self.path.clone(),
            table: "meta",
            key: "sweep_sets".into(),
            problem: format!("the sets do not serialise: {e}"),
        })?;
        for (key, value) in [
            ("sweep", sweep),
            ("sweep_file", &given.path),
            ("sweep_text", &given.text),
            ("sweep_sets", &sets),
        ] {
            put.execute([key, value]).map_err(err("cannot record the sweep file"))?;
        }
        drop(put);
        tx.commit().map_err(err("cannot commit the sweep file"))
    }

    /// The sweep file recorded by [`Store::record_sweep_file`], if any (stores written before
    /// it existed have none).
    pub fn sweep_file(&self) -> Result<Option<SweepFile>, StoreError> {
        let err = self.err("cannot read the sweep file");
        let get = |key: &str| {
            self.conn
                .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| {
                    r.get::<_, String>(0)
                })
                .optional()
                .map_err(err)
        };
        let sets = match get("sweep_sets")? {
            None => Vec::new(),
            Some(json) => serde_json::from_str(&json).map_err(|e| StoreError::Corrupt {
                path: self.path.clone(),
                table: "meta",
                key: "sweep_sets".into(),
                problem: format!("not a JSON list of strings: {e}"),
            })?,
        };
        Ok(match (get("sweep_file")?, get("sweep_text")?) {
            (Some(path), Some(text)) => Some(SweepFile { path, text, sets }),
            _ => None,
        })
    }

    /// The sweep's name, if the store has been registered.
    pub fn sweep_name(&self) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = 'sweep'", [], |r| r.get(0))
            .optional()
            .map_err(self.err("cannot read the sweep name"))
    }

    /// Writes training-curve points in one transaction. A point replaces the one stored for the
    /// same run and step, so a resumed attempt overwrites the steps it redoes.
    pub fn record_curves(&mut self, points: &[CurvePoint]) -> Result<(), StoreError> {
        if points.is_empty() {
            return Ok(());
        }
        let path = self.path.as_path();
        let err = |what| sql(path, what);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(err("cannot start a transaction"))?;
        {
            let mut put = tx
                .prepare(
                    "INSERT OR REPLACE INTO curves (run, step, lr, losses) VALUES (?1, ?2, ?3, ?4)",
                )
                .map_err(err("cannot record a training curve"))?;
            for p in points {
                let losses = serde_json::to_string(&p.losses).map_err(|e| StoreError::Corrupt {
                    path: path.to_owned(),
                    table: "curves",
                    key: format!("{} step {}", p.run, p.step),
                    problem: format!("loss terms do not serialise: {e}"),
                })?;
                let run = p.run.to_string();
                let step = int(path, "curve step", p.step)?;
                // SQLite has no NaN either: a NaN rate is stored as NULL.
                let lr = p.lr.is_finite().then_some(p.lr);
                put.execute(params![run, step, lr, losses]).map_err(|source| match source {
                    // The run's row is missing (a foreign key): say which run.
                    rusqlite::Error::SqliteFailure(e, _)
                        if e.code == rusqlite::ErrorCode::ConstraintViolation =>
                    {
                        StoreError::UnknownRun {
                            path: path.to_owned(),
                            run: p.run,
                            what: "a training curve",
                        }
                    }
                    source => StoreError::Sqlite {
                        path: path.to_owned(),
                        what: "cannot record a training curve",
                        source,
                    },
                })?;
            }
        }
        tx.commit().map_err(err("cannot commit training curves"))
    }

    /// Every training-curve point, by run and step.
    pub fn curves(&self) -> Result<Vec<CurvePoint>, StoreError> {
        let err = self.err("cannot read training curves");
        let mut stmt = self
            .conn
            .prepare("SELECT run, step, lr, losses FROM curves ORDER BY run, step")
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        let mut out = Vec::new();
        while let Some(row) = rows.next().map_err(err)? {
            let run: String = row.get(0).map_err(err)?;
            let step: i64 = row.get(1).map_err(err)?;
            let key = format!("{run} step {step}");
            let losses: String = row.get(3).map_err(err)?;
            // JSON has no NaN: a diverged loss is written as null and read back as NaN.
            let losses: Vec<(String, Option<f64>)> =
                serde_json::from_str(&losses).map_err(|e| {
                    self.corrupt(
                        "curves",
                        &key,
                        format!("loss terms are not [name, value] pairs: {e}"),
                    )
                })?;
            let lr: Option<f64> = row.get(2).map_err(err)?;
            out.push(CurvePoint {
                run: self.id("curves", &key, &run)?,
                step: self.uint("curves", &key, "the step", step)?,
                lr: lr.unwrap_or(f64::NAN),
                losses: losses.into_iter().map(|(n, v)| (n, v.unwrap_or(f64::NAN))).collect(),
            });
        }
        Ok(out)
    }

    /// Applies one step's actions in one transaction: every [`Action::Persist`] record and every
    /// [`Action::Log`] line (as an event at `at_ms`, and at the wall-clock time now). Replies are
    /// not the store's business.
    pub fn apply(&mut self, at_ms: u64, actions: &[Action]) -> Result<(), StoreError> {
        self.apply_with_software(at_ms, actions, &|_| None)
    }

    /// [`Store::apply`], recording with every attempt it starts the software its peer's hello
    /// named (`software_of(peer)`), in the same transaction.
    pub fn apply_with_software(
        &mut self,
        at_ms: u64,
        actions: &[Action],
        software_of: &dyn Fn(Id) -> Option<String>,
    ) -> Result<(), StoreError> {
        let wall_ms = now_unix_ms();
        let path = self.path.as_path();
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(sql(path, "cannot start a transaction"))?;
        for action in actions {
            match action {
                Action::Persist(record) => apply_record(&tx, path, record, software_of)?,
                Action::Log { kind, text, .. } => {
                    tx.execute(
                        "INSERT INTO events (at_ms, kind, text, wall_ms) VALUES (?1, ?2, ?3, ?4)",
                        params![
                            int(path, "time", at_ms)?,
                            kind,
                            text,
                            int(path, "wall-clock time", wall_ms)?
                        ],
                    )
                    .map_err(sql(path, "cannot write an event"))?;
                }
                Action::Reply(_) | Action::SweepDone => {}
            }
        }
        tx.commit().map_err(sql(path, "cannot commit a step"))
    }

    /// Moves the results of `runs` to the history, with `reason`, and makes them pending, so
    /// that a coordinator trains them again: their scores (with the code that trained them, the
    /// status and the final and best steps) become history rows, and their attempts,
    /// checkpoints, validation scores and curves are removed (the checkpoint files go at the
    /// coordinator's next start). One transaction; returns how many history rows it wrote.
    pub fn rerun(&mut self, runs: &[Id], reason: &str) -> Result<usize, StoreError> {
        let wall_ms = int(&self.path, "wall-clock time", now_unix_ms())?;
        let path = self.path.as_path();
        let err = sql(path, "cannot move results to the history");
        let tx =
            self.conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(err)?;
        let mut archived = 0;
        for run in runs {
            let id = run.to_string();
            archived += tx
                .execute(
                    "INSERT INTO history (run, archived_ms, reason, state, note, software, \
                     final_step, best_step, target, checkpoint, classes, counts, scans) \
                     SELECT r.id, ?2, ?3, r.state, r.note, \
                     (SELECT a.software FROM attempts a WHERE a.run = r.id AND a.target IS NULL \
                      AND a.state = 'finished' ORDER BY a.number DESC LIMIT 1), \
                     r.final_step, r.best_step, m.target, m.checkpoint, m.classes, m.counts, \
                     m.scans FROM runs r LEFT JOIN metrics m ON m.run = r.id WHERE r.id = ?1",
                    params![id, wall_ms, reason],
                )
                .map_err(err)?;
            for table in ["metrics", "validation", "curves", "checkpoints", "attempts"] {
                tx.execute(&format!("DELETE FROM {table} WHERE run = ?1"), [&id]).map_err(err)?;
            }
            let reset = tx
                .execute(
                    "UPDATE runs SET state = 'pending', note = NULL, final_hash = NULL, \
                     final_step = NULL, final_size = NULL, best_hash = NULL, best_step = NULL, \
                     best_size = NULL WHERE id = ?1",
                    [&id],
                )
                .map_err(err)?;
            if reset == 0 {
                return Err(StoreError::UnknownRun {
                    path: path.to_owned(),
                    run: *run,
                    what: "a rerun",
                });
            }
        }
        tx.execute(
            "INSERT INTO events (at_ms, kind, text, wall_ms) VALUES (0, 'rerun', ?1, ?2)",
            params![
                format!(
                    "{} run(s) to train again ({reason}); their results are in the history",
                    runs.len()
                ),
                wall_ms
            ],
        )
        .map_err(err)?;
        tx.commit().map_err(err)?;
        Ok(archived)
    }

    /// The history, oldest first.
    pub fn history(&self) -> Result<Vec<HistoryRow>, StoreError> {
        let err = self.err("cannot read the history");
        let mut stmt = self
            .conn
            .prepare(
                "SELECT run, archived_ms, reason, state, note, software, final_step, best_step, \
                 target, checkpoint, classes, counts, scans FROM history ORDER BY rowid",
            )
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        let mut out = Vec::new();
        while let Some(row) = rows.next().map_err(err)? {
            let run: String = row.get(0).map_err(err)?;
            let key = format!("{run} archived at {}", row.get::<_, i64>(1).map_err(err)?);
            let state: String = row.get(3).map_err(err)?;
            let step = |i: usize, what| -> Result<Option<u64>, StoreError> {
                row.get::<_, Option<i64>>(i)
                    .map_err(err)?
                    .map(|v| self.uint("history", &key, what, v))
                    .transpose()
            };
            let score = match row.get::<_, Option<u32>>(8).map_err(err)? {
                None => None,
                Some(target) => {
                    let kind: String = row.get(9).map_err(err)?;
                    let checkpoint_kind =
                        CheckpointKind::ALL.into_iter().find(|k| k.name() == kind).ok_or_else(
                            || self.corrupt("history", &key, format!("checkpoint `{kind}`")),
                        )?;
                    let counts: String = row.get(11).map_err(err)?;
                    let counts: Vec<u64> = serde_json::from_str(&counts)
                        .map_err(|e| self.corrupt("history", &key, format!("counts: {e}")))?;
                    let scans = row.get::<_, i64>(12).map_err(err)?;
                    Some(StoredMetric {
                        run: self.id("history", &key, &run)?,
                        target_index: target,
                        checkpoint_kind,
                        confusion: ConfusionMatrix { classes: row.get(10).map_err(err)?, counts },
                        scans: self.uint("history", &key, "the scan count", scans)?,
                    })
                }
            };
            out.push(HistoryRow {
                run: self.id("history", &key, &run)?,
                archived_wall_ms: step(1, "the time")?.unwrap_or(0),
                reason: row.get(2).map_err(err)?,
                status: RunStatus::parse(&state)
                    .ok_or_else(|| self.corrupt("history", &key, format!("state `{state}`")))?,
                note: row.get(4).map_err(err)?,
                software: row.get(5).map_err(err)?,
                final_step: step(6, "the final step")?,
                best_step: step(7, "the best step")?,
                score,
            });
        }
        Ok(out)
    }

    /// Everything the scheduler needs to restore its state.
    pub fn load(&self) -> Result<Snapshot, StoreError> {
        let err = self.err("cannot read the store");
        let mut snapshot = Snapshot::default();

        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, state, final_hash, final_step, final_size, best_hash, best_step, \
                 best_size FROM runs ORDER BY idx, id",
            )
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        while let Some(row) = rows.next().map_err(err)? {
            let id: String = row.get(0).map_err(err)?;
            let state: String = row.get(1).map_err(err)?;
            let hash: Option<String> = row.get(2).map_err(err)?;
            let step: Option<i64> = row.get(3).map_err(err)?;
            let size: Option<i64> = row.get(4).map_err(err)?;
            let status = RunStatus::parse(&state)
                .ok_or_else(|| self.corrupt("runs", &id, format!("unknown state `{state}`")))?;
            let checkpoint = |hash: Option<String>, step: Option<i64>, size: Option<i64>, what| {
                Ok::<_, StoreError>(match (hash, step, size) {
                    (Some(hash), Some(step), Some(size)) => Some(CheckpointRef {
                        hash: self.hash("runs", &id, &hash)?,
                        step: self.uint("runs", &id, what, step)?,
                        size: self.uint("runs", &id, what, size)?,
                    }),
                    _ => None,
                })
            };
            let final_checkpoint = checkpoint(hash, step, size, "the final checkpoint")?;
            let best_checkpoint = checkpoint(
                row.get(5).map_err(err)?,
                row.get(6).map_err(err)?,
                row.get(7).map_err(err)?,
                "the best checkpoint",
            )?;
            snapshot.runs.push(StoredRun {
                id: self.id("runs", &id, &id)?,
                status,
                final_checkpoint,
                best_checkpoint,
            });
        }

        let mut stmt = self
            .conn
            .prepare(
                "SELECT work, number, run, target, peer, state FROM attempts ORDER BY work, number",
            )
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        while let Some(row) = rows.next().map_err(err)? {
            let work: String = row.get(0).map_err(err)?;
            let number: u32 = row.get(1).map_err(err)?;
            let key = format!("{work} #{number}");
            let run: String = row.get(2).map_err(err)?;
            let target: Option<u32> = row.get(3).map_err(err)?;
            let peer: String = row.get(4).map_err(err)?;
            let state: String = row.get(5).map_err(err)?;
            let outcome = if state == RUNNING {
                None
            } else {
                Some(AttemptOutcome::parse(&state).ok_or_else(|| {
                    self.corrupt("attempts", &key, format!("unknown state `{state}`"))
                })?)
            };
            snapshot.attempts.push(StoredAttempt {
                attempt: Attempt { work: self.id("attempts", &key, &work)?, number },
                run: self.id("attempts", &key, &run)?,
                target_index: target,
                peer: self.id("attempts", &key, &peer)?,
                outcome,
            });
        }

        let mut stmt = self
            .conn
            .prepare(
                "SELECT run, hash, step, size, path, work, number FROM checkpoints \
                 ORDER BY run, step, hash",
            )
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        while let Some(row) = rows.next().map_err(err)? {
            let run: String = row.get(0).map_err(err)?;
            let hash: String = row.get(1).map_err(err)?;
            let key = format!("{run} {hash}");
            let work: String = row.get(5).map_err(err)?;
            snapshot.checkpoints.push(StoredCheckpoint {
                run: self.id("checkpoints", &key, &run)?,
                attempt: Attempt {
                    work: self.id("checkpoints", &key, &work)?,
                    number: row.get(6).map_err(err)?,
                },
                checkpoint: CheckpointRef {
                    hash: self.hash("checkpoints", &key, &hash)?,
                    step: self.uint("checkpoints", &key, "the step", row.get(2).map_err(err)?)?,
                    size: self.uint("checkpoints", &key, "the size", row.get(3).map_err(err)?)?,
                },
                path: row.get(4).map_err(err)?,
            });
        }

        let mut stmt = self
            .conn
            .prepare(
                "SELECT run, target, checkpoint, classes, counts, scans FROM metrics \
                 ORDER BY run, target, checkpoint",
            )
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        while let Some(row) = rows.next().map_err(err)? {
            let run: String = row.get(0).map_err(err)?;
            let target: u32 = row.get(1).map_err(err)?;
            let kind: String = row.get(2).map_err(err)?;
            let key = format!("{run} target {target} {kind}");
            let checkpoint_kind =
                CheckpointKind::ALL.into_iter().find(|k| k.name() == kind).ok_or_else(|| {
                    self.corrupt("metrics", &key, format!("unknown checkpoint `{kind}`"))
                })?;
            let counts: String = row.get(4).map_err(err)?;
            let counts: Vec<u64> = serde_json::from_str(&counts).map_err(|e| {
                self.corrupt("metrics", &key, format!("counts are not a list of integers: {e}"))
            })?;
            snapshot.metrics.push(StoredMetric {
                run: self.id("metrics", &key, &run)?,
                target_index: target,
                checkpoint_kind,
                confusion: ConfusionMatrix { classes: row.get(3).map_err(err)?, counts },
                scans: self.uint("metrics", &key, "the scan count", row.get(5).map_err(err)?)?,
            });
        }
        Ok(snapshot)
    }

    /// Every run's source-validation scores, by run and step.
    pub fn validation(&self) -> Result<Vec<(Id, ValidationScore)>, StoreError> {
        let err = self.err("cannot read validation scores");
        let mut stmt = self
            .conn
            .prepare("SELECT run, step, miou FROM validation ORDER BY run, step")
            .map_err(err)?;
        let mut rows = stmt.query([]).map_err(err)?;
        let mut out = Vec::new();
        while let Some(row) = rows.next().map_err(err)? {
            let run: String = row.get(0).map_err(err)?;
            let step: i64 = row.get(1).map_err(err)?;
            let key = format!("{run} step {step}");
            out.push((
                self.id("validation", &key, &run)?,
                ValidationScore {
                    step: self.uint("validation", &key, "the step", step)?,
                    miou: row.get(2).map_err(err)?,
                },
            ));
        }
        Ok(out)
    }

    /// Records the software (see [`crate::provenance`]) of the peer that runs `attempt`.
    pub fn record_attempt_software(
        &mut self,
        attempt: Attempt,
        software: &str,
    ) -> Result<(), StoreError> {
        self.conn
            .execute(
                "UPDATE attempts SET software = ?1 WHERE work = ?2 AND number = ?3",
                params![software, attempt.work.to_string(), attempt.number],
            )
            .map_err(self.err("cannot record an attempt's software"))?;
        Ok(())
    }

    /// Per run, the software of its last finished training attempt (runs whose attempt did not
    /// record one, written by older builds, are left out).
    pub fn training_software(&self) -> Result<std::collections::HashMap<Id, String>, StoreError> {
        let err = self.err("cannot read the attempts' software");
        let mut stmt = self
            .conn
            .prepare(
                "SELECT run, software FROM attempts WHERE target IS NULL AND state = 'finished' \
                 AND software IS NOT NULL ORDER BY number",
            )
            .map_err(err)?;
        let rows = stmt
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))
            .map_err(err)?;
        let mut out = std::collections::HashMap::new();
        for row in rows {
            let (run, software) = row.map_err(err)?;
            let id = Id::from_str(&run).map_err(|e| StoreError::Corrupt {
                path: self.path.clone(),
                table: "attempts",
                key: run.clone(),
                problem: format!("not a run id: {e}"),
            })?;
            out.insert(id, software);
        }
        Ok(out)
    }

    /// The event log, oldest first; at most the last `limit` lines.
    pub fn events(&self, limit: usize) -> Result<Vec<EventRow>, StoreError> {
        let err = self.err("cannot read events");
        let mut stmt = self
            .conn
            .prepare(
                "SELECT at_ms, kind, text, wall_ms FROM \
                 (SELECT id, at_ms, kind, text, wall_ms FROM events ORDER BY id DESC LIMIT ?1) \
                 ORDER BY id",
            )
            .map_err(err)?;
        let rows = stmt
            .query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| {
                let at_ms: i64 = r.get(0)?;
                let at_ms = u64::try_from(at_ms).unwrap_or(0);
                let wall_ms: Option<i64> = r.get(3)?;
                let wall_ms = wall_ms.and_then(|w| u64::try_from(w).ok());
                Ok(EventRow { at_ms, wall_ms, kind: r.get(1)?, text: r.get(2)? })
            })
            .map_err(err)?;
        rows.collect::<Result<_, _>>().map_err(err)
    }

    /// Checks the file: SQLite's `PRAGMA integrity_check`, then the store's invariants: no work
    /// completed twice and nothing started after it completed, attempts numbered 1..n per work
    /// without gaps, every trained run has a final checkpoint, and every done run a score per
    /// target. Returns the problems found (empty when all hold).
    pub fn integrity_check(&self) -> Result<Vec<String>, StoreError> {
        let err = self.err("cannot check the store");
        let mut problems = Vec::new();
        let mut stmt = self.conn.prepare("PRAGMA integrity_check").map_err(err)?;
        let lines = stmt.query_map([], |r| r.get::<_, String>(0)).map_err(err)?;
        for line in lines {
            let line = line.map_err(err)?;
            if line != "ok" {
                problems.push(format!("sqlite: {line}"));
            }
        }
        let checks: &[(&str, &str)] = &[
            (
                "SELECT work || ' completed by ' || COUNT(*) || ' attempts' FROM attempts \
                 WHERE state = 'finished' GROUP BY work HAVING COUNT(*) > 1",
                "work done twice",
            ),
            (
                "SELECT a.work || ' attempt ' || a.number || ' started after attempt ' || f.number \
                 || ' finished it' FROM attempts a JOIN attempts f \
                 ON f.work = a.work AND f.state = 'finished' AND a.number > f.number",
                "work ran again after it finished",
            ),
            (
                "SELECT work || ' has attempts ' || MIN(number) || '..' || MAX(number) || ' but ' \
                 || COUNT(*) || ' rows' FROM attempts GROUP BY work \
                 HAVING MIN(number) != 1 OR MAX(number) != COUNT(*)",
                "attempt numbers with gaps",
            ),
            (
                "SELECT id || ' is ' || state || ' without a final checkpoint' FROM runs \
                 WHERE state IN ('trained', 'evaluating', 'done') AND targets > 0 \
                 AND final_hash IS NULL",
                "trained run without checkpoint",
            ),
            (
                "SELECT r.id || ' is done with ' || COUNT(m.target) || ' of ' || r.targets \
                 || ' target scores' FROM runs r LEFT JOIN metrics m \
                 ON m.run = r.id AND m.target >= 0 AND m.target < r.targets \
                 AND m.checkpoint = 'final' \
                 WHERE r.state = 'done' GROUP BY r.id HAVING COUNT(m.target) != r.targets",
                "done run without all scores",
            ),
            (
                "SELECT id || ' has state ' || state FROM runs WHERE state NOT IN \
                 ('pending', 'training', 'trained', 'evaluating', 'done', 'failed')",
                "unknown run state",
            ),
        ];
        for (query, what) in checks {
            let mut stmt = self.conn.prepare(query).map_err(err)?;
            let rows = stmt.query_map([], |r| r.get::<_, String>(0)).map_err(err)?;
            for row in rows {
                problems.push(format!("{what}: {}", row.map_err(err)?));
            }
        }
        Ok(problems)
    }

    fn corrupt(&self, table: &'static str, key: &str, problem: String) -> StoreError {
        StoreError::Corrupt { path: self.path.clone(), table, key: key.to_string(), problem }
    }

    fn id(&self, table: &'static str, key: &str, text: &str) -> Result<Id, StoreError> {
        Id::from_str(text)
            .map_err(|e| self.corrupt(table, key, format!("`{text}` is not a UUID: {e}")))
    }

    /// A stored integer that must not be negative.
    fn uint(
        &self,
        table: &'static str,
        key: &str,
        what: &str,
        value: i64,
    ) -> Result<u64, StoreError> {
        u64::try_from(value).map_err(|_| self.corrupt(table, key, format!("{what} is {value}")))
    }

    fn hash(&self, table: &'static str, key: &str, text: &str) -> Result<Sha256, StoreError> {
        Sha256::from_hex(text)
            .ok_or_else(|| self.corrupt(table, key, format!("`{text}` is not a SHA-256 in hex")))
    }
}

/// A mapper of SQLite errors naming `path`.
fn sql<'a>(
    path: &'a Path,
    what: &'static str,
) -> impl Fn(rusqlite::Error) -> StoreError + Copy + 'a {
    move |source| StoreError::Sqlite { path: path.to_owned(), what, source }
}

fn apply_record(
    tx: &Transaction<'_>,
    path: &Path,
    record: &Record,
    software_of: &dyn Fn(Id) -> Option<String>,
) -> Result<(), StoreError> {
    let unknown_run = |run: Id, what| StoreError::UnknownRun { path: path.to_owned(), run, what };
    match record {
        Record::RunState { run, status, note } => {
            let changed = tx
                .execute(
                    "UPDATE runs SET state = ?2, note = ?3 WHERE id = ?1",
                    params![run.to_string(), status.name(), note],
                )
                .map_err(sql(path, "cannot record a run's state"))?;
            if changed == 0 {
                return Err(unknown_run(*run, "a state"));
            }
        }
        Record::AttemptStarted { attempt, run, target_index, peer, at_ms } => {
            tx.execute(
                "INSERT INTO attempts (work, number, run, target, peer, state, started_ms, \
                 software) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    attempt.work.to_string(),
                    attempt.number,
                    run.to_string(),
                    target_index,
                    peer.to_string(),
                    RUNNING,
                    int(path, "start time", *at_ms)?,
                    software_of(*peer)
                ],
            )
            .map_err(sql(path, "cannot record an attempt"))?;
        }
        Record::AttemptEnded { attempt, outcome, text, at_ms } => {
            let changed = tx
                .execute(
                    "UPDATE attempts SET state = ?3, text = ?4, ended_ms = ?5 \
                     WHERE work = ?1 AND number = ?2 AND state = ?6",
                    params![
                        attempt.work.to_string(),
                        attempt.number,
                        outcome.name(),
                        text,
                        int(path, "end time", *at_ms)?,
                        RUNNING
                    ],
                )
                .map_err(sql(path, "cannot record the end of an attempt"))?;
            if changed == 0 {
                return Err(StoreError::UnknownAttempt {
                    path: path.to_owned(),
                    attempt: *attempt,
                });
            }
        }
        Record::Checkpoint(c) => {
            tx.execute(
                "INSERT INTO checkpoints (run, hash, step, size, path, work, number) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    c.run.to_string(),
                    c.checkpoint.hash.hex(),
                    int(path, "checkpoint step", c.checkpoint.step)?,
                    int(path, "checkpoint size", c.checkpoint.size)?,
                    c.path,
                    c.attempt.work.to_string(),
                    c.attempt.number
                ],
            )
            .map_err(sql(path, "cannot record a checkpoint"))?;
        }
        Record::Trained { run, checkpoint, best, validation } => {
            let changed = tx
                .execute(
                    "UPDATE runs SET final_hash = ?2, final_step = ?3, final_size = ?4, \
                     best_hash = ?5, best_step = ?6, best_size = ?7 WHERE id = ?1",
                    params![
                        run.to_string(),
                        checkpoint.hash.hex(),
                        int(path, "checkpoint step", checkpoint.step)?,
                        int(path, "checkpoint size", checkpoint.size)?,
                        best.map(|b| b.hash.hex()),
                        best.map(|b| int(path, "checkpoint step", b.step)).transpose()?,
                        best.map(|b| int(path, "checkpoint size", b.size)).transpose()?
                    ],
                )
                .map_err(sql(path, "cannot record a final checkpoint"))?;
            if changed == 0 {
                return Err(unknown_run(*run, "a final checkpoint"));
            }
            for v in validation {
                tx.execute(
                    "INSERT OR REPLACE INTO validation (run, step, miou) VALUES (?1, ?2, ?3)",
                    params![run.to_string(), int(path, "validation step", v.step)?, v.miou],
                )
                .map_err(sql(path, "cannot record a validation score"))?;
            }
        }
        Record::Metric(m) => {
            let counts =
                serde_json::to_string(&m.confusion.counts).map_err(|e| StoreError::Corrupt {
                    path: path.to_owned(),
                    table: "metrics",
                    key: format!("{} target {}", m.run, m.target_index),
                    problem: format!("counts do not serialise: {e}"),
                })?;
            tx.execute(
                "INSERT INTO metrics (run, target, checkpoint, classes, counts, scans) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    m.run.to_string(),
                    m.target_index,
                    m.checkpoint_kind.name(),
                    m.confusion.classes,
                    counts,
                    int(path, "scan count", m.scans)?
                ],
            )
            .map_err(sql(path, "cannot record a score"))?;
        }
    }
    Ok(())
}

/// `value` as SQLite's integer, or an error naming it.
fn int(path: &Path, what: &'static str, value: u64) -> Result<i64, StoreError> {
    i64::try_from(value).map_err(|_| StoreError::TooLarge { path: path.to_owned(), what, value })
}

/// A Unix time in milliseconds as UTC text, `YYYY-MM-DDTHH:MM:SSZ` (RFC 3339).
#[must_use]
pub fn utc_text(unix_ms: u64) -> String {
    let secs = unix_ms / 1000;
    let (days, rest) = (secs / 86_400, secs % 86_400);
    let (year, month, day) = civil_from_days(days);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

/// The proleptic Gregorian date `days` after 1970-01-01 (Howard Hinnant's `civil_from_days`,
/// for days since the epoch that are not negative).
fn civil_from_days(days: u64) -> (u64, u64, u64) {
    let z = days + 719_468;
    let era = z / 146_097;
    let doe = z % 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + u64::from(month <= 2);
    (year, month, day)
}
