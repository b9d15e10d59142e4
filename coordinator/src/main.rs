//! `sweep`: the one binary of the DGLSS-NL sweep tool. Every subcommand lives in [`cli`].

mod cli;

/// mimalloc, keeping freed memory: see `trainer::alloc` (training steps fault their tensors'
/// pages back in otherwise).
#[global_allocator]
static ALLOCATOR: trainer::alloc::Allocator = trainer::alloc::Allocator;

fn main() -> std::process::ExitCode {
    trainer::alloc::keep_freed_memory();
    cli::main()
}
