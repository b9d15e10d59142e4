//! `sweep export`: a sweep's store as flat tables for other tools (pandas, R, a spreadsheet,
//! `jq`), pure: the sweep and what the store holds in, rows and their text out.
//!
//! - `runs`: one row per run: id, index, label, seed, status, method, noise, switches, the final
//!   and the best checkpoint's step.
//! - `scores`: one row per run, target and scored checkpoint: mIoU and each class's IoU (empty
//!   where the target's rule does not score the class), all in [0, 1], by the report's rules.
//! - `curves`: one row per run, step and term: the learning rate and each loss term.
//! - `validation`: one row per run and validation step: the source-validation mIoU.
//!
//! Each table is CSV with a header (RFC 4180 quoting) or JSON Lines (one object per line).

use std::collections::HashMap;
use std::fmt::Write as _;

use evaluator::Confusion;
use protocol::{Id, ValidationScore};
use serde::Serialize;
use spec::schema::{KEYS, Key, values_of};
use spec::{Run, Sweep};

use super::model::rule_of;
use super::render::csv_field;
use crate::scheduler::{RunStatus, Snapshot};
use crate::store::{CurvePoint, HistoryRow};

/// One run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRow {
    /// The run id.
    pub run: String,
    /// Its index in the sweep.
    pub index: u64,
    /// The run's label.
    pub label: String,
    /// Its training seed.
    pub seed: u64,
    /// Its status in the store.
    pub status: &'static str,
    /// The method.
    pub method: String,
    /// The noise kind.
    pub noise_kind: String,
    /// The noise ratio.
    pub noise_ratio: String,
    /// Whether PolarMix is on.
    pub polarmix: String,
    /// Whether NPN is on.
    pub npn: String,
    /// The consistency branch.
    pub branch: String,
    /// The final checkpoint's step, once trained.
    pub final_step: Option<u64>,
    /// The best-validated checkpoint's step, if validated.
    pub best_step: Option<u64>,
}

/// One run on one target with one checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScoreRow {
    /// The run id.
    pub run: String,
    /// The run's label.
    pub label: String,
    /// Its training seed.
    pub seed: u64,
    /// The target domain.
    pub target: String,
    /// Which checkpoint was scored: best or final.
    pub checkpoint: &'static str,
    /// Mean IoU, in [0, 1].
    pub miou: f64,
    /// Points scored.
    pub points: u64,
    /// IoU per class, in `lidar::CLASS_NAMES` order (JSON Lines name them).
    #[serde(skip)]
    pub iou: Vec<Option<f64>>,
}

/// An old result of a run trained again: one of its scores then, or its status alone.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HistoryExportRow {
    /// The run id.
    pub run: String,
    /// The run's label.
    pub label: String,
    /// Its training seed.
    pub seed: u64,
    /// When the result was moved to the history, UTC.
    pub archived_at: String,
    /// Why: stale, failed, all or only.
    pub reason: String,
    /// The run's status then.
    pub status: &'static str,
    /// The code that trained it.
    pub software: Option<String>,
    /// Its final checkpoint's step.
    pub final_step: Option<u64>,
    /// The target domain of the score, if it had one.
    pub target: Option<String>,
    /// Which checkpoint was scored.
    pub checkpoint: Option<&'static str>,
    /// Mean IoU, in [0, 1].
    pub miou: Option<f64>,
}

/// One loss term (or `lr`) of one run at one step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CurveRow {
    /// The run id.
    pub run: String,
    /// The run's label.
    pub label: String,
    /// Training steps done.
    pub step: u64,
    /// `lr` or the loss term's name.
    pub name: String,
    /// Its value.
    pub value: f64,
}

/// One source-validation score.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ValidationRow {
    /// The run id.
    pub run: String,
    /// The run's label.
    pub label: String,
    /// Training steps done.
    pub step: u64,
    /// Mean IoU, in [0, 1].
    pub miou: f64,
}

/// Every table of an export.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Tables {
    /// One row per run.
    pub runs: Vec<RunRow>,
    /// One row per run, target and checkpoint.
    pub scores: Vec<ScoreRow>,
    /// One row per run, step and term.
    pub curves: Vec<CurveRow>,
    /// One row per run and validation step.
    pub validation: Vec<ValidationRow>,
    /// One row per old result of a run trained again (`sweep run --rerun`).
    pub history: Vec<HistoryExportRow>,
    /// Scores that could not be read (a bad matrix), named.
    pub problems: Vec<String>,
}

