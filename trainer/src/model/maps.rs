//! The kernel maps of one MinkUNet forward pass on the device: the data layer's [`UNetMaps`]
//! (built on the loader thread) uploaded once per batch, with each level's coordinates shared by
//! every sparse tensor of that level.

use std::sync::Arc;

use burn::tensor::{Device, Tensor};

use crate::sparse::{DeviceMap, SparseError, SparseTensor};
use lidar::kernel_map::{Coord, UNetMaps, unet_maps};

/// Number of stride-2 stages of MinkUNet (strides 1, 2, 4, 8, 16).
pub const UNET_DEPTH: usize = 4;
/// Kernel size of MinkUNet's stem convolution.
pub const STEM_KERNEL: u32 = 5;

/// Coordinates and device kernel maps of levels `0..=depth`.
#[derive(Clone, Debug)]
pub struct NetMaps {
    /// Coordinates of level `l` (stride `2^l`).
    pub coords: Vec<Arc<[Coord]>>,
    /// The stem's 5³ submanifold map at level 0.
    pub stem: DeviceMap,
    /// The 3³ submanifold map of each level.
    pub subm: Vec<DeviceMap>,
    /// `down[l]`: level `l` → `l + 1`.
    pub down: Vec<DeviceMap>,
    /// `up[l]`: level `l + 1` → `l`.
    pub up: Vec<DeviceMap>,
}

impl NetMaps {
    /// Uploads maps the data layer built.
    pub fn new(maps: &UNetMaps, device: &Device) -> Self {
        NetMaps {
            coords: maps.coords.iter().map(|c| Arc::from(c.as_slice())).collect(),
            stem: DeviceMap::new(&maps.stem, device),
            subm: maps.subm.iter().map(|m| DeviceMap::new(m, device)).collect(),
            down: maps.down.iter().map(|m| DeviceMap::new(m, device)).collect(),
            up: maps.up.iter().map(|m| DeviceMap::new(m, device)).collect(),
        }
    }

    /// Builds MinkUNet's maps (5³ stem, four stride-2 stages) over sorted, unique level-0
    /// coordinates and uploads them.
    pub fn build(coords: &[Coord], device: &Device) -> Result<Self, SparseError> {
        Ok(NetMaps::new(&unet_maps(coords, UNET_DEPTH, STEM_KERNEL)?, device))
    }

    /// Number of stride-2 stages.
    pub fn depth(&self) -> usize {
        self.down.len()
    }

    /// The input sparse tensor: `feats` `[N, C_in]` on the level-0 voxels, stride 1.
    pub fn input(&self, feats: Tensor<2>) -> Result<SparseTensor, SparseError> {
        SparseTensor::new(Arc::clone(&self.coords[0]), feats, 1)
    }
}
