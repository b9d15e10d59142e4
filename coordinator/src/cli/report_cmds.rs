//! `sweep report DIR`: the paper's tables from a sweep's store, printed, and written with the
//! charts and the HTML page under `DIR/report` (or `--out`). `sweep run` ends with the same.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, ValueEnum};
use coordinator::report::{self, render};
use spec::Sweep;

/// How the table is printed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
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
    #[arg(long, value_enum, default_value = "text")]
    format: Format,
    /// Also draw the paper's Fig. 3 (ground truth beside predictions) per row and target: one
    /// CPU forward pass each from the final checkpoints.
    #[arg(long)]
    figures: bool,
}

/// `sweep report DIR`.
pub fn report(args: &ReportArgs) -> Result<ExitCode> {
    let sweep = report::load_sweep(&args.dir, args.sweep.as_deref())?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("report"));
    let options = report::Options { figures: args.figures };
    write_and_print(&args.dir, &sweep, &out, args.format, options)?;
    Ok(ExitCode::SUCCESS)
}

/// Writes the report's files under `out` and prints the table on stdout in `format` and where
/// the files are on stderr.
pub fn write_and_print(
    dir: &Path,
    sweep: &Sweep,
    out: &Path,
    format: Format,
    options: report::Options,
) -> Result<()> {
    let generated = report::generate(dir, sweep, out, options)?;
    let r = &generated.report;
    let text = match format {
        Format::Text => render::text(r),
        Format::Markdown => render::markdown(r),
        Format::Csv => render::csv(r),
        Format::Json => render::json(r),
    };
    std::io::stdout().lock().write_all(text.as_bytes())?;
    eprintln!(
        "report: {} files under {} (open {})",
        generated.files.len(),
        out.display(),
        out.join("report.html").display()
    );
    Ok(())
}
