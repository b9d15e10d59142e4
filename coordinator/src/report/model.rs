//! The report's data model, pure: a sweep's runs grouped over seeds with their scores
//! ([`collect`]: [`Collected`]), and the filled table every view renders ([`Report`]: rows of
//! [`Cell`]s with mean ± sample std over seeds and the published value beside them). The table
//! layouts that fill a [`Report`] are in [`super::table`]; text, Markdown, CSV and JSON in
//! [`super::render`]; charts in [`super::charts`]. No I/O, no clock.
//!
//! Runs that differ only in their seed form one group. Each target's scoring rule comes from its
//! typed domain (SemanticPOSS and its synthetic twin score SemanticPOSS's classes). Each run is
//! reported by the checkpoint `report.checkpoint` asks for: `best` (the default) takes the
//! best-validated checkpoint's scores where the run has one (the final checkpoint's when that
//! scored best), and the final checkpoint's where the run was not validated; `final` always
//! takes the final checkpoint's.

use std::collections::HashMap;

use evaluator::{Confusion, DomainScore, ScoringRule};
use lidar::source::dataset_of;
use protocol::run::{Branch, Domain, Method, NoiseKind, PolarMixVariant};
use protocol::{CheckpointKind, Id};
use serde::Serialize;

use super::paper::{Recipe, letter_of};
use crate::scheduler::{RunStatus, Snapshot};
use spec::schema::{KEYS, Key, values_of};
use spec::{Column, Layout, Sweep};

/// One of our target domains.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Target {
    /// The domain's name in the sweep file.
    pub name: String,
    /// The paper's letter for it, if it has one.
    pub letter: Option<char>,
    /// How it is scored (from its typed domain, not its name).
    #[serde(skip)]
    pub rule: ScoringRule,
}

/// The scores of one run of a row.
#[derive(Clone, Debug, PartialEq)]
pub struct RunScores {
    /// The run.
    pub id: Id,
    /// Its training seed.
    pub seed: u64,
    /// Its status in the store.
    pub status: RunStatus,
    /// The checkpoint its scores are of.
    pub checkpoint: CheckpointKind,
    /// Per target (in the sweep's order): the score, if stored and readable.
    pub scores: Vec<Option<DomainScore>>,
}

/// Runs that differ only in their seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Group {
    /// The values of the report's group columns.
    pub values: Vec<String>,
    /// The run's label (the same for every seed).
    pub label: String,
    /// Method, noise ratio and switches, for the paper lookup and the charts.
    pub recipe: Recipe,
    /// Whether the row is one the paper could have measured: symmetric noise and no diagnostic
    /// setting (`polarmix_variant: clean-paste` reads the clean labels). Only such rows are set
    /// beside published values and tested for the paper's claims.
    pub comparable: bool,
    /// Whether the row is the `polarmix_variant: clean-paste` diagnostic (one reason a row is
    /// not comparable; the table says so in a note).
    pub diagnostic: bool,
    /// Every resolved key outside the recipe and the noise kind (model, schedule, data, loss
    /// weights...), by name, as sweep files write it: rows are compared only within a setting.
    pub setting: Vec<(&'static str, String)>,
    /// Its runs, in grid order.
    pub runs: Vec<RunScores>,
}

/// A sweep's runs grouped over seeds, with their scores.
#[derive(Clone, Debug, PartialEq)]
pub struct Collected {
    /// The sweep's name.
    pub sweep: String,
    /// The layout asked for.
    pub layout: Layout,
    /// The group columns' names.
    pub columns: Vec<String>,
    /// The source domain's name.
    pub source: String,
    /// The targets.
    pub targets: Vec<Target>,
    /// The rows, in grid order of their first run.
    pub groups: Vec<Group>,
    /// The checkpoint the report asks for.
    pub checkpoint: CheckpointKind,
    /// Problems met while reading the scores (a bad matrix), for the notes.
    pub problems: Vec<String>,
}

