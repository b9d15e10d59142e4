//! The SCC metric learner of DGLSS: `Linear(96w, 96w) → ReLU → Linear(96w, 64)` on the last
//! decoder features, whose per-class means become the prototypes of the semantic correlation
//! consistency loss. The loss itself lives with the other losses, not here.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::sparse::SparseError;
use crate::sparse::init::{param, uniform};
use lidar::rng::SplitMix64;

/// Random stream of the metric learner's initialisation.
const STREAM_INIT: u64 = 0x7363_635f_6d6c_6e72;

/// Output width of the metric learner in the paper.
pub const METRIC_DIM: usize = 64;

/// Shape and seed of a [`MetricLearner`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct MetricLearnerConfig {
    /// Input (and hidden) width: the decoder's last width, 96 at width 1.
    pub in_features: usize,
    /// Output width (64).
    pub out_features: usize,
    /// Seed of the initialisation.
    pub seed: u64,
}

impl MetricLearnerConfig {
    /// The paper's head on `in_features` decoder channels.
    pub fn new(in_features: usize) -> Self {
        MetricLearnerConfig { in_features, out_features: METRIC_DIM, seed: 0 }
    }

    /// The same with another seed.
    pub fn with_seed(self, seed: u64) -> Self {
        MetricLearnerConfig { seed, ..self }
    }

    /// Layers initialised as PyTorch's `nn.Linear` (weight and bias `U(±1/√fan_in)`), drawn
    /// from `seed`.
    pub fn init(&self, device: &Device) -> Result<MetricLearner, SparseError> {
        if self.in_features == 0 || self.out_features == 0 {
            return Err(SparseError::Config {
                key: "metric learner",
                detail: format!(
                    "{} → {} features: need at least 1 each",
                    self.in_features, self.out_features
                ),
            });
        }
        let mut rng = SplitMix64::for_stream(self.seed, STREAM_INIT, 0);
        let mut linear = |d_in: usize, d_out: usize| {
            let bound = 1.0 / (d_in as f64).sqrt();
            Linear {
                weight: param(uniform(&mut rng, d_in * d_out, bound), [d_in, d_out], device),
                bias: Some(param(uniform(&mut rng, d_out, bound), [d_out], device)),
            }
        };
        Ok(MetricLearner {
            fc1: linear(self.in_features, self.in_features),
            fc2: linear(self.in_features, self.out_features),
        })
    }
}

/// Two linear layers with a ReLU between them.
#[derive(Module, Debug)]
pub struct MetricLearner {
    /// `in → in`.
    pub fc1: Linear,
    /// `in → out`.
    pub fc2: Linear,
}

impl MetricLearner {
    /// # Shapes
    /// - `feats`: `[N, in]`, output `[N, out]`
    pub fn forward(&self, feats: Tensor<2>) -> Tensor<2> {
        self.fc2.forward(relu(self.fc1.forward(feats)))
    }
}
