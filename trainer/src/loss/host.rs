//! Small helpers the losses share: host-side index and constant tensors, detached read-back of
//! probabilities, row normalisation and per-label column lookups. Nothing here is a loss.

use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::error::LossError;
use lidar::{IGNORE, NUM_CLASSES};

/// The logit column of a common label (`label − 1`), `None` for ignore and out-of-range labels.
pub(crate) fn column(label: u8) -> Option<usize> {
    (label != IGNORE && usize::from(label) <= NUM_CLASSES).then(|| usize::from(label) - 1)
}

/// A row-index tensor.
pub(crate) fn index(rows: &[u32], device: &Device) -> Tensor<1, Int> {
    let v: Vec<i64> = rows.iter().map(|&r| i64::from(r)).collect();
    Tensor::from_data(TensorData::new(v, [rows.len()]), device)
}

/// A `[rows, cols]` constant from row-major values.
pub(crate) fn matrix(v: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [rows, cols]), device)
}

/// A `[1]` loss as `f64`, for tests.
#[cfg(test)]
pub(crate) fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

/// A `[rows, C]` feature matrix from rows, for tests.
#[cfg(test)]
pub(crate) fn rows<const C: usize>(rows: &[[f32; C]], device: &Device) -> Tensor<2> {
    matrix(rows.iter().flatten().copied().collect(), rows.len(), C, device)
}

/// The `[1]` zero every loss returns when it has nothing to average.
pub(crate) fn zero(device: &Device) -> Tensor<1> {
    Tensor::zeros([1], device)
}

/// Rows scaled to unit L2 norm (`x / max(‖x‖, 1e-12)`, PyTorch's `F.normalize`). The floor is
/// taken before the square root, so an all-zero row (a dead ReLU) gets a zero gradient, not
/// `0 · ∞`.
pub(crate) fn l2_normalise(x: Tensor<2>) -> Tensor<2> {
    let norm = x.clone().square().sum_dim(1).clamp_min(1e-24).sqrt();
    x / norm
}

/// Copies a tensor to host memory as `f32`, detached.
pub(crate) fn read<const D: usize>(
    t: Tensor<D>,
    what: &'static str,
) -> Result<Vec<f32>, LossError> {
    t.try_into_vec_as::<f32>().map_err(|e| LossError::Read { what, detail: e.to_string() })
}

/// Softmax probabilities of `[N, C]` logits on the host, row-major, detached (the confidence
/// rules of the losses choose sets and targets; they carry no gradient).
pub(crate) fn probabilities(logits: &Tensor<2>, what: &'static str) -> Result<Vec<f32>, LossError> {
    read(softmax(logits.clone().detach(), 1), what)
}

/// The most probable column of a probability row and its probability (first on ties).
pub(crate) fn argmax(row: &[f32]) -> (usize, f32) {
    let mut best = (0, f32::NEG_INFINITY);
    for (c, &p) in row.iter().enumerate() {
        if p > best.1 {
            best = (c, p);
        }
    }
    best
}

/// Checks that a `[N, C]` tensor has `rows` rows (and `cols` columns, when given).
pub(crate) fn check_rows(
    what: &'static str,
    t: &Tensor<2>,
    rows: usize,
    cols: Option<usize>,
) -> Result<(), LossError> {
    let [n, c] = t.dims();
    if n != rows || cols.is_some_and(|k| k != c) {
        let want = cols.map_or(format!("{rows} rows"), |k| format!("[{rows}, {k}]"));
        return Err(LossError::shape(what, format!("tensor is [{n}, {c}], expected {want}")));
    }
    Ok(())
}

/// Checks that every pair indexes inside `[0, a) × [0, b)`.
pub(crate) fn check_pairs(
    what: &'static str,
    pairs: &[(u32, u32)],
    a: usize,
    b: usize,
) -> Result<(), LossError> {
    if let Some((j, p)) =
        pairs.iter().enumerate().find(|(_, p)| p.0 as usize >= a || p.1 as usize >= b)
    {
        return Err(LossError::shape(
            what,
            format!("pair {j} is {p:?}, rows must be below ({a}, {b})"),
        ));
    }
    Ok(())
}