/// Groups the sweep's runs over seeds and scores their stored confusion matrices.
#[must_use]
pub fn collect(sweep: &Sweep, snapshot: &Snapshot) -> Collected {
    let report = sweep.report();
    let targets: Vec<Target> = sweep
        .targets()
        .iter()
        .map(|t| Target {
            name: t.name().to_string(),
            letter: Some(letter_of(t)),
            rule: rule_of(t),
        })
        .collect();
    let status: HashMap<Id, RunStatus> = snapshot.runs.iter().map(|r| (r.id, r.status)).collect();
    // Which stored scores stand for each run's reported checkpoint.
    let scored_as: HashMap<Id, CheckpointKind> = snapshot
        .runs
        .iter()
        .map(|r| {
            let best = report.checkpoint == CheckpointKind::Best && r.distinct_best().is_some();
            let kind = if best { CheckpointKind::Best } else { CheckpointKind::Final };
            (r.id, kind)
        })
        .collect();
    let mut metrics = HashMap::new();
    for m in &snapshot.metrics {
        metrics.insert((m.run, m.target_index, m.checkpoint_kind), &m.confusion);
    }
    let mut problems = Vec::new();
    let mut groups: Vec<Group> = Vec::new();
    let mut by_key: HashMap<String, usize> = HashMap::new();
    for run in sweep.runs() {
        let id = Id::from(run.id);
        let kind = scored_as.get(&id).copied().unwrap_or(CheckpointKind::Final);
        let scores = run
            .spec
            .targets
            .iter()
            .enumerate()
            .map(|(t, target)| {
                let matrix = metrics.get(&(id, t as u32, kind))?;
                match Confusion::from_wire(matrix) {
                    Ok(c) => Some(c.score(rule_of(target))),
                    Err(e) => {
                        problems.push(format!("run {id} on {}: {e}", target.name()));
                        None
                    }
                }
            })
            .collect();
        let scores = RunScores {
            id,
            seed: run.spec.seed,
            status: status.get(&id).copied().unwrap_or(RunStatus::Pending),
            checkpoint: kind,
            scores,
        };
        let mut key_spec = run.spec.clone();
        key_spec.seed = 0;
        // The resolved config without its seed; serialising a RunSpec cannot fail.
        let key = serde_json::to_string(&key_spec).unwrap_or_default() + &run.label;
        if let Some(&g) = by_key.get(&key) {
            groups[g].runs.push(scores);
            continue;
        }
        let values = values_of(&run.spec);
        let shown = report
            .columns
            .iter()
            .map(|c| match c {
                Column::Label => run.label.clone(),
                Column::Key(k) => KEYS[*k as usize].show(values[*k as usize]),
            })
            .collect();
        let c = &run.spec.components;
        let diagnostic = c.polarmix_variant == PolarMixVariant::CleanPaste;
        by_key.insert(key, groups.len());
        groups.push(Group {
            values: shown,
            label: run.label.clone(),
            recipe: Recipe {
                method: run.spec.method,
                noise: run.spec.noise.ratio,
                polarmix: c.polarmix,
                npn: c.npn,
                branch: c.branch,
            },
            comparable: run.spec.noise.kind == NoiseKind::Symmetric && !diagnostic,
            diagnostic,
            setting: setting_of(&values),
            runs: vec![scores],
        });
    }
    Collected {
        sweep: sweep.name().to_string(),
        layout: report.layout,
        columns: report.columns.iter().map(|c| c.name().to_string()).collect(),
        source: sweep.source().name().to_string(),
        targets,
        groups,
        checkpoint: report.checkpoint,
        problems,
    }
}

/// The keys a [`Recipe`] or [`Group::symmetric`] already holds.
const RECIPE_KEYS: [Key; 6] =
    [Key::Method, Key::Polarmix, Key::Npn, Key::Branch, Key::NoiseKind, Key::NoiseRatio];

/// Every other key's value, by name.
fn setting_of(values: &spec::schema::Values) -> Vec<(&'static str, String)> {
    KEYS.iter()
        .filter(|def| !RECIPE_KEYS.contains(&def.key))
        .map(|def| (def.name, def.show(values[def.key as usize])))
        .collect()
}

