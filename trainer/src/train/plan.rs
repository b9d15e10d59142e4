//! What a run's spec means for training: the network, the batch content, the optimiser and its
//! schedule, resolved once and checked, so a bad spec fails before any work starts.

use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{AdamConfig, ModuleOptimizer, SgdConfig};
use protocol::run::{Arch, OptimizerKind, RunSpec};

use super::error::TrainError;
use super::lr::learning_rate;
use crate::model::{Depth, MinkUNetConfig};
use lidar::augment::{BeamModel, Sparsity};
use lidar::batch::{BatchConfig, MapConfig};
use lidar::noise::{NoiseConfig, NoiseKind};
use lidar::polarmix::PolarMixVariant;
use lidar::source::dataset_of;
use lidar::voxel::{Volume, VoxelConfig};
use lidar::{Dataset, NUM_CLASSES};

/// Random stream of the batch order and augmentations, apart from the parameter init's.
const STREAM_BATCHES: u64 = 0x6261_7463_6865_7321;

/// The resolved training configuration of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainPlan {
    /// The run spec everything below comes from (saved in every checkpoint).
    pub spec: RunSpec,
    /// The network.
    pub model: MinkUNetConfig,
    /// The batches.
    pub batch: BatchConfig,
}

/// The DGLSS sparsity augmentation for a source sensor: keep 30–70% of its beams. The beam
/// models are the datasets' sensors (HDL-64E as DGLSS projects it, HDL-32E, Pandora-40).
pub fn sparsity_of(dataset: Dataset) -> Sparsity {
    let beams = match dataset {
        Dataset::SemanticKitti => BeamModel::SEMANTIC_KITTI,
        Dataset::NuScenes => BeamModel { rows: 32, fov_up_deg: 10.67, fov_down_deg: -30.67 },
        Dataset::SemanticPoss => BeamModel { rows: 40, fov_up_deg: 7.0, fov_down_deg: -16.0 },
    };
    Sparsity { beams, ..Sparsity::SEMANTIC_KITTI }
}

/// The voxel grid of a dataset at the run's voxel size.
pub fn voxel_config(spec: &RunSpec, dataset: Dataset) -> Result<VoxelConfig, TrainError> {
    VoxelConfig::new(spec.model.voxel_size as f32, Volume::of(dataset))
        .map_err(|e| TrainError::config("model.voxel_size", e.to_string()))
}

impl TrainPlan {
    /// Resolves and checks `spec`.
    pub fn new(spec: &RunSpec) -> Result<TrainPlan, TrainError> {
        if spec.steps == 0 {
            return Err(TrainError::config("steps", "0 steps: need at least 1"));
        }
        if spec.checkpoint_every == 0 {
            return Err(TrainError::config("checkpoint_every", "0: need at least 1 step"));
        }
        if !(spec.optimizer.lr.is_finite() && spec.optimizer.lr > 0.0) {
            return Err(TrainError::config(
                "optimizer.lr",
                format!("{} is not a positive rate", spec.optimizer.lr),
            ));
        }
        let depth = match spec.model.arch {
            Arch::MinkUNet14 => Depth::MinkUNet14,
            Arch::MinkUNet18 => Depth::MinkUNet18,
            Arch::MinkUNet34 => Depth::MinkUNet34,
        };
        let model = MinkUNetConfig {
            depth,
            width: spec.model.width,
            in_channels: 1,
            num_classes: NUM_CLASSES,
            seed: spec.seed,
        };
        model.validate().map_err(|e| TrainError::config("model.width", e.to_string()))?;
        let source = dataset_of(&spec.source);
        let noise = NoiseConfig {
            kind: match spec.noise.kind {
                protocol::run::NoiseKind::Symmetric => NoiseKind::Symmetric,
                protocol::run::NoiseKind::Asymmetric => NoiseKind::Asymmetric,
            },
            rate: spec.noise.ratio,
            seed: spec.noise.seed,
            noise_ignored: spec.noise.ignored,
        };
        let polarmix = spec.components.polarmix.then_some(match spec.components.polarmix_variant {
            protocol::run::PolarMixVariant::Paper => PolarMixVariant::Paper,
            protocol::run::PolarMixVariant::Released => PolarMixVariant::Released,
            protocol::run::PolarMixVariant::CleanPaste => PolarMixVariant::CleanPaste,
        });
        let batch = BatchConfig {
            batch_size: spec.batch as usize,
            voxel: voxel_config(spec, source)?,
            sparsity: Some(sparsity_of(source)),
            polarmix,
            noise,
            maps: Some(MapConfig::MINKUNET),
            geometric: true,
            seed: spec.seed ^ STREAM_BATCHES,
            shuffle: true,
        };
        batch.validate().map_err(|e| TrainError::config("batch", e.to_string()))?;
        Ok(TrainPlan { spec: spec.clone(), model, batch })
    }

    /// A fresh optimiser: SGD with momentum (no dampening, as PyTorch) and weight decay, or Adam
    /// with PyTorch's ε = 1e-8 and the spec's weight decay.
    pub fn optimizer(&self) -> ModuleOptimizer {
        let o = &self.spec.optimizer;
        let decay = (o.weight_decay > 0.0).then(|| WeightDecayConfig::new(o.weight_decay as f32));
        match o.kind {
            OptimizerKind::Sgd => SgdConfig::new()
                .with_momentum((o.momentum > 0.0).then_some(MomentumConfig {
                    momentum: o.momentum,
                    dampening: 0.0,
                    nesterov: false,
                }))
                .with_weight_decay(decay)
                .init(),
            OptimizerKind::Adam => {
                AdamConfig::new().with_epsilon(1e-8).with_weight_decay(decay).init()
            }
        }
    }

    /// The learning rate of step `step` (0-based).
    pub fn lr(&self, step: u64) -> f64 {
        let o = &self.spec.optimizer;
        learning_rate(o.schedule, o.lr, step, self.spec.steps)
    }
}
