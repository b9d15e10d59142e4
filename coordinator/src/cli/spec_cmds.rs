//! `sweep validate` and `sweep expand`: check a sweep file, list the runs it expands to. Pure
//! work happens in `spec`; this module reads arguments and prints.

use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use serde::Serialize;
use spec::schema::{self, KEYS, Key};
use spec::{Diagnostic, Run, SpecError, Sweep};

/// Arguments of `sweep validate`.
#[derive(Args, Debug)]
pub struct ValidateArgs {
    /// The sweep file to check. Every problem is printed as FILE:LINE:COL: message; the exit
    /// status is non-zero when there is any.
    #[arg(required_unless_present = "keys")]
    pub file: Option<PathBuf>,

    /// Print the keys a sweep file may set (type, range, defaults per profile) and exit.
    #[arg(long)]
    pub keys: bool,
}

/// Arguments of `sweep expand`.
#[derive(Args, Debug)]
pub struct ExpandArgs {
    /// The sweep file to expand.
    pub file: PathBuf,

    /// `table`: aligned columns for reading (short ids); `json` and `tsv`: every field of every
    /// run, with full ids, for programs.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// Output format of `sweep expand`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Aligned columns: id prefix, label, method, noise, components, seed.
    Table,
    /// One JSON array of {index, id, label, spec}.
    Json,
    /// A header line, then one tab-separated line per run with every key.
    Tsv,
}

fn print_diagnostics(
    file: &Path,
    diagnostics: &[Diagnostic],
    out: &mut impl Write,
) -> io::Result<()> {
    for d in diagnostics {
        writeln!(out, "{}:{d}", file.display())?;
    }
    Ok(())
}

fn plural(n: u64, word: &str) -> String {
    count(n, word, &format!("{word}s"))
}

fn count(n: u64, one: &str, many: &str) -> String {
    if n == 1 { format!("1 {one}") } else { format!("{n} {many}") }
}

/// Loads the file; `Ok(None)` after printing its problems to `out` when it has any.
fn load(file: &Path, out: &mut impl Write) -> anyhow::Result<Option<Sweep>> {
    match spec::load(file) {
        Ok(sweep) => Ok(Some(sweep)),
        Err(SpecError::Invalid { diagnostics, .. }) => {
            print_diagnostics(file, &diagnostics, out)?;
            let errors = diagnostics.iter().filter(|d| d.is_error()).count() as u64;
            writeln!(out, "{}: {}", file.display(), plural(errors, "problem"))?;
            Ok(None)
        }
        Err(error @ SpecError::Read { .. }) => Err(error.into()),
    }
}

/// A write error of a closed pipe (`sweep expand ... | head`) is not a failure.
fn finish(result: io::Result<()>) -> anyhow::Result<ExitCode> {
    match result {
        Err(error) if error.kind() == io::ErrorKind::BrokenPipe => Ok(ExitCode::SUCCESS),
        other => other.context("cannot write the output").map(|()| ExitCode::SUCCESS),
    }
}

/// `sweep validate`: prints each problem, or a one-line summary of a good file.
pub fn validate(args: &ValidateArgs) -> anyhow::Result<ExitCode> {
    let stdout = io::stdout();
    let mut out = stdout.lock();
    let Some(file) = args.file.as_deref().filter(|_| !args.keys) else {
        return finish(out.write_all(schema::key_table().as_bytes()));
    };
    let Some(sweep) = load(file, &mut out)? else { return Ok(ExitCode::FAILURE) };
    print_diagnostics(file, sweep.notes(), &mut io::stderr())?;
    let duplicates = sweep.duplicates().len() as u64;
    let grid = if duplicates == 0 {
        String::new()
    } else {
        format!(", {} left out", plural(duplicates, "duplicate"))
    };
    let summary = format!(
        "{}: ok: sweep `{}`, {}{grid} ({} × {}), profile {}, source {}, {}",
        file.display(),
        sweep.name(),
        plural(sweep.len(), "run"),
        count(sweep.axis_count() as u64, "axis", "axes"),
        plural(sweep.seed_count(), "seed"),
        sweep.profile().name(),
        sweep.source().name(),
        plural(sweep.targets().len() as u64, "target"),
    );
    finish(writeln!(out, "{summary}"))
}

