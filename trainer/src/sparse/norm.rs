//! Batch normalisation over the active voxels of a sparse tensor: the features `[N, C]` are a
//! batch of `N` samples, so each channel is normalised by the mean and variance over every active
//! voxel of the batch (empty space takes no part).
//!
//! Training (an autodiff device and the layer's training flag on) uses the batch statistics and
//! updates running ones with momentum 0.1, as PyTorch's `BatchNorm1d` does: the running variance
//! takes the unbiased estimate `var · N / (N − 1)`, the normalisation the biased one. Evaluation
//! uses the running statistics. On flex, training-mode normalisation is one backend operation
//! with its own backward (`norm_fused`); elsewhere burn's `batch_norm_train`.

use burn::backend::Dispatch;
use burn::module::{Flag, Module, Param, RunningState};
use burn::tensor::module::{BatchNormTrainOutput, batch_norm, batch_norm_train};
use burn::tensor::{Device, Tensor};

use super::conv::runs_fused;
use super::error::SparseError;
use super::init::param;
use super::norm_fused::RowNormBackend;
use super::tensor::SparseTensor;

/// PyTorch's default `BatchNorm` ε.
pub const BN_EPSILON: f64 = 1e-5;
/// PyTorch's default `BatchNorm` momentum (the weight of the new batch in the running stats).
pub const BN_MOMENTUM: f64 = 0.1;

/// Batch norm over active voxels.
#[derive(Module, Debug)]
pub struct SparseBatchNorm {
    /// Scale γ `[C]`, starts at 1.
    pub gamma: Param<Tensor<1>>,
    /// Shift β `[C]`, starts at 0.
    pub beta: Param<Tensor<1>>,
    /// Running mean `[C]`, starts at 0.
    pub running_mean: RunningState<Tensor<1>>,
    /// Running (unbiased) variance `[C]`, starts at 1.
    pub running_var: RunningState<Tensor<1>>,
    /// Whether training behaviour is on (burn's `valid()` turns it off).
    pub training: Param<Flag>,
    /// Weight of the new batch in the running statistics.
    pub momentum: f64,
    /// Added to the variance before the square root.
    pub epsilon: f64,
}

impl SparseBatchNorm {
    /// A layer for `channels` channels with momentum [`BN_MOMENTUM`] and ε [`BN_EPSILON`].
    pub fn new(channels: usize, device: &Device) -> Self {
        SparseBatchNorm {
            gamma: param(vec![1.0; channels], [channels], device),
            beta: param(vec![0.0; channels], [channels], device),
            running_mean: RunningState::new(Tensor::zeros([channels], device)),
            running_var: RunningState::new(Tensor::ones([channels], device)),
            training: Param::from_bool(true),
            momentum: BN_MOMENTUM,
            epsilon: BN_EPSILON,
        }
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.gamma.dims()[0]
    }

    /// Normalises the features of `x`.
    ///
    /// # Shapes
    /// - `x`: `[N, C]`, output the same
    pub fn forward(&self, x: &SparseTensor) -> Result<SparseTensor, SparseError> {
        if x.channels() != self.channels() {
            return Err(SparseError::Channels {
                op: "batch norm",
                expected: self.channels(),
                got: x.channels(),
            });
        }
        Ok(x.with_feats(self.forward_feats(x.feats().clone())))
    }

    /// Normalises a feature matrix `[N, C]` (channel count checked by the caller).
    pub fn forward_feats(&self, feats: Tensor<2>) -> Tensor<2> {
        let n = feats.dims()[0];
        // One voxel has no variance to estimate: normalise with the running statistics instead.
        if feats.device().is_autodiff() && self.training.is_enabled() && n > 1 {
            self.forward_train(feats, n)
        } else {
            let device = feats.device();
            batch_norm(
                feats,
                self.gamma.val(),
                self.beta.val(),
                self.running_mean.value().to_device(&device),
                self.running_var.value().to_device(&device),
                self.epsilon,
            )
        }
    }

    fn forward_train(&self, feats: Tensor<2>, n: usize) -> Tensor<2> {
        let device = feats.device();
        let norm = if runs_fused(&device) { row_batch_norm } else { batch_norm_train };
        let r = norm(feats, self.gamma.val(), self.beta.val(), self.epsilon);
        let m = self.momentum;
        let unbiased = n as f64 / (n - 1) as f64;
        let mean = self
            .running_mean
            .value_sync()
            .to_device(&device)
            .mul_scalar(1.0 - m)
            .add(r.mean.detach().mul_scalar(m));
        let var = self
            .running_var
            .value_sync()
            .to_device(&device)
            .mul_scalar(1.0 - m)
            .add(r.variance.detach().mul_scalar(m * unbiased));
        self.running_mean.update(mean.detach());
        self.running_var.update(var.detach());
        // burn keeps an update pending until the next `value_sync`; commit it now, so records
        // (checkpoints) and evaluation read the statistics of every batch seen so far.
        self.running_mean.value_sync();
        self.running_var.value_sync();
        r.output
    }
}

