//! Command-line front end: argument parsing, logging set-up and the dispatch to one module per
//! group of subcommands. Only this layer prints to the terminal or exits the process.

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

mod data_cmds;
pub mod exit;
mod model_cmds;
mod report_cmds;
mod run_cmds;
mod spec_cmds;

/// Train and evaluate the DGLSS-NL benchmark's sweeps: domain generalisation of LiDAR semantic
/// segmentation under noisy labels (DuNe and its baselines).
#[derive(Parser, Debug)]
#[command(
    name = "sweep",
    version = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("SWEEP_GIT_COMMIT"), ")"),
    propagate_version = true,
    after_help = exit::EXIT_STATUS_HELP
)]
struct Cli {
    /// More log output on stderr: -v info, -vv debug, -vvv trace. `RUST_LOG` overrides it.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Errors only on stderr: no warnings, no progress, no summary lines.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Check a sweep file and report every problem with its line and column.
    Validate(spec_cmds::ValidateArgs),
    /// Print the runs a sweep file expands to: id, method, noise, components, seed.
    Expand(spec_cmds::ExpandArgs),
    /// Work with LiDAR data: generate synthetic domains, render scans.
    #[command(subcommand)]
    Data(data_cmds::DataCommand),
    /// Train and evaluate every run of a sweep (local peers unless --no-local-peers).
    Run(run_cmds::RunArgs),
    /// Serve a coordinator as a trainer or evaluator peer (on cluster nodes).
    Peer(run_cmds::PeerArgs),
    /// Show where a sweep stands, from its store.
    Status(run_cmds::StatusArgs),
    /// The paper's tables, charts and an HTML page from a sweep's store.
    Report(report_cmds::ReportArgs),
    /// A sweep's runs, scores, training curves and validation scores as CSV or JSON Lines files.
    Export(report_cmds::ExportArgs),
    /// Work with a run's checkpoints: export its network as SafeTensors.
    #[command(subcommand)]
    Checkpoint(model_cmds::CheckpointCommand),
    /// Predict a dataset's labels with a trained network, in the dataset's own label files.
    Predict(model_cmds::PredictArgs),
    /// Print a shell completion script, e.g. `sweep completions bash > ~/.local/share/bash-completion/completions/sweep`.
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

/// How much `sweep` says on stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Verbosity {
    /// `-q`: errors only.
    Quiet,
    /// Warnings, progress and summaries.
    Normal,
    /// `-v`: info.
    Info,
    /// `-vv`: debug.
    Debug,
    /// `-vvv`: trace.
    Trace,
}

impl Verbosity {
    fn from_flags(verbose: u8, quiet: bool) -> Verbosity {
        match (quiet, verbose) {
            (true, _) => Verbosity::Quiet,
            (false, 0) => Verbosity::Normal,
            (false, 1) => Verbosity::Info,
            (false, 2) => Verbosity::Debug,
            (false, _) => Verbosity::Trace,
        }
    }

    /// The log filter on stderr when `RUST_LOG` is not set. Zenoh warns about routine things
    /// (e.g. a peer starting before anything answers it), so it stays a level quieter.
    fn filter(self) -> &'static str {
        match self {
            Verbosity::Quiet => "error",
            Verbosity::Normal => "warn,zenoh=error",
            Verbosity::Info => "info,zenoh=warn",
            Verbosity::Debug => "debug,zenoh=info",
            Verbosity::Trace => "trace",
        }
    }
}

/// Parses the command line, runs the subcommand and turns its outcome into an exit code (the
/// table in [`exit`]; clap itself exits 2 on a usage error).
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let verbose = Verbosity::from_flags(cli.verbose, cli.quiet);
    let outcome = match cli.command {
        // These set up their own logging (the coordinator's goes to its run directory too).
        Command::Run(args) => run_cmds::run(args, verbose),
        Command::Peer(args) => run_cmds::peer(args, verbose),
        command => {
            init_logging(verbose, None);
            match command {
                Command::Validate(args) => spec_cmds::validate(&args),
                Command::Expand(args) => spec_cmds::expand(&args),
                Command::Data(command) => data_cmds::run(command),
                Command::Status(args) => run_cmds::status(args),
                Command::Report(args) => report_cmds::report(&args, verbose),
                Command::Export(args) => report_cmds::export(&args, verbose),
                Command::Checkpoint(command) => model_cmds::checkpoint(command, verbose),
                Command::Predict(args) => model_cmds::predict(&args, verbose),
                Command::Completions { shell } => completions(shell),
                Command::Run(_) | Command::Peer(_) => unreachable!("handled above"),
            }
        }
    };
    match outcome {
        Ok(code) => code,
        // A closed pipe (`sweep status | head`) is the reader's choice, not an error.
        Err(error)
            if error.downcast_ref::<std::io::Error>().map(std::io::Error::kind)
                == Some(std::io::ErrorKind::BrokenPipe) =>
        {
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::from(exit::status_of(&error))
        }
    }
}

/// `sweep completions SHELL`: the script on stdout.
fn completions(shell: clap_complete::Shell) -> anyhow::Result<ExitCode> {
    use clap_complete::Generator;
    use std::io::Write;
    let mut command = Cli::command();
    command.set_bin_name("sweep");
    command.build();
    // Into a buffer first: the generator panics on a write error (a closed pipe).
    let mut script = Vec::new();
    shell.try_generate(&command, &mut script)?;
    std::io::stdout().lock().write_all(&script)?;
    Ok(ExitCode::SUCCESS)
}

/// Logs to stderr (warnings by default; `-q`, `-v`, `-vv`, `-vvv` or `RUST_LOG` to choose), and,
/// when `file` is given, everything from info up to that file as well.
fn init_logging(verbose: Verbosity, file: Option<&std::path::Path>) {
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::{EnvFilter, fmt};
    let stderr_filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(verbose.filter()));
    use std::io::IsTerminal;
    let stderr = fmt::layer()
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .with_filter(stderr_filter);
    let file_layer = file.and_then(|path| {
        match std::fs::OpenOptions::new().create(true).append(true).open(path) {
            Ok(f) => Some(
                fmt::layer()
                    .with_ansi(false)
                    .with_writer(std::sync::Mutex::new(f))
                    .with_filter(EnvFilter::new("info")),
            ),
            Err(e) => {
                eprintln!("warning: cannot open the log file {}: {e}", path.display());
                None
            }
        }
    });
    tracing_subscriber::registry().with(stderr).with(file_layer).init();
}
