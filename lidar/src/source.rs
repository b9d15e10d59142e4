//! The scans of a run's domains: a synthetic domain generated on the fly or a real dataset split
//! read from disk, behind one [`DatasetReader`], cut to the run's scan count.
//!
//! Which split a domain contributes: training always reads the source's `train` split;
//! evaluation reads `val` for SemanticKITTI and nuScenes (and their synthetic twins) and `target`
//! (sequence 03) for SemanticPOSS, as the paper does.

use std::path::{Path, PathBuf};

use protocol::run::{Domain, RealDataset, SyntheticDomain};

use crate::reader::{DatasetReader, NuScenesOptions, Split};
use crate::synth::{self, SynthSplit};
use crate::{DataError, Dataset, Scan, ScanId};

/// The seed of every synthetic domain: the domains are fixed datasets, not a function of the
/// run's training seed (which only decides weights, augmentation and batch order).
pub const SYNTHETIC_DATA_SEED: u64 = 0;

/// What a split is read for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// The source's training split.
    Train,
    /// A target's evaluation split.
    Evaluate,
}

/// The dataset whose label map, volume and sensor a domain follows.
pub fn dataset_of(domain: &Domain) -> Dataset {
    match domain {
        Domain::Synthetic(SyntheticDomain::Kitti)
        | Domain::Real { dataset: RealDataset::SemanticKitti, .. } => Dataset::SemanticKitti,
        Domain::Synthetic(SyntheticDomain::NuScenes)
        | Domain::Real { dataset: RealDataset::NuScenes, .. } => Dataset::NuScenes,
        Domain::Synthetic(SyntheticDomain::Poss)
        | Domain::Real { dataset: RealDataset::SemanticPoss, .. } => Dataset::SemanticPoss,
    }
}

/// The split name read for `purpose`.
pub fn split_name(dataset: Dataset, purpose: Purpose) -> &'static str {
    match (purpose, dataset) {
        (Purpose::Train, _) => "train",
        (Purpose::Evaluate, Dataset::SemanticPoss) => "target",
        (Purpose::Evaluate, _) => "val",
    }
}

/// Where a real dataset lives: the path the sweep gave, else `<data_root>/<dataset name>`.
pub fn real_root(domain: &Domain, data_root: Option<&Path>) -> Result<PathBuf, DataError> {
    match domain {
        Domain::Synthetic(_) => Err(DataError::invalid("domain", "synthetic domains have no root")),
        Domain::Real { path: Some(p), .. } => Ok(PathBuf::from(p)),
        Domain::Real { dataset, path: None } => match data_root {
            Some(root) => Ok(root.join(dataset.name())),
            None => Err(DataError::invalid(
                "data root",
                format!(
                    "{} has no path in the sweep and this peer was started without --data-root",
                    dataset.name()
                ),
            )),
        },
    }
}

/// A split of scans, read on demand, shareable with a loader thread.
pub struct Source {
    inner: Box<dyn DatasetReader + Send + Sync>,
    /// Positions of the kept scans in `inner` (all of them, or an evenly spaced subset).
    keep: Vec<usize>,
    name: String,
}

impl std::fmt::Debug for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Source({}, {} scans)", self.name, self.keep.len())
    }
}

impl Source {
    /// Opens `domain` for `purpose` with at most `scans` scans (0 = the whole split). A subset of
    /// a real split is evenly spaced over it, so it spans every sequence.
    pub fn open(
        domain: &Domain,
        purpose: Purpose,
        scans: u32,
        data_root: Option<&Path>,
    ) -> Result<Source, DataError> {
        Source::open_split(domain, split_name(dataset_of(domain), purpose), scans, data_root)
    }

