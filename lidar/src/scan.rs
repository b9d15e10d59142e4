//! One LiDAR scan as every later stage sees it: points, remission and common labels.

use std::path::PathBuf;

use super::labels::Dataset;

/// Where a scan comes from. Label noise is keyed on [`ScanId::key`], so every peer derives the
/// same noisy labels for the same scan without shipping label files.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ScanId {
    /// The dataset whose layout and label ids the scan follows.
    pub dataset: Dataset,
    /// Sequence name (SemanticKITTI/POSS `NN`, nuScenes scene name, synthetic split name).
    pub sequence: String,
    /// Frame index within the sequence.
    pub frame: u32,
}

impl ScanId {
    /// A stable 64-bit key of this scan (FNV-1a over its fields): the same on every machine and
    /// every run, unlike `std`'s randomly seeded hasher.
    pub fn key(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u64::from(*b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        eat(self.dataset.letter().as_bytes());
        eat(&[0xff]);
        eat(self.sequence.as_bytes());
        eat(&[0xff]);
        eat(&self.frame.to_le_bytes());
        h
    }
}

/// A scan with its per-point common labels (0 = ignore). All vectors have the same length. A scan
/// of a split that publishes no labels (SemanticKITTI's test sequences) has every label 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// Where it comes from.
    pub id: ScanId,
    /// Point coordinates in metres, sensor frame.
    pub points: Vec<[f32; 3]>,
    /// Remission or intensity per point, as the file stores it.
    pub remission: Vec<f32>,
    /// Common label per point (see [`super::labels`]).
    pub labels: Vec<u8>,
}

impl Scan {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the scan has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// One scan of a split: its id and its two files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScanEntry {
    /// The scan's id (sequence or scene name, frame within it).
    pub id: ScanId,
    /// The points file.
    pub points: PathBuf,
    /// The label file; `None` in a split that publishes no labels (see
    /// [`super::kitti::has_labels`]).
    pub labels: Option<PathBuf>,
}
