//! The report's charts as data: mIoU against noise ratio per method and domain (the paper's
//! Fig. 1), per-class IoU bars per target, and each run's training curves. Pure: the drawing is
//! [`super::plot`]'s, the files the caller's.

use std::collections::HashMap;

use protocol::Id;

use super::model::{Collected, Group, mean_std, series_name};
use super::plot::{BarChart, BarGroup, LineChart, Series};
use crate::store::CurvePoint;
use protocol::ValidationScore;

/// One chart and the file stem it is written under.
#[derive(Clone, Debug)]
pub struct Chart {
    /// File stem (`fig1-K`, `classes-K`, `curves-3-seed0`, ...): letters, digits and `-`.
    pub name: String,
    /// What it shows, for the HTML page.
    pub caption: String,
    /// The chart.
    pub kind: ChartKind,
}

/// A line or a bar chart.
#[derive(Clone, Debug)]
pub enum ChartKind {
    /// Lines.
    Line(LineChart),
    /// Grouped bars.
    Bar(BarChart),
}

/// A file stem from free text: lower-case letters, digits and single dashes.
#[must_use]
pub fn slug(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    out.trim_end_matches('-').to_string()
}

fn target_tag(c: &Collected, t: usize) -> String {
    let target = &c.targets[t];
    match target.letter {
        Some(l) if c.targets.iter().filter(|o| o.letter == Some(l)).count() == 1 => l.to_string(),
        _ => slug(&target.name),
    }
}

/// A row's name in legends: its label, or its group values; a label other rows share comes with
/// the row's other group values (`MinkUNet14 w0.5, noise.ratio=0.5`).
#[must_use]
pub fn row_name(c: &Collected, g: &Group) -> String {
    let values = |skip_label: bool| {
        c.columns
            .iter()
            .zip(&g.values)
            .filter(|(k, _)| !(skip_label && k.as_str() == "label"))
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
    };
    if g.label.is_empty() {
        return values(false).join(", ");
    }
    let shared = c.groups.iter().filter(|o| o.label == g.label).count() > 1;
    let rest = values(true);
    if shared && !rest.is_empty() {
        format!("{}, {}", g.label, rest.join(", "))
    } else {
        g.label.clone()
    }
}

