//! The loss layer's one error type: host-side index lists and tensors that do not fit together,
//! tensors that cannot be read back, and serialised DISC state that cannot be decoded, each named
//! with what and where.
//!
//! It is not for programming errors inside a loss: those are `expect("invariant: ...")`.

/// Everything that can go wrong computing a loss term or restoring loss state.
#[derive(Debug, thiserror::Error)]
pub enum LossError {
    /// Host-side inputs (labels, index pairs, coordinates) whose sizes or rows do not fit the
    /// tensors they describe.
    #[error("{what}: {detail}")]
    Shape {
        /// The loss input that is wrong ("SIFC coordinates", "NPN labels", ...).
        what: &'static str,
        /// What differs, with the numbers.
        detail: String,
    },

    /// A configuration value out of range.
    #[error("config {key}: {detail}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// What is wrong, with the value.
        detail: String,
    },

    /// A tensor that could not be copied to host memory.
    #[error("reading {what} back from the device: {detail}")]
    Read {
        /// The tensor.
        what: &'static str,
        /// The backend's message.
        detail: String,
    },

    /// Serialised state (a checkpoint part) that cannot be decoded.
    #[error("corrupt {what} at byte {offset}: {detail}")]
    Corrupt {
        /// The state ("DISC state").
        what: &'static str,
        /// Byte offset of the problem in the input.
        offset: usize,
        /// What is wrong, with the values found.
        detail: String,
    },
}

impl LossError {
    /// A [`LossError::Shape`].
    pub fn shape(what: &'static str, detail: impl Into<String>) -> Self {
        LossError::Shape { what, detail: detail.into() }
    }

    /// A [`LossError::Config`].
    pub fn config(key: &'static str, detail: impl Into<String>) -> Self {
        LossError::Config { key, detail: detail.into() }
    }
}
