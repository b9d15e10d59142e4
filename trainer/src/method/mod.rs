//! Training recipes: which loss terms a run's method computes on a batch, with which weights.
//!
//! An [`Objective`] is built once per run from its plan and the training set's class counts; each
//! step it turns the network's outputs on a [`Batch`] into named loss terms and their weighted
//! total. Recipes with state of their own (DISC's thresholds) save it through
//! [`Objective::state`] into checkpoints.

use burn::tensor::{Device, Tensor};

use crate::data::NUM_CLASSES;
use crate::data::batch::{Batch, VoxelBatch};
use crate::loss::wce::{ClassCounts, weighted_cross_entropy};
use crate::model::{MinkUNetOutput, NetMaps};
use crate::train::{Network, TrainError, TrainPlan};

/// A step's loss: the total to differentiate and each term as reported in progress events.
#[derive(Clone, Debug)]
pub struct Terms {
    /// The weighted sum of the terms, shape `[1]`.
    pub total: Tensor<1>,
    /// Each term before weighting, by name.
    pub parts: Vec<(&'static str, Tensor<1>)>,
}

/// The loss of one run's recipe.
#[derive(Clone, Debug)]
pub struct Objective {
    class_weights: [f64; NUM_CLASSES],
}

/// Runs the network over one voxel batch.
pub fn forward(
    net: &Network,
    batch: &VoxelBatch,
    device: &Device,
) -> Result<(MinkUNetOutput, NetMaps), TrainError> {
    let maps = batch.maps.as_ref().ok_or_else(|| {
        TrainError::config("batch", "the loader was not asked to build kernel maps")
    })?;
    let maps = NetMaps::new(maps, device);
    let input = maps.input(Tensor::ones([batch.coords.len(), 1], device))?;
    let out = net.unet.forward(input, &maps)?;
    Ok((out, maps))
}

impl Objective {
    /// The objective of `plan`'s method.
    pub fn new(_plan: &TrainPlan, counts: &ClassCounts) -> Result<Objective, TrainError> {
        Ok(Objective { class_weights: counts.weights() })
    }

    /// The loss terms of one batch.
    pub fn losses(
        &mut self,
        net: &Network,
        batch: &Batch,
        device: &Device,
    ) -> Result<Terms, TrainError> {
        let (out, _maps) = forward(net, &batch.weak, device)?;
        let wce = weighted_cross_entropy(
            out.logits.into_feats(),
            &batch.weak.labels,
            &self.class_weights,
        );
        Ok(Terms { total: wce.clone(), parts: vec![("wce", wce)] })
    }

    /// The recipe's own state, for checkpoints (empty when it has none).
    pub fn state(&self) -> Vec<u8> {
        Vec::new()
    }

    /// Restores [`Objective::state`].
    pub fn load_state(&mut self, bytes: &[u8]) -> Result<(), TrainError> {
        if bytes.is_empty() {
            Ok(())
        } else {
            Err(TrainError::Checkpoint(format!(
                "method state of {} bytes for a recipe without state",
                bytes.len()
            )))
        }
    }
}