/// The tables of `sweep`'s runs from what the store holds. Rows follow the sweep's run order,
/// then the target order, then steps; runs the store does not know are listed as pending.
#[must_use]
pub fn tables(
    sweep: &Sweep,
    snapshot: &Snapshot,
    curves: &[CurvePoint],
    validation: &[(Id, ValidationScore)],
    history: &[HistoryRow],
) -> Tables {
    let runs: Vec<Run> = sweep.runs().collect();
    let order: HashMap<Id, usize> =
        runs.iter().enumerate().map(|(i, r)| (Id::from(r.id), i)).collect();
    let stored: HashMap<Id, &crate::scheduler::StoredRun> =
        snapshot.runs.iter().map(|r| (r.id, r)).collect();
    let mut out = Tables::default();
    for run in &runs {
        let id = Id::from(run.id);
        let s = stored.get(&id);
        let values = values_of(&run.spec);
        let show = |k: Key| KEYS[k as usize].show(values[k as usize]);
        out.runs.push(RunRow {
            run: id.to_string(),
            index: run.index,
            label: run.label.clone(),
            seed: run.spec.seed,
            status: s.map_or(RunStatus::Pending, |s| s.status).name(),
            method: show(Key::Method),
            noise_kind: show(Key::NoiseKind),
            noise_ratio: show(Key::NoiseRatio),
            polarmix: show(Key::Polarmix),
            npn: show(Key::Npn),
            branch: show(Key::Branch),
            final_step: s.and_then(|s| s.final_checkpoint).map(|c| c.step),
            best_step: s.and_then(|s| s.best_checkpoint).map(|c| c.step),
        });
    }
    let mut metrics: Vec<_> =
        snapshot.metrics.iter().filter(|m| order.contains_key(&m.run)).collect();
    metrics.sort_by_key(|m| (order[&m.run], m.target_index, m.checkpoint_kind.name()));
    for m in metrics {
        let run = &runs[order[&m.run]];
        let Some(target) = run.spec.targets.get(m.target_index as usize) else {
            out.problems.push(format!("run {}: no target {}", m.run, m.target_index));
            continue;
        };
        match Confusion::from_wire(&m.confusion) {
            Ok(c) => {
                let score = c.score(rule_of(target));
                out.scores.push(ScoreRow {
                    run: m.run.to_string(),
                    label: run.label.clone(),
                    seed: run.spec.seed,
                    target: target.name().to_string(),
                    checkpoint: m.checkpoint_kind.name(),
                    miou: score.miou,
                    points: score.points,
                    iou: score.iou.to_vec(),
                });
            }
            Err(e) => out.problems.push(format!("run {} on {}: {e}", m.run, target.name())),
        }
    }
    let label = |id: &Id| order.get(id).map(|&i| runs[i].label.clone());
    let mut points: Vec<&CurvePoint> =
        curves.iter().filter(|p| order.contains_key(&p.run)).collect();
    points.sort_by_key(|p| (order[&p.run], p.step));
    for p in points {
        let label = label(&p.run).unwrap_or_default();
        let terms =
            std::iter::once(("lr", p.lr)).chain(p.losses.iter().map(|(n, v)| (n.as_str(), *v)));
        for (name, value) in terms {
            out.curves.push(CurveRow {
                run: p.run.to_string(),
                label: label.clone(),
                step: p.step,
                name: name.to_string(),
                value,
            });
        }
    }
    let mut scores: Vec<&(Id, ValidationScore)> =
        validation.iter().filter(|(r, _)| order.contains_key(r)).collect();
    scores.sort_by_key(|(r, v)| (order[r], v.step));
    for (run, v) in scores {
        out.validation.push(ValidationRow {
            run: run.to_string(),
            label: label(run).unwrap_or_default(),
            step: v.step,
            miou: v.miou,
        });
    }
    for h in history {
        let Some(&i) = order.get(&h.run) else { continue };
        let run = &runs[i];
        let scored = h.score.as_ref().and_then(|m| {
            let target = run.spec.targets.get(m.target_index as usize)?;
            let miou = Confusion::from_wire(&m.confusion).ok()?.score(rule_of(target)).miou;
            Some((target.name().to_string(), m.checkpoint_kind.name(), miou))
        });
        out.history.push(HistoryExportRow {
            run: h.run.to_string(),
            label: run.label.clone(),
            seed: run.spec.seed,
            archived_at: crate::store::utc_text(h.archived_wall_ms),
            reason: h.reason.clone(),
            status: h.status.name(),
            software: h.software.clone(),
            final_step: h.final_step,
            target: scored.as_ref().map(|s| s.0.clone()),
            checkpoint: scored.as_ref().map(|s| s.1),
            miou: scored.map(|s| s.2),
        });
    }
    out
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map_or_else(String::new, |v| v.to_string())
}

