//! The integration-test binary: behaviour across crates, over real loopback sockets.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a failing test should fail loudly

mod chaos;
mod cluster;
mod faults;
mod partition;
mod report_page;
mod security;
mod wire;
