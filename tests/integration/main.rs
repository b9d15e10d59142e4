//! The integration-test binary: behaviour across crates, over real loopback sockets.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a failing test should fail loudly

mod faults;
mod wire;
