//! TensorBoard event files of a sweep, under `<run dir>/tensorboard/<label>/seed<N>/`, written
//! by the coordinator as results arrive, so `tensorboard --logdir runs/<name>/tensorboard`
//! shows a sweep while it runs:
//!
//! | tag | step | value |
//! |---|---|---|
//! | `train/loss/<term>` | training step | each loss term the trainer reports (`total` too) |
//! | `train/lr` | training step | learning rate |
//! | `val/miou` | step it was scored at | source-validation mIoU (clean labels), in % |
//! | `eval/<kind>/<target>` | the checkpoint's step | a target's mIoU, in % (`kind`: final or best) |
//! | `eval/<kind>/AM`, `eval/<kind>/HM` | the checkpoint's step | their means over targets, once all are scored |
//!
//! The store is the truth and these files are derived from it: a coordinator that starts writes
//! them anew from the store ([`Mirror::rewrite`]), then appends what each step stores. Their
//! failure never stops a sweep: the first one is logged and the mirror stops writing.

pub mod events;

use std::collections::{BTreeMap, HashMap};
use std::io;
use std::path::{Path, PathBuf};

use evaluator::{Confusion, means};
use protocol::run::Domain;
use protocol::{CheckpointKind, Id, ValidationScore};

use crate::scheduler::{Record, Snapshot, StoredMetric};
use crate::store::CurvePoint;
use events::EventWriter;

/// The folder under the run directory.
pub const DIR_NAME: &str = "tensorboard";

/// One run's folder and targets.
#[derive(Clone, Debug)]
struct RunInfo {
    dir: PathBuf,
    targets: Vec<Domain>,
}

/// Writes a sweep's event files.
pub struct Mirror {
    root: PathBuf,
    runs: HashMap<Id, RunInfo>,
    writers: HashMap<Id, EventWriter>,
    /// mIoU (%) of each scored target, by run and checkpoint kind, until all are in.
    scored: HashMap<(Id, CheckpointKind), BTreeMap<u32, f64>>,
    /// Steps of each run's checkpoints, from its `Trained` record, for the eval tags' step.
    steps: HashMap<(Id, CheckpointKind), u64>,
    broken: bool,
}

/// A label as a folder name: path separators and control characters become `_`.
fn folder_name(label: &str) -> String {
    let name: String = label
        .chars()
        .map(|c| if c == '/' || c == '\\' || c.is_control() { '_' } else { c })
        .collect();
    match name.trim() {
        "" | "." | ".." => String::new(),
        trimmed => trimmed.to_string(),
    }
}

fn kind_name(kind: CheckpointKind) -> &'static str {
    match kind {
        CheckpointKind::Final => "final",
        CheckpointKind::Best => "best",
    }
}

impl Mirror {
    /// The mirror of `runs` under `run_dir/tensorboard`. A run's folder is `<label>/seed<N>`
    /// (its short id instead of the label when it has none, and the id appended where two runs
    /// would share a folder).
    pub fn new(run_dir: &Path, runs: &[spec::Run]) -> Mirror {
        let root = run_dir.join(DIR_NAME);
        let name_of = |r: &spec::Run| {
            let label = folder_name(&r.label);
            let label = if label.is_empty() { spec::select::short_id(r) } else { label };
            PathBuf::from(label).join(format!("seed{}", r.spec.seed))
        };
        let mut count: HashMap<PathBuf, usize> = HashMap::new();
        for r in runs {
            *count.entry(name_of(r)).or_default() += 1;
        }
        let runs = runs
            .iter()
            .map(|r| {
                let mut name = name_of(r);
                if count[&name] > 1 {
                    name.set_file_name(format!(
                        "seed{}-{}",
                        r.spec.seed,
                        spec::select::short_id(r)
                    ));
                }
                let info = RunInfo { dir: root.join(name), targets: r.spec.targets.clone() };
                (Id::from(r.id), info)
            })
            .collect();
        Mirror {
            root,
            runs,
            writers: HashMap::new(),
            scored: HashMap::new(),
            steps: HashMap::new(),
            broken: false,
        }
    }