fn csv_lines(header: &[String], rows: impl Iterator<Item = Vec<String>>) -> String {
    let mut out = String::new();
    let line = |cells: &[String], out: &mut String| {
        let cells: Vec<String> = cells.iter().map(|c| csv_field(c)).collect();
        let _ = writeln!(out, "{}", cells.join(","));
    };
    line(header, &mut out);
    for row in rows {
        line(&row, &mut out);
    }
    out
}

fn strings(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| (*s).to_owned()).collect()
}

impl Tables {
    /// The table names, in the order files are written.
    pub const NAMES: [&'static str; 5] = ["runs", "scores", "curves", "validation", "history"];

    /// Table `name` as CSV with a header line.
    #[must_use]
    pub fn csv(&self, name: &str) -> String {
        match name {
            "runs" => csv_lines(
                &strings(&[
                    "run",
                    "index",
                    "label",
                    "seed",
                    "status",
                    "method",
                    "noise_kind",
                    "noise_ratio",
                    "polarmix",
                    "npn",
                    "branch",
                    "final_step",
                    "best_step",
                ]),
                self.runs.iter().map(|r| {
                    vec![
                        r.run.clone(),
                        r.index.to_string(),
                        r.label.clone(),
                        r.seed.to_string(),
                        r.status.to_owned(),
                        r.method.clone(),
                        r.noise_kind.clone(),
                        r.noise_ratio.clone(),
                        r.polarmix.clone(),
                        r.npn.clone(),
                        r.branch.clone(),
                        opt(r.final_step),
                        opt(r.best_step),
                    ]
                }),
            ),
            "scores" => {
                let mut header =
                    strings(&["run", "label", "seed", "target", "checkpoint", "miou", "points"]);
                header.extend(lidar::CLASS_NAMES.iter().map(|c| format!("iou_{c}")));
                csv_lines(
                    &header,
                    self.scores.iter().map(|s| {
                        let mut row = vec![
                            s.run.clone(),
                            s.label.clone(),
                            s.seed.to_string(),
                            s.target.clone(),
                            s.checkpoint.to_owned(),
                            s.miou.to_string(),
                            s.points.to_string(),
                        ];
                        row.extend(s.iou.iter().map(|v| opt(*v)));
                        row
                    }),
                )
            }
            "curves" => csv_lines(
                &strings(&["run", "label", "step", "name", "value"]),
                self.curves.iter().map(|c| {
                    vec![
                        c.run.clone(),
                        c.label.clone(),
                        c.step.to_string(),
                        c.name.clone(),
                        c.value.to_string(),
                    ]
                }),
            ),
            "validation" => csv_lines(
                &strings(&["run", "label", "step", "miou"]),
                self.validation.iter().map(|v| {
                    vec![v.run.clone(), v.label.clone(), v.step.to_string(), v.miou.to_string()]
                }),
            ),
            "history" => csv_lines(
                &strings(&[
                    "run",
                    "label",
                    "seed",
                    "archived_at",
                    "reason",
                    "status",
                    "software",
                    "final_step",
                    "target",
                    "checkpoint",
                    "miou",
                ]),
                self.history.iter().map(|h| {
                    vec![
                        h.run.clone(),
                        h.label.clone(),
                        h.seed.to_string(),
                        h.archived_at.clone(),
                        h.reason.clone(),
                        h.status.to_owned(),
                        opt(h.software.clone()),
                        opt(h.final_step),
                        opt(h.target.clone()),
                        opt(h.checkpoint),
                        opt(h.miou),
                    ]
                }),
            ),
            _ => String::new(),
        }
    }

    /// Table `name` as JSON Lines: one object per row (a score's `iou` maps class to IoU).
    #[must_use]
    pub fn jsonl(&self, name: &str) -> String {
        fn lines<T: Serialize>(rows: &[T]) -> String {
            let mut out = String::new();
            for row in rows {
                // Rows of plain fields always serialise.
                out.push_str(&serde_json::to_string(row).unwrap_or_default());
                out.push('\n');
            }
            out
        }
        match name {
            "runs" => lines(&self.runs),
            "scores" => {
                #[derive(Serialize)]
                struct Named<'a> {
                    #[serde(flatten)]
                    row: &'a ScoreRow,
                    iou: serde_json::Map<String, serde_json::Value>,
                }
                let named: Vec<Named<'_>> = self
                    .scores
                    .iter()
                    .map(|row| Named {
                        row,
                        iou: lidar::CLASS_NAMES
                            .iter()
                            .zip(&row.iou)
                            .map(|(c, v)| ((*c).to_owned(), serde_json::json!(v)))
                            .collect(),
                    })
                    .collect();
                lines(&named)
            }
            "curves" => lines(&self.curves),
            "validation" => lines(&self.validation),
            "history" => lines(&self.history),
            _ => String::new(),
        }
    }
}