    /// Opens split `split` of `domain` (`train`, `val`, `target`, or a real dataset's own split
    /// name) with at most `scans` scans, as [`Source::open`] does.
    pub fn open_split(
        domain: &Domain,
        split: &str,
        scans: u32,
        data_root: Option<&Path>,
    ) -> Result<Source, DataError> {
        let dataset = dataset_of(domain);
        let (inner, name): (Box<dyn DatasetReader + Send + Sync>, String) = match domain {
            Domain::Synthetic(d) => {
                let domain = synth::Domain::from_name(d.name())?;
                // A synthetic split has as many scans as asked; "whole split" means 1,000.
                let count = if scans == 0 { 1000 } else { scans };
                let s = SynthSplit::new(domain, split, count, SYNTHETIC_DATA_SEED)?;
                (Box::new(s), format!("{}/{split}", d.name()))
            }
            Domain::Real { .. } => {
                let root = real_root(domain, data_root)?;
                let s = Split::open(dataset, &root, split, &NuScenesOptions::default())?;
                (Box::new(s), format!("{}/{split}", domain.name()))
            }
        };
        let n = inner.len();
        if n == 0 {
            return Err(DataError::invalid("split", format!("{name} has no scans")));
        }
        let want = if scans == 0 { n } else { (scans as usize).min(n) };
        let keep = (0..want).map(|i| i * n / want).collect();
        Ok(Source { inner, keep, name })
    }

    /// `domain/split`, for messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The dataset whose labels and volume the scans follow.
    pub fn dataset(&self) -> Dataset {
        self.inner.dataset()
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.keep.len()
    }

    /// True when there are no scans (never, for an opened source).
    pub fn is_empty(&self) -> bool {
        self.keep.is_empty()
    }

    fn position(&self, index: usize) -> Result<usize, DataError> {
        self.keep.get(index).copied().ok_or_else(|| {
            DataError::invalid(
                "scan index",
                format!("{index} is past the end of {} ({} scans)", self.name, self.keep.len()),
            )
        })
    }

    /// The id of scan `index`.
    pub fn id(&self, index: usize) -> Result<ScanId, DataError> {
        self.inner.id(self.position(index)?)
    }

    /// Reads scan `index`.
    pub fn read(&self, index: usize) -> Result<Scan, DataError> {
        self.inner.read(self.position(index)?)
    }

    /// False for a split that publishes no labels (SemanticKITTI's `test`): its scans read with
    /// every label 0.
    pub fn labelled(&self) -> bool {
        self.inner.labelled()
    }

    /// The label file of scan `index` on disk, for a real dataset.
    pub fn label_file(&self, index: usize) -> Option<PathBuf> {
        self.inner.label_file(*self.keep.get(index)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_sources_read_the_papers_splits_and_cut_to_the_count() {
        let s = Source::open(&Domain::Synthetic(SyntheticDomain::Poss), Purpose::Evaluate, 3, None)
            .expect("synthetic");
        assert_eq!(s.len(), 3);
        assert_eq!(s.name(), "synthetic-poss/target");
        assert_eq!(s.dataset(), Dataset::SemanticPoss);
        let a = s.read(2).expect("scan");
        let b = synth::generate(synth::Domain::Poss, "target", 2, SYNTHETIC_DATA_SEED).expect("g");
        assert_eq!(a.points, b.scan.points, "the source is the generator, unchanged");
        let e = s.read(3).expect_err("past the end");
        assert!(e.to_string().contains("3 is past the end of synthetic-poss/target"), "{e}");
    }

    #[test]
    fn real_sources_name_the_missing_root() {
        let k = Domain::Real { dataset: RealDataset::SemanticKitti, path: None };
        let e = Source::open(&k, Purpose::Train, 0, None).expect_err("no root");
        assert!(e.to_string().contains("--data-root"), "{e}");
        let root = PathBuf::from("/nonexistent/datasets");
        assert_eq!(real_root(&k, Some(&root)).expect("root"), root.join("semantickitti"));
    }

    #[test]
    fn real_fixture_split_reads_through_the_source() {
        // The fixture holds one frame of sequence 00; the other training sequences are absent
        // and skipped by the reader.
        let kitti = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fixtures/semantickitti");
        let d = Domain::Real {
            dataset: RealDataset::SemanticKitti,
            path: Some(kitti.display().to_string()),
        };
        let s = Source::open(&d, Purpose::Train, 0, None).expect("fixture train split");
        assert_eq!(s.name(), "semantickitti/train");
        let scan = s.read(0).expect("fixture scan");
        assert_eq!(scan.id, s.id(0).expect("id"));
        assert!(!scan.points.is_empty());
    }
}
