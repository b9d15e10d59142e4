//! The evaluation side of the sweep tool: the paper's scoring protocol (confusion matrix, IoU,
//! mIoU with the SemanticPOSS rules, things and stuff, AM and HM), inference of a trained
//! MinkUNet over a target split, the paper's Fig. 3, and an export that an outside evaluator can
//! score; in a later layer, the evaluator peer loop.
//!
//! - [`score`]: pure scoring, counts in, numbers out; it never reads files or talks to the
//!   network.
//! - [`infer`]: batches of scans → voxels → forward in evaluation mode → per-point classes → a
//!   [`Confusion`], with progress, cancellation and per-point predictions of chosen scans.
//! - [`figure`]: Fig. 3 as PNG (ground truth, prediction, errors, per-class histogram).
//! - [`export`]: predictions and ground truth as SemanticKITTI `.label` files plus this crate's
//!   scores as JSON, checked by `reference/score.py`.

pub mod export;
pub mod figure;
pub mod infer;
pub mod peer;
pub mod predictions;
pub mod score;
pub mod validate;

pub use export::{ExportError, ExportReport, export};
pub use figure::{FigureConfig, FigureError};
pub use infer::{
    InferConfig, InferError, InferProgress, Inference, ScanPrediction, infer, predict,
};
pub use score::{Confusion, DomainScore, MeanDefinition, Means, ScoreError, ScoringRule, means};
