//! A [`Report`] as text: aligned for the terminal, Markdown, CSV (one line per row × value) and
//! JSON (the report's serde form, stable field names). Pure string building.

use std::fmt::Write as _;

use super::model::{Cell, Report};

/// A cell as it reads in tables: `12.34 ± 0.56`, `(n=2)` when fewer seeds than the row's runs
/// have a value, `-` when none has, `n/a` where the domain does not score the class.
#[must_use]
pub fn cell_text(cell: &Cell, runs: usize) -> String {
    if !cell.scored {
        return "n/a".to_string();
    }
    let Some(mean) = cell.mean else { return "-".to_string() };
    let mut s = format!("{mean:.2}");
    if let Some(std) = cell.std {
        let _ = write!(s, " ± {std:.2}");
    }
    if cell.n < runs {
        let _ = write!(s, " (n={})", cell.n);
    }
    s
}

/// The table as a header and rows of cell texts (the group columns, `n`, the value columns).
/// A row that matches a published configuration is followed by two lines: the published
/// values and our deltas.
#[must_use]
pub fn grid(report: &Report) -> (Vec<String>, Vec<Vec<String>>) {
    let header = report
        .group_columns
        .iter()
        .cloned()
        .chain(["n".to_string()])
        .chain(report.value_columns.iter().cloned())
        .collect();
    let groups = report.group_columns.len();
    let mut rows = Vec::new();
    for r in &report.rows {
        rows.push(
            r.groups
                .iter()
                .cloned()
                .chain([r.runs.to_string()])
                .chain(r.cells.iter().map(|c| cell_text(c, r.runs)))
                .collect(),
        );
        if r.paper_row.is_some() {
            let lead = |what: &str| {
                let mut v = vec![String::new(); groups + 1];
                v[0] = what.to_string();
                v
            };
            let mut paper = lead("  paper");
            paper.extend(
                r.cells.iter().map(|c| c.paper.map_or(String::new(), |p| format!("{p:.2}"))),
            );
            let mut delta = lead("  Δ");
            delta.extend(
                r.cells.iter().map(|c| c.delta.map_or(String::new(), |d| format!("{d:+.2}"))),
            );
            rows.push(paper);
            rows.push(delta);
        }
    }
    (header, rows)
}

/// Aligned text for the terminal: title, provenance, the table, the notes.
#[must_use]
pub fn text(report: &Report) -> String {
    let (header, rows) = grid(report);
    let groups = report.group_columns.len();
    let width = |i: usize| {
        rows.iter()
            .map(|r| r[i].chars().count())
            .chain([header[i].chars().count()])
            .max()
            .unwrap_or(0)
    };
    let widths: Vec<usize> = (0..header.len()).map(width).collect();
    let line = |cells: &[String]| {
        let parts: Vec<String> = cells
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, (c, &w))| {
                let pad = w - c.chars().count();
                // Group columns read left-aligned, numbers right-aligned.
                if i < groups {
                    format!("{c}{}", " ".repeat(pad))
                } else {
                    format!("{}{c}", " ".repeat(pad))
                }
            })
            .collect();
        parts.join("  ").trim_end().to_string()
    };
    let mut out = format!("{}\n{}\n\n", report.title, report.provenance);
    out += &line(&header);
    out.push('\n');
    out += &"-".repeat(widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1));
    out.push('\n');
    for r in &rows {
        out += &line(r);
        out.push('\n');
    }
    for n in &report.notes {
        let _ = writeln!(out, "  * {n}");
    }
    if !report.claims.is_empty() {
        let _ = writeln!(out, "\n{CLAIMS_HEADING}");
        for c in &report.claims {
            let _ = writeln!(out, "  [{}] {}", c.verdict.text(), c.title());
            for t in &c.tests {
                let _ = writeln!(out, "      {}", test_line(t));
            }
        }
        let _ = writeln!(out, "  * {}", super::verdict::METHOD_NOTE);
    }
    out
}

/// The heading of the claims section in every view.
pub const CLAIMS_HEADING: &str = "Claims of the paper, tested on these runs";

