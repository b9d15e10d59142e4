//! Reports: a sweep's results as the paper's tables and figures, for the terminal, Markdown, CSV,
//! JSON, SVG/PNG charts and one self-contained HTML page.
//!
//! The core is pure: [`model`] is the data — [`model::collect`] groups a sweep's runs over seeds
//! and scores the stored confusion matrices, [`model::Report`] is a filled table; [`table::build`]
//! lays the runs out as the sweep's `report` block asks (Table I–IV) beside the published numbers
//! ([`paper`]); the views [`render`] and [`charts`] turn a report into text and chart data,
//! [`page`] into the HTML page. [`generate`] is the I/O edge: it reads the
//! store and writes the files. Not here: printing (the CLI does it).

pub mod charts;
pub mod claims;
pub mod export;
pub mod figures;
pub mod html;
pub mod model;
pub mod paper;
pub mod plot;
pub mod render;
pub mod stats;
pub mod table;
#[cfg(test)]
mod tests;
pub mod verdict;

use std::path::{Path, PathBuf};

use charts::{Chart, ChartKind};
use model::Report;

use crate::store::{self, CurvePoint, Store};
use spec::{self, Sweep};

/// Why a report could not be made; every variant names the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The folder has no store.
    #[error("{0}: no sweep.db here (has `sweep run` started this sweep?)")]
    NoStore(PathBuf),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] store::StoreError),
    /// The store has no sweep file and none was given.
    #[error(
        "{0} does not record its sweep file (it was written before reports kept it): pass \
         --sweep FILE"
    )]
    NoSweepFile(PathBuf),
    /// The sweep file (given or recorded) does not parse.
    #[error("{what}: {problems} problem(s) in the sweep file (run `sweep validate` on it)")]
    BadSweep {
        /// The file, or the store and the path it recorded.
        what: String,
        /// How many errors.
        problems: usize,
    },
    /// The sweep file could not be read.
    #[error(transparent)]
    Spec(#[from] spec::SpecError),
    /// The sweep given is not the store's.
    #[error("{store} belongs to sweep `{stored}`, but the sweep file names `{given}`")]
    OtherSweep {
        /// The store.
        store: PathBuf,
        /// Its sweep.
        stored: String,
        /// The file's.
        given: String,
    },
    /// An output file could not be written.
    #[error("cannot write {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
}

impl ReportError {
    /// Whether the error is in what the user gave (a folder, a sweep file), not in the tool.
    #[must_use]
    pub fn is_input(&self) -> bool {
        match self {
            ReportError::NoStore(_)
            | ReportError::NoSweepFile(_)
            | ReportError::BadSweep { .. }
            | ReportError::Spec(_)
            | ReportError::OtherSweep { .. } => true,
            ReportError::Store(e) => e.is_input(),
            _ => false,
        }
    }
}

/// The sweep of a run folder: `file` when given, else the one its store recorded.
pub fn load_sweep(dir: &Path, file: Option<&Path>) -> Result<Sweep, ReportError> {
    let db = dir.join(store::FILE_NAME);
    if !db.is_file() {
        return Err(ReportError::NoStore(dir.to_owned()));
    }
    let store = Store::open(dir)?;
    let sweep = match file {
        Some(file) => spec::load(file)?,
        None => {
            let recorded =
                store.sweep_file()?.ok_or_else(|| ReportError::NoSweepFile(db.clone()))?;
            spec::parse_with_sets(&recorded.text, &recorded.sets).map_err(|diags| {
                ReportError::BadSweep {
                    what: format!("{} (the copy of {} it recorded)", db.display(), recorded.path),
                    problems: diags.iter().filter(|d| d.is_error()).count(),
                }
            })?
        }
    };
    match store.sweep_name()? {
        Some(stored) if stored != sweep.name() => {
            Err(ReportError::OtherSweep { store: db, stored, given: sweep.name().to_string() })
        }
        _ => Ok(sweep),
    }
}

