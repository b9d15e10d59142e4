//! The wire decoder on arbitrary bytes: decoding never panics, and whatever decodes survives a
//! round trip: its encoding decodes again, to a message that encodes to the same bytes (bytes,
//! not `==`, so that a NaN in a float field compares equal to itself).

#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::{MAX_MESSAGE_BYTES, decode, encode};

fuzz_target!(|bytes: &[u8]| {
    let Ok(message) = decode(bytes) else { return };
    let encoded = encode(&message);
    assert!(
        encoded.len() <= MAX_MESSAGE_BYTES,
        "{} encodes to {} bytes",
        message.kind(),
        encoded.len()
    );
    let again = match decode(&encoded) {
        Ok(again) => again,
        Err(error) => panic!("{} re-encoded does not decode: {error}", message.kind()),
    };
    assert_eq!(encode(&again), encoded, "{} changed in a round trip", message.kind());
});
