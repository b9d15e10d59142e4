//! The training loop of one run: a [`TrainPlan`] resolved from the run's [`protocol::RunSpec`],
//! the network (`model::Network`: MinkUNet and the SCC metric learner), the optimiser (SGD with
//! momentum, weight decay and cosine annealing, or Adam), checkpoints in a documented file
//! format ([`checkpoint`]), progress events and a cancel flag ([`train`]).
//!
//! Everything a step does is a function of the plan, the step index and the state saved in a
//! checkpoint: batch `b` is built from counter-based random streams of the seed (see
//! `lidar::batch`), parameters start from the seed, and a checkpoint holds the model, the
//! optimiser and the method's own state. So a run resumed from a checkpoint continues bit for bit
//! as if it had never stopped (on the same backend and machine type).
//!
//! Not here: the loss terms (`loss`), the recipes that combine them (`method`), and any
//! networking (the trainer peer loop sends the events this loop emits).

pub mod checkpoint;
pub mod error;
pub mod lr;
pub mod plan;
pub mod run;

pub use checkpoint::{BestModel, Checkpoint, Validation};
pub use error::TrainError;
pub use plan::TrainPlan;
pub use run::{StepReport, TrainEvent, TrainOutcome, Validator, train};

#[cfg(test)]
pub(crate) mod recipe_tests;
#[cfg(test)]
pub(crate) mod tests;
