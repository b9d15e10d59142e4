//! The sparse layer's one error type: shapes and coordinate sets that do not fit together, named
//! with the operation and the numbers. Kernel-map construction errors of the data layer pass
//! through unchanged.
//!
//! It is not for programming errors inside an operation: those are `expect("invariant: ...")`.

use lidar::DataError;

/// Everything that can go wrong combining sparse tensors, kernel maps and layers.
#[derive(Debug, thiserror::Error)]
pub enum SparseError {
    /// A feature matrix whose row count is not the number of voxels it should describe.
    #[error("{op}: {got} feature rows for {expected} voxels")]
    Rows {
        /// The operation that found the mismatch.
        op: &'static str,
        /// Rows needed (voxels of the coordinate set or of the kernel map's input side).
        expected: usize,
        /// Rows present.
        got: usize,
    },

    /// A feature matrix whose channel count is not what the layer was built for.
    #[error("{op}: {got} input channels, the layer expects {expected}")]
    Channels {
        /// The operation (layer) that found the mismatch.
        op: &'static str,
        /// Channels the layer was built for.
        expected: usize,
        /// Channels present.
        got: usize,
    },

    /// A kernel map whose number of offsets does not match the layer's kernel.
    #[error("{op}: kernel map has {got} offsets, the layer's kernel has {expected}")]
    KernelVolume {
        /// The operation (layer).
        op: &'static str,
        /// The layer's kernel volume.
        expected: usize,
        /// The map's kernel volume.
        got: usize,
    },

    /// Two sparse tensors that must share a coordinate set (or stride) do not.
    #[error("{op}: {detail}")]
    Coords {
        /// The operation.
        op: &'static str,
        /// What differs, with the numbers.
        detail: String,
    },

    /// A layer or model configuration value out of range.
    #[error("config {key}: {detail}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// What is wrong, with the value.
        detail: String,
    },

    /// Building kernel maps from coordinates failed.
    #[error(transparent)]
    Data(#[from] DataError),
}
