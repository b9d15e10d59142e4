//! The training side of the sweep tool: LiDAR data (readers, synthetic domains, label noise,
//! augmentations, voxels and kernel maps), sparse convolution and MinkUNet in burn, and, in later
//! layers, losses, methods and the training loop.
//!
//! This crate is not the orchestration: it never touches Zenoh directly and knows nothing of
//! sweeps. It is plain synchronous code, so that every part can be tested without a network.

pub mod alloc;
pub mod data;
pub mod device;
pub mod loss;
pub mod method;
pub mod model;
pub mod peer;
pub mod sparse;
pub mod train;
