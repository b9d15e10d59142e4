//! The segmentation networks: MinkUNet14/18/34 over sparse tensors ([`MinkUNet`]), the device
//! kernel maps one forward pass needs ([`NetMaps`]) and the SCC metric learner
//! ([`MetricLearner`]).
//!
//! Not here: losses, methods and the training loop; the sparse operations themselves are in
//! `sparse`.

pub mod maps;
pub mod minkunet;
pub mod network;
pub mod scc;

pub use maps::NetMaps;
pub use minkunet::{Depth, MinkUNet, MinkUNetConfig, MinkUNetOutput};
pub use network::Network;
pub use scc::{MetricLearner, MetricLearnerConfig};