/// What [`generate`] made.
#[derive(Debug)]
pub struct Generated {
    /// The table.
    pub report: Report,
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
}

/// What [`generate`] draws besides the tables and charts.
#[derive(Clone, Copy, Debug, Default)]
pub struct Options {
    /// The paper's Fig. 3 per row and target (one CPU forward pass each, from the final
    /// checkpoints).
    pub figures: bool,
}

/// Reads the store in `dir`, builds the sweep's report and writes, under `out`: report.md,
/// report.csv, report.json, one SVG and one PNG per chart, the Fig. 3 PNGs when asked,
/// report.html, and the list of those files ([`MANIFEST`]); files an earlier report there wrote
/// and this one does not are removed.
pub fn generate(
    dir: &Path,
    sweep: &Sweep,
    out: &Path,
    options: Options,
) -> Result<Generated, ReportError> {
    if !dir.join(store::FILE_NAME).is_file() {
        return Err(ReportError::NoStore(dir.to_owned()));
    }
    let store = Store::open(dir)?;
    let snapshot = store.load()?;
    let curves = store.curves()?;
    let validation = store.validation()?;
    let software = store.training_software()?;
    drop(store);
    let collected = model::collect(sweep, &snapshot);
    let mut report = table::build(&collected, &paper::Paper::embedded());
    let trained = crate::provenance::TrainedBy::count(
        collected.groups.iter().flat_map(|g| &g.runs).filter_map(|r| software.get(&r.id)),
        &crate::provenance::code(),
    );
    report.notes.extend(trained.note());
    report.claims = claims::claims(&collected, &snapshot);
    let charts = all_charts(&collected, &curves, &validation);
    let (figures, figure_notes) = if options.figures {
        figures::draw(dir, sweep, &collected, &snapshot)
    } else {
        (Vec::new(), Vec::new())
    };
    std::fs::create_dir_all(out)
        .map_err(|source| ReportError::Write { path: out.to_owned(), source })?;
    let mut files = Vec::new();
    let mut put = |name: String, bytes: &[u8]| {
        let path = out.join(name);
        std::fs::write(&path, bytes)
            .map_err(|source| ReportError::Write { path: path.clone(), source })?;
        files.push(path);
        Ok::<(), ReportError>(())
    };
    put("report.md".into(), render::markdown(&report).as_bytes())?;
    put("report.csv".into(), render::csv(&report).as_bytes())?;
    put("report.json".into(), render::json(&report).as_bytes())?;
    let mut svgs = Vec::new();
    for c in &charts {
        let (svg, png) = match &c.kind {
            ChartKind::Line(l) => (plot::line_svg(l), plot::line_png(l)),
            ChartKind::Bar(b) => (plot::bar_svg(b), plot::bar_png(b)),
        };
        put(format!("{}.svg", c.name), svg.as_bytes())?;
        put(format!("{}.png", c.name), &png)?;
        svgs.push(svg);
    }
    for f in &figures {
        put(format!("{}.png", f.name), &f.png)?;
    }
    let page = page(&report, &charts, &svgs, &figures, &figure_notes);
    put("report.html".into(), html::render(&page).as_bytes())?;
    replace_manifest(out, &files)?;
    Ok(Generated { report, files })
}

/// The file in a report's folder that lists, one name a line, the files the report wrote.
pub const MANIFEST: &str = "report.files";

/// Removes the files the folder's previous report wrote (its [`MANIFEST`]) that this one did not
/// write again — the charts of a row or run that is gone — and records this report's files.
/// Only plain names of report files in that folder are removed, never a file the report did not
/// write: a user's own PNG beside the report stays.
fn replace_manifest(out: &Path, written: &[PathBuf]) -> Result<(), ReportError> {
    let path = out.join(MANIFEST);
    let failed = |path: PathBuf| move |source| ReportError::Write { path, source };
    let earlier = match std::fs::read_to_string(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        read => read.map_err(failed(path.clone()))?,
    };
    let names: Vec<&str> =
        written.iter().filter_map(|p| p.file_name().and_then(|n| n.to_str())).collect();
    for stale in earlier.lines().filter(|n| is_report_file(n) && !names.contains(n)) {
        let file = out.join(stale);
        match std::fs::remove_file(&file) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            removed => removed.map_err(failed(file))?,
        }
    }
    let mut list = names.join("\n");
    list.push('\n');
    std::fs::write(&path, list).map_err(failed(path))
}

