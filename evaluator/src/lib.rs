//! The evaluation side of the sweep tool: the paper's scoring protocol (confusion matrix, IoU,
//! mIoU with the SemanticPOSS rules, things and stuff, AM and HM) and, in later layers,
//! inference over a target split and the evaluator peer loop.
//!
//! Scoring is pure: counts in, numbers out. It never reads files or talks to the network.

pub mod score;

pub use score::{Confusion, DomainScore, MeanDefinition, Means, ScoreError, ScoringRule, means};
