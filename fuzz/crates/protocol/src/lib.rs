//! `protocol::{run, message, codec}`: the very source files of the protocol crate, so the fuzzer
//! tests the code the peers run. A new dependency of those files shows up here as a build error.

#[path = "../../../../protocol/src/codec.rs"]
pub mod codec;
#[path = "../../../../protocol/src/message.rs"]
pub mod message;
#[path = "../../../../protocol/src/run.rs"]
pub mod run;

pub use codec::{DecodeError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, decode, encode};
pub use message::*;
