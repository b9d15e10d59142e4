//! `sweep`: the one binary of the DGLSS-NL sweep tool. Every subcommand lives in [`cli`].

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
