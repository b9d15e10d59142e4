//! Prediction files in each dataset's own submission format, for `sweep predict`:
//!
//! - SemanticKITTI and SemanticPOSS: `sequences/<seq>/predictions/<frame:06>.label`, one
//!   little-endian `u32` per point, the class in the low 16 bits (instance 0), as the
//!   semantic-kitti-api's `evaluate_semantics.py` reads them;
//! - nuScenes-lidarseg: `lidarseg/<split>/<sample_data_token>_lidarseg.bin`, one `u8` per point,
//!   as the devkit's lidarseg evaluation reads them (the token is the ground-truth file's; a
//!   generated scan, which has none, is named `<scene>-<frame:06>`).
//!
//! The class is the dataset's raw id ([`Dataset::raw_of`]), or with [`LabelIds::Common`] the
//! common label 1..=10 itself.

use std::path::{Path, PathBuf};

use lidar::{Dataset, ScanId};

use crate::export::{ExportError, is_plain_name};

/// Which ids the files hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelIds {
    /// The dataset's raw ids, for its own devkit.
    Raw,
    /// The common labels 0..=10 of this tool.
    Common,
}

/// The file of a scan's predictions, relative to the output directory. `label_file` is the
/// scan's ground-truth file on disk, if it has one. `split` names nuScenes' folder.
pub fn relative_path(
    id: &ScanId,
    label_file: Option<&Path>,
    split: &str,
) -> Result<PathBuf, ExportError> {
    let bad =
        || ExportError::BadSequence { index: id.frame as usize, sequence: id.sequence.clone() };
    if !is_plain_name(&id.sequence) || !is_plain_name(split) {
        return Err(bad());
    }
    Ok(match id.dataset {
        Dataset::SemanticKitti | Dataset::SemanticPoss => PathBuf::from("sequences")
            .join(&id.sequence)
            .join("predictions")
            .join(format!("{:06}.label", id.frame)),
        Dataset::NuScenes => {
            let token = label_file
                .and_then(Path::file_name)
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix("_lidarseg.bin"))
                .map_or_else(|| format!("{}-{:06}", id.sequence, id.frame), str::to_owned);
            if !is_plain_name(&token) {
                return Err(bad());
            }
            PathBuf::from("lidarseg").join(split).join(format!("{token}_lidarseg.bin"))
        }
    })
}

/// The bytes of a prediction file for `classes` (common labels, one per point).
pub fn encode(dataset: Dataset, classes: &[u8], ids: LabelIds) -> Vec<u8> {
    let id = |c: u8| match ids {
        LabelIds::Raw => dataset.raw_of(c),
        LabelIds::Common => u32::from(c),
    };
    match dataset {
        Dataset::SemanticKitti | Dataset::SemanticPoss => {
            classes.iter().flat_map(|&c| id(c).to_le_bytes()).collect()
        }
        // Every nuScenes raw id is below 32.
        Dataset::NuScenes => classes.iter().map(|&c| id(c) as u8).collect(),
    }
}

/// Writes `bytes` to `dir/relative`, creating its folders.
pub fn write(dir: &Path, relative: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    let path = dir.join(relative);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|source| ExportError::Io {
            op: "create",
            path: parent.to_path_buf(),
            source,
        })?;
    }
    std::fs::write(&path, bytes).map_err(|source| ExportError::Io { op: "write", path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(dataset: Dataset, sequence: &str, frame: u32) -> ScanId {
        ScanId { dataset, sequence: sequence.into(), frame }
    }

    #[test]
    fn files_are_where_each_devkit_looks_for_them() {
        let k = relative_path(&id(Dataset::SemanticKitti, "08", 7), None, "val").unwrap();
        assert_eq!(k, Path::new("sequences/08/predictions/000007.label"));
        let gt = Path::new("/data/nu/lidarseg/v1.0-trainval/abc123_lidarseg.bin");
        let n = relative_path(&id(Dataset::NuScenes, "scene-0003", 2), Some(gt), "val").unwrap();
        assert_eq!(n, Path::new("lidarseg/val/abc123_lidarseg.bin"));
        let generated = relative_path(&id(Dataset::NuScenes, "val", 2), None, "val").unwrap();
        assert_eq!(generated, Path::new("lidarseg/val/val-000002_lidarseg.bin"));
        assert!(relative_path(&id(Dataset::SemanticPoss, "../x", 0), None, "target").is_err());
    }

    #[test]
    fn raw_ids_in_each_format_and_common_ids_on_request() {
        // car, vegetation: SemanticKITTI 10 and 70 as u32; nuScenes 17 and 30 as u8.
        let k = encode(Dataset::SemanticKitti, &[1, 10], LabelIds::Raw);
        assert_eq!(k, [10, 0, 0, 0, 70, 0, 0, 0]);
        assert_eq!(encode(Dataset::NuScenes, &[1, 10], LabelIds::Raw), [17, 30]);
        assert_eq!(encode(Dataset::SemanticPoss, &[6], LabelIds::Raw), [4, 0, 0, 0]);
        assert_eq!(encode(Dataset::NuScenes, &[1, 10], LabelIds::Common), [1, 10]);
    }
}