/// The report's sentence on which checkpoint its scores are of.
#[must_use]
pub fn checkpoint_note(c: &Collected) -> String {
    let runs: Vec<&RunScores> = c.groups.iter().flat_map(|g| &g.runs).collect();
    let best = runs.iter().filter(|r| r.checkpoint == CheckpointKind::Best).count();
    match c.checkpoint {
        CheckpointKind::Final => {
            "Scores are of each run's final checkpoint (report.checkpoint: final).".to_string()
        }
        CheckpointKind::Best => format!(
            "Scores are of each run's best checkpoint on the source's validation split \
             (report.checkpoint: best, the released protocol): {best} of {} run(s) had a best \
             checkpoint other than their final one; the others report their final checkpoint \
             (it scored best, or the run was not validated: eval_every: 0).",
            runs.len()
        ),
    }
}

/// The scoring rule of a target domain: SemanticPOSS's rules for SemanticPOSS and its twin.
#[must_use]
pub fn rule_of(target: &Domain) -> ScoringRule {
    ScoringRule::of(dataset_of(target))
}

/// One cell: our mean ± sample std over the seeds that have a value, and the paper's value.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cell {
    /// Mean over seeds, in % (`None`: no seed has a value).
    pub mean: Option<f64>,
    /// Sample standard deviation over seeds (`None` below two values).
    pub std: Option<f64>,
    /// Seeds with a value.
    pub n: usize,
    /// The published value, in %, where the configuration matches.
    pub paper: Option<f64>,
    /// `mean - paper`.
    pub delta: Option<f64>,
    /// False where the domain does not score this class (SemanticPOSS): not a missing value.
    pub scored: bool,
}

impl Cell {
    /// The cell of `values` beside the published `paper`.
    #[must_use]
    pub fn of(values: &[f64], paper: Option<f64>) -> Cell {
        let (mean, std) = mean_std(values);
        Cell {
            mean,
            std,
            n: values.len(),
            paper,
            delta: mean.zip(paper).map(|(m, p)| m - p),
            scored: true,
        }
    }

    /// A class the domain does not score.
    pub(super) fn unscored() -> Cell {
        Cell { mean: None, std: None, n: 0, paper: None, delta: None, scored: false }
    }
}

pub use super::stats::mean_std;

/// One row of a table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    /// The values of the group columns.
    pub groups: Vec<String>,
    /// Runs in the row (one per seed).
    pub runs: usize,
    /// Their seeds.
    pub seeds: Vec<u64>,
    /// The published row it is compared with, by its name in the paper.
    pub paper_row: Option<String>,
    /// One cell per value column.
    pub cells: Vec<Cell>,
}

/// A report: one of the paper's tables filled with a sweep's numbers.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    /// The sweep's name.
    pub sweep: String,
    /// `table1` .. `table4`.
    pub layout: String,
    /// The table's caption.
    pub title: String,
    /// What the published and our numbers were measured on.
    pub provenance: String,
    /// Source domain.
    pub source: String,
    /// Target domains.
    pub targets: Vec<Target>,
    /// Names of the group columns (the row keys).
    pub group_columns: Vec<String>,
    /// Names of the value columns.
    pub value_columns: Vec<String>,
    /// The rows.
    pub rows: Vec<Row>,
    /// Footnotes: definitions, missing values, caveats.
    pub notes: Vec<String>,
    /// The paper's findings tested on the sweep's runs (filled from the store by
    /// [`super::generate`]; empty when the sweep has the runs for none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub claims: Vec<super::verdict::Claim>,
}

/// A method and its switches as a series name for charts: the method, and the switches that
/// vary among the rows of that method.
#[must_use]
pub fn series_name(groups: &[Group], g: &Group) -> String {
    let same: Vec<&Group> = groups.iter().filter(|o| o.recipe.method == g.recipe.method).collect();
    let mut name = g.recipe.method.name().to_string();
    if same.iter().any(|o| o.recipe.polarmix != g.recipe.polarmix) {
        name += if g.recipe.polarmix { " +PolarMix" } else { " -PolarMix" };
    }
    if same.iter().any(|o| o.recipe.npn != g.recipe.npn) && g.recipe.method != Method::Npn {
        name += if g.recipe.npn { " +NPN" } else { " -NPN" };
    }
    if same.iter().any(|o| o.recipe.branch != g.recipe.branch) && g.recipe.branch != Branch::None {
        name += &format!(" {} branch", g.recipe.branch.name());
    }
    name
}