    /// Where the files go.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Removes the files of an earlier coordinator and writes everything the store holds.
    pub fn rewrite(
        &mut self,
        snapshot: &Snapshot,
        curves: &[CurvePoint],
        validation: &[(Id, ValidationScore)],
    ) {
        self.writers.clear();
        if self.root.exists()
            && let Err(e) = std::fs::remove_dir_all(&self.root)
        {
            self.fail(&io::Error::new(e.kind(), format!("{}: {e}", self.root.display())));
            return;
        }
        self.curves(curves);
        let steps = |r: &crate::scheduler::StoredRun| {
            [
                r.final_checkpoint.map(|c| (CheckpointKind::Final, c.step)),
                r.best_checkpoint.map(|c| (CheckpointKind::Best, c.step)),
            ]
        };
        for run in &snapshot.runs {
            for (kind, step) in steps(run).into_iter().flatten() {
                self.steps.insert((run.id, kind), step);
            }
        }
        for (run, scores) in group(validation) {
            self.validation(run, &scores);
        }
        for metric in &snapshot.metrics {
            self.metric(metric);
        }
        self.flush();
    }

    /// Appends training-curve points.
    pub fn curves(&mut self, points: &[CurvePoint]) {
        let now = events::now();
        for p in points {
            let mut values: Vec<(String, f32)> =
                p.losses.iter().map(|(n, v)| (format!("train/loss/{n}"), *v as f32)).collect();
            values.push(("train/lr".into(), p.lr as f32));
            self.write(p.run, p.step, now, &values);
        }
    }

    /// Appends what a stored record adds: validation scores and steps of a trained run, a
    /// target's score (and AM and HM once every target of that checkpoint is scored).
    pub fn record(&mut self, record: &Record) {
        match record {
            Record::Trained { run, checkpoint, best, validation } => {
                self.steps.insert((*run, CheckpointKind::Final), checkpoint.step);
                if let Some(b) = best {
                    self.steps.insert((*run, CheckpointKind::Best), b.step);
                }
                self.validation(*run, validation);
            }
            Record::Metric(m) => self.metric(m),
            _ => {}
        }
    }

    fn validation(&mut self, run: Id, scores: &[ValidationScore]) {
        let now = events::now();
        for v in scores {
            self.write(run, v.step, now, &[("val/miou".into(), (100.0 * v.miou) as f32)]);
        }
    }

    fn metric(&mut self, m: &StoredMetric) {
        let Some(info) = self.runs.get(&m.run) else { return };
        let Some(target) = info.targets.get(m.target_index as usize).cloned() else { return };
        let count = info.targets.len();
        let Ok(confusion) = Confusion::from_wire(&m.confusion) else { return };
        let miou = 100.0 * confusion.score(crate::report::model::rule_of(&target)).miou;
        let kind = kind_name(m.checkpoint_kind);
        let step = self.steps.get(&(m.run, m.checkpoint_kind)).copied().unwrap_or(0);
        let mut values = vec![(format!("eval/{kind}/{}", target.name()), miou as f32)];
        let scored = self.scored.entry((m.run, m.checkpoint_kind)).or_default();
        scored.insert(m.target_index, miou);
        if scored.len() == count {
            let all: Vec<f64> = scored.values().copied().collect();
            if let Some(mean) = means(&all) {
                values.push((format!("eval/{kind}/AM"), mean.am as f32));
                values.push((format!("eval/{kind}/HM"), mean.hm as f32));
            }
        }
        self.write(m.run, step, events::now(), &values);
    }

    fn write(&mut self, run: Id, step: u64, wall_time: f64, values: &[(String, f32)]) {
        if self.broken {
            return;
        }
        let Some(info) = self.runs.get(&run) else { return };
        let result = (|| -> io::Result<()> {
            let writer = match self.writers.entry(run) {
                std::collections::hash_map::Entry::Occupied(w) => w.into_mut(),
                std::collections::hash_map::Entry::Vacant(slot) => {
                    slot.insert(EventWriter::create(&info.dir, wall_time)?)
                }
            };
            let values: Vec<(&str, f32)> = values.iter().map(|(t, v)| (t.as_str(), *v)).collect();
            writer.write_scalars(i64::try_from(step).unwrap_or(i64::MAX), wall_time, &values)
        })();
        if let Err(e) = result {
            self.fail(&e);
        }
    }

