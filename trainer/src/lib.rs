//! The training side of the sweep tool, on burn: sparse convolution, MinkUNet, the loss terms,
//! the methods' recipes and the training loop; the trainer peer. The data it trains on (readers,
//! synthetic domains, noise, augmentations, voxels, kernel maps, batches) is the `lidar` crate.
//!
//! Layers, each importing only those below it: `train` → `method` → {`loss`, `model`} →
//! `sparse`; `peer` drives `train` from the bus.
//!
//! This crate is not the orchestration: it never touches Zenoh directly and knows nothing of
//! sweeps. It is plain synchronous code, so that every part can be tested without a network.

pub mod alloc;
pub mod device;
pub mod export;
#[cfg(all(test, feature = "gpu"))]
mod gpu_parity;
pub mod loss;
pub mod method;
pub mod model;
pub mod peer;
pub mod sparse;
pub mod train;
