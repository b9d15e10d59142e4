//! The coordinator of the DGLSS-NL sweep tool: the scheduler of a sweep's runs (expanded by the
//! `spec` crate), the store, the checkpoint artifacts, the driver that serves peers over the bus,
//! and the reports. The `sweep` binary's command line lives beside this library in `src/cli`.

pub mod artifacts;
pub mod provenance;
pub mod report;
pub mod scheduler;
pub mod serve;
pub mod store;
pub mod tensorboard;
