//! The wire protocol of the sweep tool and the only crate that touches the zenoh API.
//!
//! - [`message`]: every message a coordinator and its peers exchange, inside a versioned
//!   envelope ([`codec`]) encoded with bincode 2 under a hard allocation bound.
//! - [`keys`]: the key expressions, all under one versioned prefix and a sweep namespace.
//! - [`bus`]: a thin typed layer over a zenoh `Session` (put, query with timeout, queryable,
//!   liveliness token and subscriber).
//! - [`run`]: the resolved configuration of one run, which assignments carry.
//!
//! What this crate is not: it holds no scheduling logic, no training and no files. Internal types
//! of the other crates convert to these at their edges; only these types go on the wire.

pub mod bus;
pub mod codec;
pub mod keys;
pub mod message;
pub mod peer;
pub mod run;
pub mod transfer;

pub use bus::{Bus, BusConfig, BusError, Liveness, Mode};
pub use codec::{DecodeError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, decode, encode};
pub use keys::{KeyError, Keys};
pub use message::*;
