//! The pure core of a report: from a sweep and its store's snapshot to the paper's table in the
//! layout the sweep asks for, with mean ± sample std over seeds and the published value and
//! delta beside each cell whose configuration the paper has. No I/O, no clock.
//!
//! Runs that differ only in their seed form one row. AM and HM are computed per seed from that
//! seed's per-domain mIoU, then averaged over seeds like every other cell; they are always
//! recomputed, never read from anywhere, over K and N (the paper's definition in most rows) and
//! over every target.

use std::collections::HashMap;

use evaluator::{Confusion, DomainScore, ScoringRule};
use protocol::Id;
use protocol::run::{Branch, Method, NoiseKind};
use serde::Serialize;

use super::paper::{Letter, Paper, PaperRow, PaperTable, Recipe, letter_of};
use crate::scheduler::{RunStatus, Snapshot};
use crate::spec::schema::{KEYS, values_of};
use crate::spec::{Column, Layout, Sweep};

/// One of our target domains.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Target {
    /// The domain's name in the sweep file.
    pub name: String,
    /// The paper's letter for it, if it has one.
    pub letter: Option<char>,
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
    /// Whether the noise is the paper's kind (symmetric).
    pub symmetric: bool,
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
        .map(|t| Target { name: t.name().to_string(), letter: letter_of(t.name()) })
        .collect();
    let status: HashMap<Id, RunStatus> = snapshot.runs.iter().map(|r| (r.id, r.status)).collect();
    let mut metrics = HashMap::new();
    for m in &snapshot.metrics {
        metrics.insert((m.run, m.target_index), &m.confusion);
    }
    let mut problems = Vec::new();
    let mut groups: Vec<Group> = Vec::new();
    let mut by_key: HashMap<String, usize> = HashMap::new();
    for run in sweep.runs() {
        let id = Id::from(run.id);
        let scores = run
            .spec
            .targets
            .iter()
            .enumerate()
            .map(|(t, target)| {
                let matrix = metrics.get(&(id, t as u32))?;
                match Confusion::from_wire(matrix) {
                    Ok(c) => Some(c.score(rule_of(target.name()))),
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
            symmetric: run.spec.noise.kind == NoiseKind::Symmetric,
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
        problems,
    }
}

/// The scoring rule of a target domain: SemanticPOSS's rules for POSS-like domains.
#[must_use]
pub fn rule_of(target: &str) -> ScoringRule {
    if letter_of(target) == Some('P') { ScoringRule::Poss } else { ScoringRule::AllClasses }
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

    fn unscored() -> Cell {
        Cell { mean: None, std: None, n: 0, paper: None, delta: None, scored: false }
    }
}

/// Mean and sample standard deviation (n − 1 in the denominator; `None` below two values).
#[must_use]
pub fn mean_std(values: &[f64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.len() > 1)
        .then(|| (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt());
    (Some(mean), std)
}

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
}

/// AM/HM columns: which target indices each is over.
struct MeanColumn {
    name: String,
    over: Vec<usize>,
    /// The paper's letters of those targets (for the published values).
    letters: Vec<Letter>,
    harmonic: bool,
}

/// The layout's table from the collected runs, beside `paper`'s numbers.
#[must_use]
pub fn build(c: &Collected, paper: &Paper) -> Report {
    let table = match c.layout {
        Layout::Table1 => PaperTable::Table1,
        Layout::Table2 => PaperTable::Table2,
        Layout::Table3 => PaperTable::Table3,
        Layout::Table4 => PaperTable::Table4,
    };
    let mut notes = Vec::new();
    let mut rows = Vec::new();
    let mut group_columns = c.columns.clone();
    let published = |g: &Group| g.symmetric.then(|| paper.find(table, &g.recipe)).flatten();
    let value_columns: Vec<String>;
    if c.layout == Layout::Table3 {
        group_columns.push("domain".to_string());
        value_columns = paper.classes.iter().cloned().chain(["mIoU".to_string()]).collect();
        for g in &c.groups {
            let p = published(g);
            for (t, target) in c.targets.iter().enumerate() {
                let scored: Vec<&DomainScore> =
                    g.runs.iter().filter_map(|r| r.scores.get(t)?.as_ref()).collect();
                let at = |class: usize| target.letter.and_then(|l| p?.iou_on(l, class));
                let rule = rule_of(&target.name);
                let mut cells: Vec<Cell> = (0..evaluator::score::CLASSES)
                    .map(|class| {
                        if !rule.scored().contains(&(class as u8 + 1)) {
                            return Cell::unscored();
                        }
                        let v: Vec<f64> =
                            scored.iter().filter_map(|s| s.iou[class]).map(|x| x * 100.0).collect();
                        Cell::of(&v, at(class))
                    })
                    .collect();
                let miou: Vec<f64> = scored.iter().map(|s| s.miou * 100.0).collect();
                cells.push(Cell::of(&miou, target.letter.and_then(|l| p?.miou_on(l))));
                let mut groups = g.values.clone();
                groups.push(target_label(c, t));
                rows.push(row(g, groups, p, cells));
            }
        }
    } else {
        let means = mean_columns(c);
        value_columns = (0..c.targets.len())
            .map(|t| target_label(c, t))
            .chain(means.iter().map(|m| m.name.clone()))
            .collect();
        for g in &c.groups {
            let p = published(g);
            let mut cells: Vec<Cell> = c
                .targets
                .iter()
                .enumerate()
                .map(|(t, target)| {
                    let v: Vec<f64> = g
                        .runs
                        .iter()
                        .filter_map(|r| r.scores.get(t)?.as_ref())
                        .map(|s| s.miou * 100.0)
                        .collect();
                    Cell::of(&v, target.letter.and_then(|l| p?.miou_on(l)))
                })
                .collect();
            for m in &means {
                // Per seed, from that seed's per-domain values; a seed missing one is skipped.
                let v: Vec<f64> = g
                    .runs
                    .iter()
                    .filter_map(|r| {
                        let per: Option<Vec<f64>> = m
                            .over
                            .iter()
                            .map(|&t| r.scores.get(t)?.as_ref().map(|s| s.miou * 100.0))
                            .collect();
                        pick(evaluator::means(&per?)?, m.harmonic)
                    })
                    .collect();
                let published: Option<Vec<f64>> =
                    p.and_then(|p| m.letters.iter().map(|&l| p.miou_on(l)).collect());
                let paper_value = published.and_then(|v| pick(evaluator::means(&v)?, m.harmonic));
                cells.push(Cell::of(&v, paper_value));
            }
            rows.push(row(g, g.values.clone(), p, cells));
        }
        if means.iter().any(|m| m.name.ends_with("(K,N)")) {
            notes.push(
                "AM(K,N), HM(K,N): arithmetic and harmonic mean over K and N only, the paper's \
                 definition in most rows; AM(all), HM(all): over every target."
                    .to_string(),
            );
        } else {
            notes.push(
                "AM(all), HM(all): arithmetic and harmonic mean over every target.".to_string(),
            );
        }
        notes.push(
            "AM and HM are computed per seed from that seed's per-domain mIoU, then averaged \
             over seeds; the published AM and HM are recomputed the same way from the published \
             per-domain values (the paper's own summary columns mix definitions)."
                .to_string(),
        );
    }
    notes.push(format!(
        "Values are mIoU/IoU in %, mean ± sample std over seeds (no std for one seed); n = seeds \
         with a value where fewer than the row's runs; the lines `paper` and `Δ` under a row: the \
         published value and ours minus it, where {} has the same method, noise ratio and \
         switches.",
        table_name(c.layout)
    ));
    missing_notes(c, &mut notes);
    duplicate_notes(&group_columns, &rows, &mut notes);
    Report {
        sweep: c.sweep.clone(),
        layout: c.layout.name().to_string(),
        title: format!("{}: sweep {}", table_name(c.layout), c.sweep),
        provenance: provenance(c),
        source: c.source.clone(),
        targets: c.targets.clone(),
        group_columns,
        value_columns,
        rows,
        notes,
    }
}

fn pick(m: evaluator::Means, harmonic: bool) -> Option<f64> {
    Some(if harmonic { m.hm } else { m.am })
}

fn row(g: &Group, groups: Vec<String>, p: Option<&PaperRow>, cells: Vec<Cell>) -> Row {
    Row {
        groups,
        runs: g.runs.len(),
        seeds: g.runs.iter().map(|r| r.seed).collect(),
        paper_row: p.map(|p| p.name.clone()),
        cells,
    }
}

/// A target's column name: its letter when no other target shares it, else its name.
fn target_label(c: &Collected, t: usize) -> String {
    let target = &c.targets[t];
    match target.letter {
        Some(l) if c.targets.iter().filter(|o| o.letter == Some(l)).count() == 1 => l.to_string(),
        _ => target.name.clone(),
    }
}

fn mean_columns(c: &Collected) -> Vec<MeanColumn> {
    let first = |l: Letter| c.targets.iter().position(|t| t.letter == Some(l));
    let mut out = Vec::new();
    if let (Some(k), Some(n)) = (first('K'), first('N')) {
        for harmonic in [false, true] {
            out.push(MeanColumn {
                name: format!("{}(K,N)", if harmonic { "HM" } else { "AM" }),
                over: vec![k, n],
                letters: vec!['K', 'N'],
                harmonic,
            });
        }
    }
    if c.targets.len() > 1 {
        let letters: Option<Vec<Letter>> = c.targets.iter().map(|t| t.letter).collect();
        for harmonic in [false, true] {
            out.push(MeanColumn {
                name: format!("{}(all)", if harmonic { "HM" } else { "AM" }),
                over: (0..c.targets.len()).collect(),
                letters: letters.clone().unwrap_or_default(),
                harmonic,
            });
        }
    }
    out
}

fn table_name(layout: Layout) -> &'static str {
    match layout {
        Layout::Table1 => "Table I (noise ratio × domain)",
        Layout::Table2 => "Table II (method × noise ratio)",
        Layout::Table3 => "Table III (per-class IoU)",
        Layout::Table4 => "Table IV (ablation)",
    }
}

/// The label every table carries, so nobody mistakes synthetic results for published ones.
fn provenance(c: &Collected) -> String {
    let targets: Vec<&str> = c.targets.iter().map(|t| t.name.as_str()).collect();
    format!(
        "published: DGLSS-NL paper, real SemanticKITTI→{{K,N,P}}; ours: {}→{{{}}}",
        c.source,
        targets.join(", ")
    )
}

fn missing_notes(c: &Collected, notes: &mut Vec<String>) {
    let mut missing = 0;
    let mut by_status: Vec<(RunStatus, usize)> = Vec::new();
    let mut total = 0;
    for g in &c.groups {
        for r in &g.runs {
            let absent = r.scores.iter().filter(|s| s.is_none()).count();
            total += r.scores.len();
            missing += absent;
            if absent > 0 {
                match by_status.iter_mut().find(|(s, _)| *s == r.status) {
                    Some((_, n)) => *n += 1,
                    None => by_status.push((r.status, 1)),
                }
            }
        }
    }
    if missing > 0 {
        let runs: Vec<String> =
            by_status.iter().map(|(s, n)| format!("{n} {}", s.name())).collect();
        notes.push(format!(
            "-: no score stored; {missing} of {total} run×target scores are missing (runs: {}).",
            runs.join(", ")
        ));
    }
    for p in &c.problems {
        notes.push(format!("unreadable score left out: {p}"));
    }
    if c.layout == Layout::Table3 {
        notes.push("n/a: class not scored on this domain (SemanticPOSS rules).".to_string());
    }
}

fn duplicate_notes(columns: &[String], rows: &[Row], notes: &mut Vec<String>) {
    for (i, a) in rows.iter().enumerate() {
        if let Some(j) = rows[..i].iter().position(|b| b.groups == a.groups) {
            notes.push(format!(
                "rows {} and {} show the same {} but differ in other settings (add a column to \
                 the report block).",
                j + 1,
                i + 1,
                columns.join(", ")
            ));
        }
    }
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
