//! Command-line front end: argument parsing, logging set-up and the dispatch to one module per
//! group of subcommands. Only this layer prints to the terminal or exits the process.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod data_cmds;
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
}

/// Parses the command line, runs the subcommand and turns its outcome into an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    let outcome = match cli.command {
        Command::Validate(args) => spec_cmds::validate(&args),
        Command::Expand(args) => spec_cmds::expand(&args),
        Command::Data(command) => data_cmds::run(command),
    };
    match outcome {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}
