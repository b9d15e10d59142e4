//! The coordinator of the DGLSS-NL sweep tool: sweep files and their expansion into runs
//! ([`spec`]). The scheduler, the store and the reports build on it; the `sweep` binary's
//! command line lives beside this library in `src/cli`.

pub mod artifacts;
pub mod report;
pub mod scheduler;
pub mod serve;
pub mod spec;
pub mod store;
