//! `coordinator::spec`: the very source of the coordinator's sweep format (parser, schema,
//! expansion, run ids), so the fuzzer tests the code `sweep validate` runs.

#[path = "../../../../coordinator/src/spec/mod.rs"]
pub mod spec;