    /// Makes what was written visible to a running TensorBoard.
    pub fn flush(&mut self) {
        let mut failed = None;
        for writer in self.writers.values_mut() {
            if let Err(e) = writer.flush() {
                failed = Some(e);
            }
        }
        if let Some(e) = failed {
            self.fail(&e);
        }
    }

    fn fail(&mut self, e: &io::Error) {
        if !self.broken {
            tracing::warn!(kind = "tensorboard", "TensorBoard files are no longer written: {e}");
        }
        self.broken = true;
        self.writers.clear();
    }
}

/// Validation scores grouped by run, in step order.
fn group(validation: &[(Id, ValidationScore)]) -> Vec<(Id, Vec<ValidationScore>)> {
    let mut by_run: BTreeMap<Id, Vec<ValidationScore>> = BTreeMap::new();
    for (run, v) in validation {
        by_run.entry(*run).or_default().push(*v);
    }
    by_run.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use evaluator::ScoringRule;
    use protocol::{CheckpointRef, ConfusionMatrix, Sha256};

    const SWEEP: &str = "
name: tb
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
axes:
  - cases:
      - {label: a/b, noise.ratio: 0.0}
      - {label: a/b, noise.ratio: 0.5}
      - {noise.ratio: 0.2}
seeds: [0]
";

    fn runs() -> Vec<spec::Run> {
        spec::parse(SWEEP).expect("parses").runs().collect()
    }

    /// (tag, step, value) of every scalar in every file under `dir`, by decoding the records.
    fn scalars(dir: &Path) -> Vec<(String, u64, f32)> {
        fn varint(b: &mut &[u8]) -> u64 {
            let mut v = 0;
            for shift in (0..).step_by(7) {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7f) << shift;
                if byte < 0x80 {
                    break;
                }
            }
            v
        }
        // Fields of one message: (number, wire type, payload of length-delimited or fixed).
        fn fields(mut b: &[u8]) -> Vec<(u64, Vec<u8>, u64)> {
            let mut out = Vec::new();
            while !b.is_empty() {
                let key = varint(&mut b);
                let (bytes, n) = match key & 7 {
                    0 => (Vec::new(), varint(&mut b)),
                    1 => {
                        let (x, rest) = b.split_at(8);
                        b = rest;
                        (x.to_vec(), 0)
                    }
                    2 => {
                        let len = varint(&mut b) as usize;
                        let (x, rest) = b.split_at(len);
                        b = rest;
                        (x.to_vec(), 0)
                    }
                    5 => {
                        let (x, rest) = b.split_at(4);
                        b = rest;
                        (x.to_vec(), 0)
                    }
                    w => panic!("wire type {w}"),
                };
                out.push((key >> 3, bytes, n));
            }
            out
        }
        let mut out = Vec::new();
        for file in walk(dir) {
            let bytes = std::fs::read(&file).unwrap();
            for record in events::tests::parse_records(&bytes).unwrap() {
                let event = fields(&record);
                let step = event.iter().find(|f| f.0 == 2).map_or(0, |f| f.2);
                for (_, summary, _) in event.iter().filter(|f| f.0 == 5) {
                    for (_, value, _) in fields(summary) {
                        let v = fields(&value);
                        let tag = String::from_utf8(v[0].1.clone()).unwrap();
                        let x = f32::from_le_bytes(v[1].1.clone().try_into().unwrap());
                        out.push((tag, step, x));
                    }
                }
            }
        }
        out.sort_by(|a, b| (&a.0, a.1).cmp(&(&b.0, b.1)));
        out
    }

    fn walk(dir: &Path) -> Vec<PathBuf> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).into_iter().flatten() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                files.extend(walk(&path));
            } else {
                files.push(path);
            }
        }
        files
    }

    /// A confusion matrix whose mIoU under the all-classes rule is `hits` of 10 classes right.
    fn confusion(hits: u32) -> ConfusionMatrix {
        let mut counts = vec![0u64; 100];
        for c in 0..10usize {
            // Class c is all right (IoU 1) when c < hits, else all wrong (IoU 0).
            let p = if (c as u32) < hits { c } else { (c + 1) % 10 };
            counts[c * 10 + p] = 10;
        }
        ConfusionMatrix { classes: 10, counts }
    }

    #[test]
    fn folders_are_label_and_seed_with_the_id_where_two_would_share_one() {
        let runs = runs();
        let m = Mirror::new(Path::new("/r"), &runs);
        let dir = |i: usize| m.runs[&Id::from(runs[i].id)].dir.clone();
        let id = |i: usize| spec::select::short_id(&runs[i]);
        assert_eq!(dir(0), Path::new(&format!("/r/tensorboard/a_b/seed0-{}", id(0))));
        assert_eq!(dir(1), Path::new(&format!("/r/tensorboard/a_b/seed0-{}", id(1))));
        assert_eq!(dir(2), Path::new(&format!("/r/tensorboard/{}/seed0", id(2))));
    }

    #[test]
    fn curves_validation_and_scores_are_written_and_rewritten_once_from_the_store() {
        let tmp = tempfile::tempdir().unwrap();
        let runs = runs();
        let run = Id::from(runs[2].id);
        let mut m = Mirror::new(tmp.path(), &runs);
        let point = |step| CurvePoint {
            run,
            step,
            lr: 0.5,
            losses: vec![("wce".into(), 2.0), ("total".into(), 3.0)],
        };
        m.curves(&[point(1), point(2)]);
        let reference = |step| CheckpointRef { hash: Sha256([7; 32]), step, size: 1 };
        let validation = vec![ValidationScore { step: 2, miou: 0.25 }];
        m.record(&Record::Trained {
            run,
            checkpoint: reference(2),
            best: None,
            validation: validation.clone(),
        });
        let metric = |target_index, hits| StoredMetric {
            run,
            target_index,
            checkpoint_kind: CheckpointKind::Final,
            confusion: confusion(hits),
            scans: 1,
        };
        m.record(&Record::Metric(metric(0, 5)));
        m.flush();
        let first = scalars(tmp.path());
        assert!(!first.iter().any(|s| s.0.ends_with("/AM")), "AM waits for every target");
        m.record(&Record::Metric(metric(1, 2)));
        m.flush();
        let all = scalars(tmp.path());
        // The targets' mIoU as the evaluator scores them; AM and HM by hand from those.
        let score = |hits, dataset| {
            let c = Confusion::from_wire(&confusion(hits)).unwrap();
            (100.0 * c.score(ScoringRule::of(dataset)).miou) as f32
        };
        let (k, p) =
            (score(5, lidar::Dataset::SemanticKitti), score(2, lidar::Dataset::SemanticPoss));
        assert!(k > 0.0 && p > 0.0 && k != p);
        let want = [
            ("eval/final/AM", 2, (k + p) / 2.0),
            ("eval/final/HM", 2, 2.0 * k * p / (k + p)),
            ("eval/final/synthetic-kitti", 2, k),
            ("eval/final/synthetic-poss", 2, p),
            ("train/loss/total", 1, 3.0),
            ("train/loss/total", 2, 3.0),
            ("train/loss/wce", 1, 2.0),
            ("train/loss/wce", 2, 2.0),
            ("train/lr", 1, 0.5),
            ("train/lr", 2, 0.5),
            ("val/miou", 2, 25.0),
        ];
        let got: Vec<(&str, u64, f32)> = all.iter().map(|(t, s, v)| (t.as_str(), *s, *v)).collect();
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert_eq!((g.0, g.1), (w.0, w.1));
            assert!((g.2 - w.2).abs() < 1e-4, "{g:?} vs {w:?}");
        }

        // A new coordinator writes the same scalars from the store, once, in a new file.
        let snapshot = Snapshot {
            runs: vec![crate::scheduler::StoredRun {
                id: run,
                status: crate::scheduler::RunStatus::Done,
                final_checkpoint: Some(reference(2)),
                best_checkpoint: None,
            }],
            attempts: Vec::new(),
            checkpoints: Vec::new(),
            metrics: vec![metric(0, 5), metric(1, 2)],
        };
        let mut again = Mirror::new(tmp.path(), &runs);
        again.rewrite(&snapshot, &[point(1), point(2)], &[(run, validation[0])]);
        assert_eq!(scalars(tmp.path()), all);
        assert_eq!(walk(tmp.path()).len(), 1, "the old file is gone");
    }
}
