//! The loss terms of the training recipes, each a small function of tensors and host-side
//! indices returning `[1]` tensors: class-weighted cross-entropy (`wce`), DGLSS's L_SIFC
//! (`sifc`) and L_SCC (`scc`), NPN's L_NL, L_CE and L_pen (`npn`), DuNe's dual-view feature
//! consistency L_FC (`consistency`), and the TCL (`tcl`) and DISC (`disc`) baselines. The voxel
//! correspondences they share (equal-coordinate pairs, parents, k nearest neighbours) are in
//! `matching`; their one error type is [`LossError`].
//!
//! Recipes combine the terms; this module holds no training state apart from DISC's per-point
//! thresholds ([`disc::DiscState`], serialisable for checkpoints).

pub mod consistency;
pub mod disc;
pub mod error;
mod host;
pub mod matching;
pub mod npn;
pub mod scc;
pub mod sifc;
pub mod tcl;
pub mod wce;

pub use error::LossError;