/// One comparison in a line: `A 45.10 ± 0.70 (n 3) > B 40.20 ± 1.10 (n 3): +4.90 [+2.80, +7.00],
/// p 0.003 — holds`.
fn test_line(t: &super::verdict::Comparison) -> String {
    let side = |s: &super::verdict::Side| match (s.mean, s.std) {
        (Some(m), Some(sd)) => format!("{} {m:.2} ± {sd:.2} (n {})", s.name, s.values.len()),
        (Some(m), None) => format!("{} {m:.2} (n {})", s.name, s.values.len()),
        _ => format!("{} (no value)", s.name),
    };
    let stats = match t.welch {
        Some(w) => format!("{:+.2} [{:+.2}, {:+.2}], p {:.3}", w.diff, w.ci95.0, w.ci95.1, w.p),
        None => "no interval (fewer than two seeds)".to_string(),
    };
    format!("{} > {}: {stats} — {}", side(&t.a), side(&t.b), t.verdict.text())
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|")
}

/// Markdown: a heading, the provenance line, a pipe table and the notes as a list.
#[must_use]
pub fn markdown(report: &Report) -> String {
    let (header, rows) = grid(report);
    let groups = report.group_columns.len();
    let mut out =
        format!("## {}\n\n_{}_\n\n", md_escape(&report.title), md_escape(&report.provenance));
    let cells = |r: &[String]| r.iter().map(|c| md_escape(c)).collect::<Vec<_>>().join(" | ");
    let _ = writeln!(out, "| {} |", cells(&header));
    let align: Vec<&str> =
        (0..header.len()).map(|i| if i < groups { ":---" } else { "---:" }).collect();
    let _ = writeln!(out, "| {} |", align.join(" | "));
    for r in &rows {
        let _ = writeln!(out, "| {} |", cells(r));
    }
    out.push('\n');
    for n in &report.notes {
        let _ = writeln!(out, "- {}", md_escape(n));
    }
    if !report.claims.is_empty() {
        let (header, rows) = super::verdict::grid(&report.claims);
        let _ = writeln!(out, "\n### {CLAIMS_HEADING}\n");
        let _ = writeln!(out, "| {} |", cells(&header));
        let _ = writeln!(out, "| {} |", vec!["---"; header.len()].join(" | "));
        for r in &rows {
            let _ = writeln!(out, "| {} |", cells(r));
        }
        let _ = writeln!(out, "\n{}", md_escape(super::verdict::METHOD_NOTE));
    }
    out
}

/// One CSV cell (RFC 4180): a cell with a comma, a quote or a line break is quoted, its quotes
/// doubled.
#[must_use]
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(x: Option<f64>) -> String {
    x.map_or(String::new(), |v| format!("{v:.4}"))
}

/// CSV: one line per table row × value column, with the group values, the value's name, mean,
/// std, n, the published value and the delta (empty where there is none). The provenance is
/// the first line, as a comment.
#[must_use]
pub fn csv(report: &Report) -> String {
    let mut out = format!("# {}\n", report.provenance);
    let header: Vec<String> = ["layout".to_string()]
        .into_iter()
        .chain(report.group_columns.iter().cloned())
        .chain(["runs", "value", "mean", "std", "n", "paper", "delta", "scored"].map(String::from))
        .collect();
    out += &header.iter().map(|h| csv_field(h)).collect::<Vec<_>>().join(",");
    out.push('\n');
    for r in &report.rows {
        for (name, c) in report.value_columns.iter().zip(&r.cells) {
            let fields: Vec<String> = [report.layout.clone()]
                .into_iter()
                .chain(r.groups.iter().cloned())
                .chain([
                    r.runs.to_string(),
                    name.clone(),
                    num(c.mean),
                    num(c.std),
                    c.n.to_string(),
                    num(c.paper),
                    num(c.delta),
                    c.scored.to_string(),
                ])
                .collect();
            out += &fields.iter().map(|f| csv_field(f)).collect::<Vec<_>>().join(",");
            out.push('\n');
        }
    }
    out
}

/// The report as pretty JSON.
#[must_use]
pub fn json(report: &Report) -> String {
    // A Report holds strings, numbers and options only: serialising it cannot fail.
    serde_json::to_string_pretty(report).unwrap_or_default() + "\n"
}
