//! LiDAR data: one scan type, the label maps of the three datasets to the 10 common classes,
//! readers for the real on-disk layouts and the synthetic domains that imitate them, label noise,
//! augmentations and PolarMix, voxelisation and kernel maps, training batches and their loader,
//! and the split a run's domain contributes ([`source`]).
//!
//! Pure data: no burn, no Zenoh, no tokio. Batches are plain `Vec`s and host-side kernel maps;
//! the trainer turns them into tensors.

pub mod augment;
pub mod batch;
pub mod error;
pub mod kernel_map;
pub mod kitti;
pub mod labels;
pub mod noise;
pub mod nuscenes;
pub mod polarmix;
pub mod reader;
pub mod rng;
pub mod scan;
pub mod source;
pub mod synth;
pub mod voxel;

pub use error::DataError;
pub use labels::{CLASS_NAMES, Dataset, IGNORE, NUM_CLASSES};
pub use scan::{Scan, ScanEntry, ScanId};