/// Fig. 1: per target, a series per method (and the switches that vary within it) of mean mIoU
/// against noise ratio. Only when the sweep has two noise ratios or more.
#[must_use]
pub fn noise_charts(c: &Collected) -> Vec<Chart> {
    let mut ratios: Vec<f64> = c.groups.iter().map(|g| g.recipe.noise).collect();
    ratios.sort_by(f64::total_cmp);
    ratios.dedup();
    if ratios.len() < 2 {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (t, target) in c.targets.iter().enumerate() {
        let mut series: Vec<Series> = Vec::new();
        for g in &c.groups {
            let v: Vec<f64> = g
                .runs
                .iter()
                .filter_map(|r| r.scores.get(t)?.as_ref())
                .map(|s| s.miou * 100.0)
                .collect();
            let Some(mean) = mean_std(&v).0 else { continue };
            let name = series_name(&c.groups, g);
            let point = (g.recipe.noise * 100.0, mean);
            match series.iter_mut().find(|s| s.name == name) {
                Some(s) => s.points.push(point),
                None => series.push(Series { name, points: vec![point] }),
            }
        }
        for s in &mut series {
            s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        if series.is_empty() {
            continue;
        }
        let tag = target_tag(c, t);
        out.push(Chart {
            name: format!("fig1-{tag}"),
            caption: format!("mIoU against training-label noise, evaluated on {}", target.name),
            kind: ChartKind::Line(LineChart {
                title: format!("mIoU vs noise ratio: {}→{}", c.source, target.name),
                x_label: "symmetric noise ratio (%)".to_string(),
                y_label: "mIoU (%)".to_string(),
                series,
            }),
        });
    }
    out
}

/// Per target, the mean IoU of each scored class, a bar group per row.
#[must_use]
pub fn class_charts(c: &Collected) -> Vec<Chart> {
    let names = lidar::CLASS_NAMES;
    let mut out = Vec::new();
    for (t, target) in c.targets.iter().enumerate() {
        let scored: Vec<usize> = target.rule.scored().iter().map(|&l| usize::from(l) - 1).collect();
        let groups: Vec<BarGroup> = c
            .groups
            .iter()
            .map(|g| BarGroup {
                name: row_name(c, g),
                values: scored
                    .iter()
                    .map(|&class| {
                        let v: Vec<f64> = g
                            .runs
                            .iter()
                            .filter_map(|r| r.scores.get(t)?.as_ref()?.iou[class])
                            .map(|x| x * 100.0)
                            .collect();
                        mean_std(&v).0
                    })
                    .collect(),
            })
            .collect();
        if groups.iter().all(|g| g.values.iter().all(Option::is_none)) {
            continue;
        }
        let tag = target_tag(c, t);
        out.push(Chart {
            name: format!("classes-{tag}"),
            caption: format!("Per-class IoU on {} (mean over seeds)", target.name),
            kind: ChartKind::Bar(BarChart {
                title: format!("Per-class IoU: {}→{}", c.source, target.name),
                y_label: "IoU (%)".to_string(),
                categories: scored.iter().map(|&i| names[i].to_string()).collect(),
                groups,
            }),
        });
    }
    out
}

/// Per row with validated runs, their source-validation mIoU against step, one line per seed
/// (the memorisation curve: with noisy labels it peaks and falls while the loss keeps falling);
/// per run with a stored curve, its loss terms against step, and its learning rate.
#[must_use]
pub fn curve_charts(
    c: &Collected,
    curves: &[CurvePoint],
    validation: &[(Id, ValidationScore)],
) -> Vec<Chart> {
    let mut by_run: HashMap<Id, Vec<&CurvePoint>> = HashMap::new();
    for p in curves {
        by_run.entry(p.run).or_default().push(p);
    }
    let mut validated: HashMap<Id, Vec<(f64, f64)>> = HashMap::new();
    for (run, v) in validation {
        validated.entry(*run).or_default().push((v.step as f64, 100.0 * v.miou));
    }
    let mut out = Vec::new();
    for (i, g) in c.groups.iter().enumerate() {
        let row = row_name(c, g);
        let seeds: Vec<Series> = g
            .runs
            .iter()
            .filter_map(|r| {
                let mut points = validated.get(&r.id)?.clone();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                Some(Series { name: format!("seed {}", r.seed), points })
            })
            .collect();
        if !seeds.is_empty() {
            out.push(step_chart(
                format!("val-{}-{}", i + 1, slug(&row)),
                &format!("Source-validation mIoU ({} val) during training", c.source),
                "Validation mIoU",
                &row,
                "mIoU (%)",
                seeds,
            ));
        }
        for r in &g.runs {
            let who = format!("{row} (seed {})", r.seed);
            let stem = format!("{}-{}-seed{}", i + 1, slug(&row), r.seed);
            let Some(points) = by_run.get_mut(&r.id) else { continue };
            points.sort_by_key(|p| p.step);
            let mut series: Vec<Series> = Vec::new();
            for p in points.iter() {
                for (name, value) in &p.losses {
                    if !value.is_finite() {
                        continue;
                    }
                    let point = (p.step as f64, *value);
                    match series.iter_mut().find(|s| &s.name == name) {
                        Some(s) => s.points.push(point),
                        None => series.push(Series { name: name.clone(), points: vec![point] }),
                    }
                }
            }
            let lr: Vec<(f64, f64)> =
                points.iter().filter(|p| p.lr.is_finite()).map(|p| (p.step as f64, p.lr)).collect();
            let lr = vec![Series { name: "lr".to_string(), points: lr }];
            out.push(step_chart(
                format!("curves-{stem}"),
                "Training loss terms",
                "Loss terms",
                &who,
                "loss",
                series,
            ));
            out.push(step_chart(
                format!("lr-{stem}"),
                "Learning rate",
                "Learning rate",
                &who,
                "lr",
                lr,
            ));
        }
    }
    out
}

/// A line chart of `series` against the training step, for the run `who`.
fn step_chart(
    name: String,
    caption: &str,
    title: &str,
    who: &str,
    y_label: &str,
    series: Vec<Series>,
) -> Chart {
    Chart {
        name,
        caption: format!("{caption} of {who}"),
        kind: ChartKind::Line(LineChart {
            title: format!("{title}: {who}"),
            x_label: "step".to_string(),
            y_label: y_label.to_string(),
            series,
        }),
    }
}
