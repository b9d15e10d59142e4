//! The loss terms of the training recipes, each a small function of tensors and host-side
//! indices: class-weighted cross-entropy (`wce`) and the terms of DGLSS, NPN, DuNe's feature
//! consistency, TCL and DISC. Recipes combine them; this module holds no training state apart
//! from DISC's per-point thresholds.

pub mod wce;
