//! Kernel maps on the device: the data layer's per-offset (input rows, output rows) index lists
//! ([`KernelMap`]) as two integer tensors (every non-identity pair, offset after offset) and the
//! range of each non-empty offset in them, built once per batch and shared by every layer that
//! uses the same coordinates.
//!
//! A convolution gathers and scatters with each offset's own index range, so its backward
//! touches only the rows of that offset; it never slices one shared gathered float buffer
//! (whose slices' backward would each allocate a full-size zero tensor). Slicing the integer
//! index tensors is not differentiated and costs nothing of the kind.

use burn::tensor::{Device, Int, Tensor, TensorData};

use lidar::kernel_map::KernelMap;

/// The pairs of one kernel offset: a range of [`DeviceMap::inputs`] and [`DeviceMap::outputs`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OffsetPairs {
    /// The offset's index into the kernel (and into the weight's first axis).
    pub k: usize,
    /// First pair in the flat index tensors.
    pub start: usize,
    /// Number of pairs.
    pub len: usize,
}

/// A kernel map on the device.
#[derive(Clone, Debug)]
pub struct DeviceMap {
    kernel_volume: usize,
    num_inputs: usize,
    num_outputs: usize,
    num_pairs: usize,
    /// The offset whose pairs are exactly `(i, i)` for every row (a submanifold centre): it is a
    /// plain matrix product, no gather or scatter.
    identity: Option<usize>,
    offsets: Vec<OffsetPairs>,
    /// Input rows of every listed offset's pairs, offset after offset.
    inputs: Tensor<1, Int>,
    /// Output rows, unique within one offset.
    outputs: Tensor<1, Int>,
    /// Pair counts of every offset (empty ones included), for FLOP accounting.
    counts: Vec<usize>,
}

impl DeviceMap {
    /// Uploads `map`'s index lists to `device`, skipping empty offsets.
    pub fn new(map: &KernelMap, device: &Device) -> Self {
        let n_in = map.num_inputs();
        let n_out = map.num_outputs();
        let mut identity = None;
        let mut offsets = Vec::new();
        let (mut inputs, mut outputs) = (Vec::new(), Vec::new());
        let mut counts = Vec::with_capacity(map.kernel_volume());
        for k in 0..map.kernel_volume() {
            let (input, output) = map.pairs(k);
            counts.push(input.len());
            if input.is_empty() {
                continue;
            }
            let is_identity = identity.is_none()
                && n_in == n_out
                && input.len() == n_in
                && input
                    .iter()
                    .zip(output)
                    .enumerate()
                    .all(|(r, (&i, &o))| i as usize == r && o as usize == r);
            if is_identity {
                identity = Some(k);
                continue;
            }
            offsets.push(OffsetPairs { k, start: inputs.len(), len: input.len() });
            inputs.extend_from_slice(input);
            outputs.extend_from_slice(output);
        }
        DeviceMap {
            kernel_volume: map.kernel_volume(),
            num_inputs: n_in,
            num_outputs: n_out,
            num_pairs: map.num_pairs(),
            identity,
            offsets,
            inputs: index_tensor(&inputs, device),
            outputs: index_tensor(&outputs, device),
            counts,
        }
    }

    /// Number of kernel offsets (27 for 3³, 125 for 5³, 8 for 2³).
    pub fn kernel_volume(&self) -> usize {
        self.kernel_volume
    }

    /// Rows of the input coordinate set.
    pub fn num_inputs(&self) -> usize {
        self.num_inputs
    }

    /// Rows of the output coordinate set.
    pub fn num_outputs(&self) -> usize {
        self.num_outputs
    }

    /// Total number of pairs (the identity offset included): a forward costs
    /// `2 · num_pairs · c_in · c_out` FLOPs.
    pub fn num_pairs(&self) -> usize {
        self.num_pairs
    }

    /// Pair count of each offset, empty ones included.
    pub fn counts(&self) -> &[usize] {
        &self.counts
    }

    /// The identity offset, if the map has one.
    pub fn identity(&self) -> Option<usize> {
        self.identity
    }

    /// The non-empty, non-identity offsets.
    pub fn offsets(&self) -> &[OffsetPairs] {
        &self.offsets
    }

    /// Input rows of every listed offset, `[Σ len]`.
    pub fn inputs(&self) -> &Tensor<1, Int> {
        &self.inputs
    }

    /// Output rows of every listed offset, `[Σ len]`.
    pub fn outputs(&self) -> &Tensor<1, Int> {
        &self.outputs
    }

    /// The input rows of one offset, `[p.len]`.
    pub fn input_rows(&self, p: &OffsetPairs) -> Tensor<1, Int> {
        self.inputs.clone().narrow(0, p.start, p.len)
    }

    /// The output rows of one offset, `[p.len]`.
    pub fn output_rows(&self, p: &OffsetPairs) -> Tensor<1, Int> {
        self.outputs.clone().narrow(0, p.start, p.len)
    }
}

/// A `[len]` integer tensor of row indices.
fn index_tensor(rows: &[u32], device: &Device) -> Tensor<1, Int> {
    // Rows fit in i32: the data layer rejects coordinate sets of 2^31 voxels or more.
    let data: Vec<i32> = rows.iter().map(|&r| r as i32).collect();
    Tensor::from_data(TensorData::new(data, [rows.len()]), device)
}
