//! `sweep report DIR`: the paper's tables from a sweep's store, printed, and written with the
//! charts and the HTML page under `DIR/report` (or `--out`). `sweep run` ends with the same.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, ValueEnum};
use coordinator::report::{self, render};
use spec::Sweep;

use super::Verbosity;

/// How the table is printed (the names every command uses).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ReportFormat {
    /// Aligned columns.
    Text,
    /// A Markdown table.
    Markdown,
    /// CSV, one line per row × value.
    Csv,
    /// The report as JSON.
    Json,
}

/// Arguments of `sweep report`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// The run directory (holds sweep.db).
    dir: PathBuf,
    /// The sweep file, for stores that do not record theirs (written before reports did).
    #[arg(long, value_name = "FILE")]
    sweep: Option<PathBuf>,
    /// Where to write the files. Default: DIR/report.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// How to print the table.
    #[arg(long, value_enum, default_value_t = ReportFormat::Text)]
    format: ReportFormat,
    /// Also draw the paper's Fig. 3 (ground truth beside predictions) per row and target: one
    /// CPU forward pass each from the final checkpoints.
    #[arg(long)]
    figures: bool,
}

/// `sweep report DIR`.
pub fn report(args: &ReportArgs, verbose: Verbosity) -> Result<ExitCode> {
    let sweep = report::load_sweep(&args.dir, args.sweep.as_deref())?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("report"));
    let options = report::Options { figures: args.figures };
    write_and_print(&args.dir, &sweep, &out, args.format, options, verbose)?;
    Ok(ExitCode::SUCCESS)
}

/// Writes the report's files under `out` and prints the table on stdout in `format` and, unless
/// `-q`, where the files are on stderr.
pub fn write_and_print(
    dir: &Path,
    sweep: &Sweep,
    out: &Path,
    format: ReportFormat,
    options: report::Options,
    verbose: Verbosity,
) -> Result<()> {
    let generated = report::generate(dir, sweep, out, options)?;
    let r = &generated.report;
    let text = match format {
        ReportFormat::Text => render::text(r),
        ReportFormat::Markdown => render::markdown(r),
        ReportFormat::Csv => render::csv(r),
        ReportFormat::Json => render::json(r),
    };
    std::io::stdout().lock().write_all(text.as_bytes())?;
    if verbose == Verbosity::Quiet {
        return Ok(());
    }
    eprintln!(
        "report: {} files under {} (open {})",
        generated.files.len(),
        out.display(),
        out.join("report.html").display()
    );
    Ok(())
}

/// Output format of `sweep export` (the names every command uses).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// One CSV file per table, with a header line.
    Csv,
    /// One JSON Lines file per table.
    Jsonl,
}

/// Arguments of `sweep export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The run directory (holds sweep.db).
    dir: PathBuf,
    /// The sweep file, for stores that do not record theirs.
    #[arg(long, value_name = "FILE")]
    sweep: Option<PathBuf>,
    /// Where to write runs, scores, curves and validation. Default: DIR/export.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// `csv` (a header line, RFC 4180 quoting) or `jsonl` (one JSON object per line).
    #[arg(long, value_enum, default_value_t = ExportFormat::Csv)]
    format: ExportFormat,
}

/// `sweep export DIR`: the store's runs, scores, curves and validation scores as flat files.
pub fn export(args: &ExportArgs, verbose: Verbosity) -> Result<ExitCode> {
    use anyhow::Context as _;
    let sweep = report::load_sweep(&args.dir, args.sweep.as_deref())?;
    let store = coordinator::store::Store::open(&args.dir)?;
    let (snapshot, history) = (store.load()?, store.history()?);
    let tables =
        report::export::tables(&sweep, &snapshot, &store.curves()?, &store.validation()?, &history);
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("export"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let (extension, text): (&str, fn(&report::export::Tables, &str) -> String) = match args.format {
        ExportFormat::Csv => ("csv", report::export::Tables::csv),
        ExportFormat::Jsonl => ("jsonl", report::export::Tables::jsonl),
    };
    for name in report::export::Tables::NAMES {
        let path = out.join(format!("{name}.{extension}"));
        std::fs::write(&path, text(&tables, name))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    for problem in &tables.problems {
        eprintln!("warning: {problem}");
    }
    if verbose > Verbosity::Quiet {
        eprintln!(
            "export: {} runs, {} scores, {} curve points, {} validation scores, {} history rows under {}",
            tables.runs.len(),
            tables.scores.len(),
            tables.curves.len(),
            tables.validation.len(),
            tables.history.len(),
            out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
