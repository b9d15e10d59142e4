//! The wire protocol of the sweep tool and the only crate that touches the zenoh API.
//!
//! - [`message`]: every message a coordinator and its peers exchange, inside a versioned
//!   envelope ([`codec`]) encoded with bincode 2 under a hard allocation bound.
//! - [`keys`]: the key expressions, all under one versioned prefix and a sweep namespace.
//! - [`bus`]: a thin typed layer over a zenoh `Session` (put, query with timeout, queryable,
//!   liveliness token and subscriber).
//! - [`run`]: the resolved configuration of one run, which assignments carry.
//!
//! [`bus`], [`peer`] and [`transfer`] are behind the default `bus` feature: without it the crate
//! is the wire types and codec alone, with no Zenoh or tokio in its dependency tree.
//!
//! What this crate is not: it holds no scheduling logic, no training and no files. Internal types
//! of the other crates convert to these at their edges; only these types go on the wire.

#[cfg(feature = "bus")]
pub mod bus;
pub mod codec;
pub mod keys;
pub mod message;
#[cfg(feature = "bus")]
pub mod peer;
pub mod run;
#[cfg(feature = "bus")]
pub mod transfer;

#[cfg(feature = "bus")]
pub use bus::{Bus, BusConfig, BusError, Liveness, Mode};
pub use codec::{DecodeError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, decode, encode};
pub use keys::{KeyError, Keys};
pub use message::*;
