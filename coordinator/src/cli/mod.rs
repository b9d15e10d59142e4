//! Command-line front end: argument parsing, logging set-up and the dispatch to one module per
//! group of subcommands. Only this layer prints to the terminal or exits the process.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod data_cmds;
mod report_cmds;
mod run_cmds;
mod spec_cmds;

/// Train and evaluate the DGLSS-NL benchmark's sweeps: domain generalisation of LiDAR semantic
/// segmentation under noisy labels (DuNe and its baselines).
#[derive(Parser, Debug)]
#[command(name = "sweep", version, propagate_version = true)]
struct Cli {
    /// More log output on stderr (-v: debug, -vv: trace). `RUST_LOG` overrides it.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,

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
}

/// Parses the command line, runs the subcommand and turns its outcome into an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let verbose = cli.verbose;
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
                Command::Report(args) => report_cmds::report(&args),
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
            ExitCode::FAILURE
        }
    }
}

/// Logs to stderr (warnings by default, `-v` for debug, `RUST_LOG` to choose), and, when `file`
/// is given, everything from info up to that file as well.
fn init_logging(verbose: u8, file: Option<&std::path::Path>) {
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::{EnvFilter, fmt};
    // Zenoh warns about routine things (e.g. a peer starting before anything answers it).
    let default = match verbose {
        0 => "warn,zenoh=error",
        1 => "debug,zenoh=warn",
        _ => "trace",
    };
    let stderr_filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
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
