//! Sparse 3-D convolution on burn tensors: the [`SparseTensor`] (host coordinates, device
//! features, tensor stride), kernel maps on the device ([`DeviceMap`]), gather–GEMM–scatter
//! convolution ([`sparse_conv`], [`SparseConv`]) for submanifold, stride-2 and transposed maps,
//! batch norm over active voxels ([`SparseBatchNorm`]), ReLU, residual sums and skip
//! concatenation, all differentiable.
//!
//! This module does not build kernel maps (the data layer does, in `data::kernel_map`) and knows
//! nothing of MinkUNet's layout (that is `model`).

pub mod conv;
pub mod error;
pub mod fused;
pub mod init;
pub mod map;
pub mod norm;
pub mod norm_fused;
pub mod tensor;
#[cfg(test)]
pub(crate) mod testing;

pub use conv::{
    SparseConv, SparseConvConfig, runs_fused, sparse_conv, sparse_conv_backward,
    sparse_conv_composed,
};
pub use error::SparseError;
pub use map::{DeviceMap, OffsetPairs};
pub use norm::SparseBatchNorm;
pub use tensor::SparseTensor;
