//! The sparse tensor: active voxel coordinates on the host, their features on the device, and
//! the tensor stride (the voxel size of this level in input voxels).
//!
//! Coordinates are shared (`Arc`), so layers that keep the coordinate set (submanifold
//! convolutions, batch norm, ReLU, skip concatenation) copy nothing but a pointer.

use std::sync::Arc;

use burn::tensor::Tensor;
use burn::tensor::activation::relu;

use super::error::SparseError;
use lidar::kernel_map::Coord;

/// Active voxels with one feature row each.
#[derive(Clone, Debug)]
pub struct SparseTensor {
    coords: Arc<[Coord]>,
    feats: Tensor<2>,
    stride: u32,
}

impl SparseTensor {
    /// A sparse tensor over `coords` (sorted, unique, as the data layer builds them) with
    /// `feats` `[coords.len(), C]` at tensor stride `stride`.
    pub fn new(coords: Arc<[Coord]>, feats: Tensor<2>, stride: u32) -> Result<Self, SparseError> {
        let [rows, _] = feats.dims();
        if rows != coords.len() {
            return Err(SparseError::Rows {
                op: "sparse tensor",
                expected: coords.len(),
                got: rows,
            });
        }
        Ok(SparseTensor { coords, feats, stride })
    }

    /// The voxel coordinates (batch, x, y, z) in units of this level.
    pub fn coords(&self) -> &Arc<[Coord]> {
        &self.coords
    }

    /// The features `[N, C]`.
    pub fn feats(&self) -> &Tensor<2> {
        &self.feats
    }

    /// Takes the features out.
    pub fn into_feats(self) -> Tensor<2> {
        self.feats
    }

    /// The tensor stride (1 at the input, 16 at a MinkUNet's bottleneck).
    pub fn stride(&self) -> u32 {
        self.stride
    }

    /// Number of active voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there are no active voxels.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Number of feature channels.
    pub fn channels(&self) -> usize {
        self.feats.dims()[1]
    }

    /// The same voxels with new features of any width. Panics if the row count differs: callers
    /// derive `feats` from this tensor's own rows.
    pub fn with_feats(&self, feats: Tensor<2>) -> Self {
        assert_eq!(
            feats.dims()[0],
            self.coords.len(),
            "invariant: features derived from this tensor keep its rows"
        );
        SparseTensor { coords: Arc::clone(&self.coords), feats, stride: self.stride }
    }

    /// Element-wise `max(x, 0)` of the features.
    pub fn relu(self) -> Self {
        SparseTensor { feats: relu(self.feats), ..self }
    }

    /// Residual sum of two tensors on the same coordinates.
    pub fn add_residual(self, other: SparseTensor) -> Result<Self, SparseError> {
        check_same_voxels("residual add", &self, &other)?;
        if self.channels() != other.channels() {
            return Err(SparseError::Channels {
                op: "residual add",
                expected: self.channels(),
                got: other.channels(),
            });
        }
        Ok(SparseTensor { feats: self.feats.add(other.feats), ..self })
    }

    /// Feature concatenation `[self | other]` of two tensors on the same coordinates (a U-Net
    /// skip connection): `C = C_self + C_other`.
    pub fn cat(self, other: SparseTensor) -> Result<Self, SparseError> {
        check_same_voxels("skip concatenation", &self, &other)?;
        Ok(SparseTensor { feats: Tensor::cat(vec![self.feats, other.feats], 1), ..self })
    }
}

/// Checks that two tensors share stride and coordinate set (pointer equality first, then a full
/// comparison that names the first differing row).
fn check_same_voxels(
    op: &'static str,
    a: &SparseTensor,
    b: &SparseTensor,
) -> Result<(), SparseError> {
    if a.stride != b.stride {
        return Err(SparseError::Coords {
            op,
            detail: format!("tensor strides {} and {} differ", a.stride, b.stride),
        });
    }
    if Arc::ptr_eq(&a.coords, &b.coords) {
        return Ok(());
    }
    if a.coords.len() != b.coords.len() {
        return Err(SparseError::Coords {
            op,
            detail: format!("{} and {} voxels", a.coords.len(), b.coords.len()),
        });
    }
    if let Some(i) = a.coords.iter().zip(b.coords.iter()).position(|(x, y)| x != y) {
        return Err(SparseError::Coords {
            op,
            detail: format!("row {i}: coordinates {:?} and {:?} differ", a.coords[i], b.coords[i]),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::values;
    use burn::tensor::Device;

    fn tensor(coords: Vec<Coord>, feats: Vec<f32>, c: usize, stride: u32) -> SparseTensor {
        let n = coords.len();
        let device = Device::flex();
        let t = Tensor::<2>::from_data(burn::tensor::TensorData::new(feats, [n, c]), &device);
        SparseTensor::new(coords.into(), t, stride).expect("rows fit")
    }

    #[test]
    fn cat_add_and_relu_on_shared_coordinates() {
        let a = tensor(vec![[0, 0, 0, 0], [0, 1, 0, 0]], vec![1.0, -2.0, 3.0, -4.0], 2, 2);
        let b = tensor(vec![[0, 0, 0, 0], [0, 1, 0, 0]], vec![5.0, 6.0], 1, 2);
        let c = a.clone().cat(b).expect("same voxels");
        assert_eq!(c.channels(), 3);
        assert_eq!(c.stride(), 2);
        assert_eq!(values(c.into_feats()), vec![1.0, -2.0, 5.0, 3.0, -4.0, 6.0]);
        let s = a.clone().add_residual(a.clone()).expect("same voxels").relu();
        assert_eq!(values(s.into_feats()), vec![2.0, 0.0, 6.0, 0.0]);
    }

    #[test]
    fn mismatched_voxels_are_errors_that_name_the_difference() {
        let a = tensor(vec![[0, 0, 0, 0], [0, 1, 0, 0]], vec![1.0, 2.0], 1, 1);
        let b = tensor(vec![[0, 0, 0, 0], [0, 2, 0, 0]], vec![1.0, 2.0], 1, 1);
        let e = a.clone().cat(b).expect_err("coords differ");
        assert!(e.to_string().contains("row 1"), "{e}");
        let c = tensor(vec![[0, 0, 0, 0], [0, 1, 0, 0]], vec![1.0, 2.0], 1, 2);
        let e = a.clone().add_residual(c).expect_err("strides differ");
        assert!(e.to_string().contains("strides 1 and 2"), "{e}");
        let d = tensor(vec![[0, 0, 0, 0]], vec![1.0], 1, 1);
        let e = a.clone().cat(d).expect_err("sizes differ");
        assert!(e.to_string().contains("2 and 1 voxels"), "{e}");
        let device = Device::flex();
        let e = SparseTensor::new(a.coords().clone(), Tensor::zeros([3, 1], &device), 1)
            .expect_err("rows");
        assert!(e.to_string().contains("3 feature rows for 2 voxels"), "{e}");
    }
}