/// `sweep expand`: prints the runs in the chosen format; duplicates and other notes go to stderr.
pub fn expand(args: &ExpandArgs) -> anyhow::Result<ExitCode> {
    let Some(sweep) = load(&args.file, &mut io::stderr())? else { return Ok(ExitCode::FAILURE) };
    let mut out = BufWriter::new(io::stdout().lock());
    let written = match args.format {
        Format::Table => write_table(&sweep, &mut out),
        Format::Json => write_json(&sweep, &mut out),
        Format::Tsv => write_tsv(&sweep, &mut out),
    }
    .and_then(|()| out.flush());
    let code = finish(written)?;
    print_diagnostics(&args.file, sweep.notes(), &mut io::stderr())?;
    Ok(code)
}

fn show(run: &Run, key: Key) -> String {
    key.def().show(schema::values_of(&run.spec)[key as usize])
}

fn write_table(sweep: &Sweep, out: &mut impl Write) -> io::Result<()> {
    const HEADER: [&str; 9] =
        ["#", "id", "label", "method", "noise", "polarmix", "npn", "branch", "seed"];
    let mut rows: Vec<[String; 9]> = Vec::new();
    for run in sweep.runs() {
        let values = schema::values_of(&run.spec);
        let v = |key: Key| key.def().show(values[key as usize]);
        rows.push([
            run.index.to_string(),
            run.id.simple().to_string()[..8].to_owned(),
            if run.label.is_empty() { "-".to_owned() } else { run.label.clone() },
            v(Key::Method),
            format!("{} {}", v(Key::NoiseKind), v(Key::NoiseRatio)),
            v(Key::Polarmix),
            v(Key::Npn),
            v(Key::Branch),
            run.spec.seed.to_string(),
        ]);
    }
    let mut widths = HEADER.map(|h| h.chars().count());
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut line = |cells: &[&str]| -> io::Result<()> {
        let mut text = String::new();
        for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
            if i + 1 == cells.len() {
                text.push_str(cell);
            } else {
                // `#` reads best right-aligned, the rest left-aligned.
                let padded = if i == 0 { format!("{cell:>w$}  ") } else { format!("{cell:<w$}  ") };
                text.push_str(&padded);
            }
        }
        writeln!(out, "{}", text.trim_end())
    };
    line(&HEADER)?;
    for row in &rows {
        line(&row.each_ref().map(String::as_str))?;
    }
    let duplicates = sweep.duplicates().len() as u64;
    let left_out = if duplicates == 0 {
        String::new()
    } else {
        format!(" ({} left out)", plural(duplicates, "duplicate"))
    };
    writeln!(out, "total: {}{left_out}", plural(sweep.len(), "run"))
}

#[derive(Serialize)]
struct JsonRun<'a> {
    index: u64,
    id: String,
    label: &'a str,
    spec: &'a protocol::run::RunSpec,
}

fn write_json(sweep: &Sweep, out: &mut impl Write) -> io::Result<()> {
    out.write_all(b"[")?;
    for (i, run) in sweep.runs().enumerate() {
        out.write_all(if i == 0 { b"\n  " } else { b",\n  " })?;
        let row = JsonRun {
            index: run.index,
            id: run.id.hyphenated().to_string(),
            label: &run.label,
            spec: &run.spec,
        };
        serde_json::to_writer(&mut *out, &row)?;
    }
    out.write_all(b"\n]\n")
}

/// Tabs and line breaks would break the columns.
fn tsv_cell(text: &str) -> String {
    text.replace(['\t', '\n', '\r'], " ")
}

fn write_tsv(sweep: &Sweep, out: &mut impl Write) -> io::Result<()> {
    let mut header = vec!["index", "id", "label", "profile", "source", "targets"];
    header.extend(KEYS.iter().map(|d| d.name));
    header.push("seed");
    writeln!(out, "{}", header.join("\t"))?;
    for run in sweep.runs() {
        let targets: Vec<&str> = run.spec.targets.iter().map(|t| t.name()).collect();
        let mut cells = vec![
            run.index.to_string(),
            run.id.hyphenated().to_string(),
            tsv_cell(&run.label),
            run.spec.profile.name().to_owned(),
            run.spec.source.name().to_owned(),
            targets.join(","),
        ];
        cells.extend(Key::ALL.iter().map(|&key| show(&run, key)));
        cells.push(run.spec.seed.to_string());
        writeln!(out, "{}", cells.join("\t"))?;
    }
    Ok(())
}