/// Whether `name` is a file name a report writes: no folder part, one of its extensions.
fn is_report_file(name: &str) -> bool {
    let plain = !name.is_empty() && !name.contains(['/', '\\']) && !name.starts_with('.');
    let ext = Path::new(name).extension().and_then(|e| e.to_str());
    plain && matches!(ext, Some("md" | "csv" | "json" | "html" | "svg" | "png"))
}

/// Every chart of a report: Fig. 1, per-class bars, training and validation curves.
#[must_use]
pub fn all_charts(
    collected: &model::Collected,
    curves: &[CurvePoint],
    validation: &[(protocol::Id, protocol::ValidationScore)],
) -> Vec<Chart> {
    let mut charts = charts::noise_charts(collected);
    charts.extend(charts::class_charts(collected));
    charts.extend(charts::curve_charts(collected, curves, validation));
    charts
}

/// The HTML page: the table with its notes, then the charts by kind (`svgs[i]` is chart `i`
/// drawn), then the qualitative figures (or why there are none).
#[must_use]
pub fn page(
    report: &Report,
    charts: &[Chart],
    svgs: &[String],
    figures: &[figures::Figure],
    figure_notes: &[String],
) -> html::Page {
    let (header, rows) = render::grid(report);
    let mut sections = vec![html::Section {
        heading: report.title.clone(),
        blocks: vec![html::Block::Table {
            caption: report.title.clone(),
            header,
            rows,
            // The table carries its provenance, wherever it is copied to.
            notes: std::iter::once(report.provenance.clone())
                .chain(report.notes.iter().cloned())
                .collect(),
        }],
    }];
    if !report.claims.is_empty() {
        let (header, rows) = verdict::grid(&report.claims);
        sections.push(html::Section {
            heading: render::CLAIMS_HEADING.to_string(),
            blocks: vec![html::Block::Table {
                caption: render::CLAIMS_HEADING.to_string(),
                header,
                rows,
                notes: vec![verdict::METHOD_NOTE.to_string(), report.provenance.clone()],
            }],
        });
    }
    let kinds = [
        ("fig1-", "mIoU against noise ratio (the paper's Fig. 1)"),
        ("classes-", "Per-class IoU"),
        ("curves-", "Training curves"),
        ("lr-", "Learning rate"),
    ];
    for (prefix, heading) in kinds {
        let blocks: Vec<html::Block> = charts
            .iter()
            .zip(svgs)
            .filter(|(c, _)| c.name.starts_with(prefix))
            .map(|(c, svg)| html::Block::Svg { caption: c.caption.clone(), svg: svg.clone() })
            .collect();
        if !blocks.is_empty() {
            sections.push(html::Section { heading: heading.to_string(), blocks });
        }
    }
    let mut blocks: Vec<html::Block> = figures
        .iter()
        .map(|f| html::Block::Png { caption: f.caption.clone(), png: f.png.clone() })
        .collect();
    blocks.extend(figure_notes.iter().cloned().map(html::Block::Note));
    if figures.is_empty() && figure_notes.is_empty() {
        blocks.push(html::Block::Note(
            "The paper's Fig. 3 (ground truth beside predictions) is drawn with `sweep report \
             --figures`: one CPU forward pass per row and target from the final checkpoints."
                .to_string(),
        ));
    }
    sections.push(html::Section { heading: "Qualitative results (Fig. 3)".to_string(), blocks });
    html::Page {
        title: format!("Report of sweep {}", report.sweep),
        subtitle: report.provenance.clone(),
        sections,
    }
}