/// Training-mode batch norm through the fused flex operation ([`super::norm_fused`]), returning
/// what burn's `batch_norm_train` returns.
fn row_batch_norm(
    feats: Tensor<2>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
) -> BatchNormTrainOutput<2> {
    let c = feats.dims()[1];
    let moments = <Dispatch as RowNormBackend>::row_moments(feats.clone().into_dispatch());
    let output = <Dispatch as RowNormBackend>::row_batch_norm(
        feats.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        moments.clone(),
        epsilon,
    );
    let moments = Tensor::<2>::from_dispatch(moments);
    BatchNormTrainOutput {
        output: Tensor::from_dispatch(output),
        mean: moments.clone().narrow(0, 0, 1).reshape([c]),
        variance: moments.narrow(0, 1, 1).reshape([c]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::{assert_close, values};
    use std::sync::Arc;

    /// Channel 0 = (1, 2, 3, 4, 5): mean 3, biased variance 2, unbiased 2.5.
    /// Channel 1 = (2, 2, 2, 2, 7): mean 3, biased variance 4, unbiased 5.
    fn input(device: &Device) -> SparseTensor {
        let coords: Arc<[lidar::kernel_map::Coord]> =
            (0..5).map(|i| [0, i, 0, 0]).collect::<Vec<_>>().into();
        let feats = Tensor::<2>::from_data(
            [[1.0f32, 2.0], [2.0, 2.0], [3.0, 2.0], [4.0, 2.0], [5.0, 7.0]],
            device,
        );
        SparseTensor::new(coords, feats, 1).expect("rows fit")
    }

    #[test]
    fn training_normalises_by_batch_statistics_and_updates_running_ones() {
        let device = Device::flex().autodiff();
        let bn = SparseBatchNorm::new(2, &device);
        let y = values(bn.forward(&input(&device)).expect("channels fit").into_feats());
        let (s0, s1) = ((2.0f64 + 1e-5).sqrt(), (4.0f64 + 1e-5).sqrt());
        let want: Vec<f64> = [(1.0, 2.0), (2.0, 2.0), (3.0, 2.0), (4.0, 2.0), (5.0, 7.0)]
            .iter()
            .flat_map(|&(a, b)| [(a - 3.0) / s0, (b - 3.0) / s1])
            .collect();
        assert_close(&y, &want, 1e-6, "normalised features");
        // Running: 0.9 · initial + 0.1 · batch (unbiased variance).
        assert_close(&values(bn.running_mean.value_sync()), &[0.3, 0.3], 1e-6, "running mean");
        assert_close(&values(bn.running_var.value_sync()), &[1.15, 1.4], 1e-6, "running var");

        // Evaluation uses the running statistics: (x − 0.3) / √(1.15 + ε) in channel 0.
        let eval = bn.valid();
        let plain = Device::flex();
        let y = values(eval.forward(&input(&plain)).expect("channels fit").into_feats());
        let want: Vec<f64> = [(1.0, 2.0), (2.0, 2.0), (3.0, 2.0), (4.0, 2.0), (5.0, 7.0)]
            .iter()
            .flat_map(|&(a, b)| {
                [(a - 0.3) / (1.15f64 + 1e-5).sqrt(), (b - 0.3) / (1.4f64 + 1e-5).sqrt()]
            })
            .collect();
        assert_close(&y, &want, 1e-6, "eval");
        // …and leaves them alone.
        assert_close(
            &values(eval.running_mean.value_sync()),
            &[0.3, 0.3],
            1e-6,
            "running mean after eval",
        );
    }

    #[test]
    fn gamma_and_beta_apply_and_channel_mismatch_is_an_error() {
        let device = Device::flex().autodiff();
        let mut bn = SparseBatchNorm::new(2, &device);
        bn.gamma = param(vec![2.0, 1.0], [2], &device);
        bn.beta = param(vec![0.0, -1.0], [2], &device);
        let y = values(bn.forward(&input(&device)).expect("channels fit").into_feats());
        assert_close(
            &[y[0], y[9]],
            &[2.0 * -2.0 / (2.0f64 + 1e-5).sqrt(), 4.0 / (4.0f64 + 1e-5).sqrt() - 1.0],
            1e-6,
            "affine",
        );
        let e = SparseBatchNorm::new(3, &device).forward(&input(&device)).expect_err("channels");
        assert!(e.to_string().contains("2 input channels, the layer expects 3"), "{e}");
    }
}
