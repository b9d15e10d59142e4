//! The paper's table layouts (Tables I–IV): from the [`Collected`] runs to a [`Report`] in the
//! layout the sweep asks for, with the published value and delta beside each cell whose
//! configuration the paper has. Pure: no I/O, no clock.
//!
//! AM and HM are computed per seed from that seed's per-domain mIoU, then averaged over seeds
//! like every other cell; they are always recomputed, never read from anywhere, over K and N (the
//! paper's definition in most rows) and over every target.

use evaluator::DomainScore;

use super::model::{Cell, Collected, Group, Report, Row};
use super::paper::{Letter, Paper, PaperRow, PaperTable};
use crate::scheduler::RunStatus;
use spec::Layout;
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
    let published = |g: &Group| g.comparable.then(|| paper.find(table, &g.recipe)).flatten();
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
                let rule = target.rule;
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
    if c.groups.iter().any(|g| g.diagnostic) {
        notes.push(
            "Rows with polarmix_variant: clean-paste are a diagnostic, not a method (the paste \
             picks instances by the clean labels): no published value is set beside them, and \
             the claims leave them out."
                .to_string(),
        );
    }
    notes.push(super::model::checkpoint_note(c));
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
        claims: Vec::new(),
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
