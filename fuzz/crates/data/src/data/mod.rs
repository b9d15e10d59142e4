//! The modules of `trainer::data` that read files, and what they need.

#[path = "../../../../../trainer/src/data/error.rs"]
pub mod error;
#[path = "../../../../../trainer/src/data/kitti.rs"]
pub mod kitti;
#[path = "../../../../../trainer/src/data/labels.rs"]
pub mod labels;
#[path = "../../../../../trainer/src/data/nuscenes.rs"]
pub mod nuscenes;
#[path = "../../../../../trainer/src/data/reader.rs"]
pub mod reader;
#[path = "../../../../../trainer/src/data/scan.rs"]
pub mod scan;

pub use error::DataError;
pub use labels::{CLASS_NAMES, Dataset, IGNORE, NUM_CLASSES};
pub use scan::{Scan, ScanId};
