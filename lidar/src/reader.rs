//! One API over the three real datasets: a [`Split`] lists its scan files (sorted, so the same
//! root always gives the same order) and reads a scan only when asked; [`Split::check`] validates
//! every file of the split and returns every problem, not just the first.
//!
//! [`DatasetReader`] is the trait that real splits and the synthetic domains
//! ([`super::synth::SynthSplit`]) share, so training and evaluation code does not care which it
//! has.

use std::path::{Path, PathBuf};

use super::error::{DataError, Result};
use super::labels::Dataset;
use super::scan::{Scan, ScanEntry, ScanId};
use super::{kitti, nuscenes};

/// A source of scans addressed by position: a real split on disk or a synthetic domain.
pub trait DatasetReader {
    /// The dataset whose layout and label ids the scans follow.
    fn dataset(&self) -> Dataset;
    /// Number of scans.
    fn len(&self) -> usize;
    /// True when there are no scans.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The id of scan `index`, without reading it.
    fn id(&self, index: usize) -> Result<ScanId>;
    /// Reads (or generates) scan `index`.
    fn read(&self, index: usize) -> Result<Scan>;
    /// The label file of scan `index` on disk; `None` for generated scans. Its name carries what
    /// the id does not (a nuScenes sample_data token), for files written beside it.
    fn label_file(&self, _index: usize) -> Option<PathBuf> {
        None
    }

    /// False when the split publishes no labels: its scans read with every label 0, to be
    /// predicted, not trained on or scored.
    fn labelled(&self) -> bool {
        true
    }
}

/// Where a nuScenes split's scene list and tables come from. The defaults look under the data
/// root: the first devkit version folder found, and the scene list `splits/<split>.txt`, else the
/// devkit's `splits.py` copied into the root.
#[derive(Clone, Debug, Default)]
pub struct NuScenesOptions {
    /// `v1.0-trainval`, `v1.0-mini`, ...; `None` picks the first present (see
    /// [`nuscenes::VERSIONS`]).
    pub version: Option<String>,
    /// A scene list file (plain text or `splits.py`); `None` uses the defaults above.
    pub scene_list: Option<PathBuf>,
}

/// A problem found by [`Split::check`].
#[derive(Debug)]
pub struct Problem {
    /// The scan's position in the split, or `None` for a problem of the split itself (a missing
    /// sequence directory).
    pub index: Option<usize>,
    /// What is wrong.
    pub error: DataError,
}

/// What [`Split::check`] found.
#[derive(Debug, Default)]
pub struct CheckReport {
    /// Scans checked.
    pub scans: usize,
    /// Points in the scans that passed.
    pub points: u64,
    /// Every problem, in split order.
    pub problems: Vec<Problem>,
}

impl CheckReport {
    /// True when nothing is wrong.
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// The scans of one split of one dataset, listed but not read.
#[derive(Clone, Debug)]
pub struct Split {
    dataset: Dataset,
    name: String,
    entries: Vec<ScanEntry>,
    /// Sequence directories the split names but the root lacks.
    missing: Vec<PathBuf>,
}

impl Split {
    /// Opens a named split of a dataset root: SemanticKITTI `train`/`val`/`test`, SemanticPOSS
    /// `target`/`train`/`all`, nuScenes any split name with a scene list (see
    /// [`NuScenesOptions`]).
    ///
    /// For SemanticKITTI/POSS a sequence directory the split names but the root lacks is skipped
    /// with a warning and reported by [`Split::check`]; if none is present, this is an error.
    pub fn open(dataset: Dataset, root: &Path, split: &str, nu: &NuScenesOptions) -> Result<Split> {
        match dataset {
            Dataset::SemanticKitti | Dataset::SemanticPoss => {
                let seqs: Vec<String> =
                    kitti::split_sequences(dataset, split)?.iter().map(|s| s.to_string()).collect();
                Split::kitti_sequences(dataset, root, split, &seqs)
            }
            Dataset::NuScenes => {
                let version = match &nu.version {
                    Some(v) => v.clone(),
                    None => nuscenes::find_version(root)?.to_string(),
                };
                let list = match &nu.scene_list {
                    Some(path) => path.clone(),
                    None => default_scene_list(root, split)?,
                };
                let scenes = nuscenes::read_scene_list(&list, split)?;
                if scenes.is_empty() {
                    return Err(DataError::invalid(
                        "split",
                        format!("{}: the scene list is empty", list.display()),
                    ));
                }
                Split::nuscenes_scenes(root, &version, split, Some(&scenes))
            }
        }
    }

    /// A SemanticKITTI/POSS split made of the given sequences.
    pub fn kitti_sequences(
        dataset: Dataset,
        root: &Path,
        name: &str,
        sequences: &[String],
    ) -> Result<Split> {
        let labelled = kitti::has_labels(dataset, name);
        let mut entries = Vec::new();
        let mut missing = Vec::new();
        for seq in sequences {
            let dir = root.join("sequences").join(seq).join("velodyne");
            if !dir.is_dir() {
                tracing::warn!(dir = %dir.display(), "sequence directory missing; split {name} skips it");
                missing.push(dir);
                continue;
            }
            for (frame, points) in kitti::list_sequence(root, seq)? {
                let labels = labelled.then(|| kitti::label_path_for(&points));
                entries.push(ScanEntry {
                    id: ScanId { dataset, sequence: seq.clone(), frame },
                    points,
                    labels,
                });
            }
        }
        if entries.is_empty() && !missing.is_empty() && missing.len() == sequences.len() {
            return Err(DataError::invalid(
                "split",
                format!(
                    "{}: split {name} names sequences {} and none of them is there",
                    root.display(),
                    sequences.join(", ")
                ),
            ));
        }
        Ok(Split { dataset, name: name.to_string(), entries, missing })
    }

    /// A nuScenes split: the scans of the named scenes (all scenes when `None`), joined through
    /// the tables of `<root>/<version>`.
    pub fn nuscenes_scenes(
        root: &Path,
        version: &str,
        name: &str,
        scenes: Option<&[String]>,
    ) -> Result<Split> {
        let dir = nuscenes::Tables::dir(root, version);
        let tables = nuscenes::Tables::load(&dir)?;
        let entries = tables.join(root, &dir, scenes)?;
        Ok(Split {
            dataset: Dataset::NuScenes,
            name: name.to_string(),
            entries,
            missing: Vec::new(),
        })
    }

    /// A split of explicitly paired files (e.g. a nuScenes points file and its label file without
    /// the tables). The entries keep the given order.
    pub fn from_entries(dataset: Dataset, name: &str, entries: Vec<ScanEntry>) -> Split {
        Split { dataset, name: name.to_string(), entries, missing: Vec::new() }
    }

    /// The split's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The listed scans.
    pub fn entries(&self) -> &[ScanEntry] {
        &self.entries
    }

    /// Sequence directories the split names but the root lacks.
    pub fn missing_sequences(&self) -> &[PathBuf] {
        &self.missing
    }

    fn entry(&self, index: usize) -> Result<&ScanEntry> {
        self.entries.get(index).ok_or_else(|| {
            DataError::invalid(
                "scan index",
                format!(
                    "{index} is past the end of split {} ({} scans)",
                    self.name,
                    self.entries.len()
                ),
            )
        })
    }

    /// Checks every scan of the split from file sizes (present, whole records, equal counts) and
    /// returns every problem found; with `deep`, also reads each scan in full (catching e.g.
    /// out-of-range nuScenes label bytes).
    pub fn check(&self, deep: bool) -> CheckReport {
        let mut report = CheckReport { scans: self.entries.len(), ..CheckReport::default() };
        for dir in &self.missing {
            report.problems.push(Problem {
                index: None,
                error: DataError::io(
                    "list",
                    dir,
                    std::io::Error::from(std::io::ErrorKind::NotFound),
                ),
            });
        }
        for (i, entry) in self.entries.iter().enumerate() {
            let outcome = match (self.dataset, &entry.labels) {
                (_, None) => kitti::check_points(&entry.points),
                (Dataset::NuScenes, Some(labels)) => nuscenes::check_pair(&entry.points, labels),
                (_, Some(labels)) => kitti::check_pair(&entry.points, labels),
            };
            let outcome = match (outcome, deep) {
                (Ok(_), true) => self.read(i).map(|s| s.len() as u64),
                (other, _) => other,
            };
            match outcome {
                Ok(n) => report.points += n,
                Err(error) => report.problems.push(Problem { index: Some(i), error }),
            }
        }
        report
    }
}

/// The default scene list of a nuScenes split: `<root>/splits/<split>.txt`, else `<root>/splits.py`.
fn default_scene_list(root: &Path, split: &str) -> Result<PathBuf> {
    let txt = root.join("splits").join(format!("{split}.txt"));
    if txt.is_file() {
        return Ok(txt);
    }
    let py = root.join("splits.py");
    if py.is_file() {
        return Ok(py);
    }
    Err(DataError::invalid(
        "nuScenes split",
        format!(
            "no scene list for split {split:?}: looked for {} and {}; pass a scene list (one name a \
             line, or the devkit's splits.py)",
            txt.display(),
            py.display()
        ),
    ))
}

impl DatasetReader for Split {
    fn dataset(&self) -> Dataset {
        self.dataset
    }

    fn len(&self) -> usize {
        self.entries.len()
    }

    fn id(&self, index: usize) -> Result<ScanId> {
        Ok(self.entry(index)?.id.clone())
    }

    fn read(&self, index: usize) -> Result<Scan> {
        let e = self.entry(index)?;
        match (self.dataset, &e.labels) {
            (_, None) => kitti::read_unlabelled(e.id.clone(), &e.points),
            (Dataset::NuScenes, Some(labels)) => {
                nuscenes::read_pair(e.id.clone(), &e.points, labels)
            }
            (d, Some(labels)) => kitti::read_pair(d, e.id.clone(), &e.points, labels),
        }
    }

    fn label_file(&self, index: usize) -> Option<PathBuf> {
        self.entries.get(index).and_then(|e| e.labels.clone())
    }

    fn labelled(&self) -> bool {
        self.entries.iter().all(|e| e.labels.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fixtures")
    }

    /// Copies the fixture scan into `seq` of a temp root as `frames` frames.
    fn kitti_root(seq_frames: &[(&str, u32)]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let (src_p, src_l) = kitti::frame_paths(&fixtures().join("semantickitti"), "00", 0);
        for &(seq, frames) in seq_frames {
            for f in 0..frames {
                let (p, l) = kitti::frame_paths(dir.path(), seq, f);
                std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                std::fs::create_dir_all(l.parent().unwrap()).unwrap();
                std::fs::copy(&src_p, &p).unwrap();
                std::fs::copy(&src_l, &l).unwrap();
            }
        }
        dir
    }

    #[test]
    fn kitti_val_lists_sorted_frames_and_reads_lazily() {
        let dir = kitti_root(&[("08", 3), ("00", 1)]);
        let split =
            Split::open(Dataset::SemanticKitti, dir.path(), "val", &NuScenesOptions::default())
                .unwrap();
        assert_eq!(split.len(), 3);
        let frames: Vec<u32> = split.entries().iter().map(|e| e.id.frame).collect();
        assert_eq!(frames, [0, 1, 2]);
        assert!(split.entries().iter().all(|e| e.id.sequence == "08"));
        // Removing a file after listing only fails the read of that scan.
        std::fs::remove_file(split.entries()[1].labels.as_ref().unwrap()).unwrap();
        assert_eq!(split.read(0).unwrap().len(), 50);
        let err = split.read(1).unwrap_err();
        assert!(err.to_string().contains("000001.label"), "{err}");
        assert!(split.read(3).unwrap_err().to_string().contains("past the end"));
    }

    #[test]
    fn kitti_test_reads_points_without_labels() {
        // Every test sequence (a missing one is a problem the check reports), 11 with two frames.
        let seqs: Vec<(&str, u32)> =
            kitti::KITTI_TEST.iter().map(|s| (*s, if *s == "11" { 2 } else { 1 })).collect();
        let dir = kitti_root(&seqs);
        // The test split publishes no labels: its sequences have no labels folders.
        for seq in kitti::KITTI_TEST {
            std::fs::remove_dir_all(dir.path().join("sequences").join(seq).join("labels")).unwrap();
        }
        let split =
            Split::open(Dataset::SemanticKitti, dir.path(), "test", &NuScenesOptions::default())
                .unwrap();
        assert!(!split.labelled() && split.entries().iter().all(|e| e.labels.is_none()));
        let scan = split.read(1).unwrap();
        let (src_p, src_l) = kitti::frame_paths(&fixtures().join("semantickitti"), "00", 0);
        let labelled = kitti::read_pair(Dataset::SemanticKitti, scan.id.clone(), &src_p, &src_l);
        let labelled = labelled.unwrap();
        assert_eq!((&scan.points, &scan.remission), (&labelled.points, &labelled.remission));
        assert!(scan.labels == vec![0; 50] && labelled.labels.iter().any(|&l| l != 0));
        assert_eq!(split.label_file(1), None);
        let report = split.check(true);
        assert!(report.is_ok() && report.points == 12 * 50, "{:?}", report.problems);
        // A truncated points file is still found.
        std::fs::write(&split.entries()[0].points, [0u8; 20]).unwrap();
        let report = split.check(false);
        assert!(matches!(report.problems[0].error, DataError::Truncated { remainder: 4, .. }));
        // The labelled splits still need their label files.
        let val = kitti_root(&[("08", 1)]);
        std::fs::remove_dir_all(val.path().join("sequences/08/labels")).unwrap();
        let split =
            Split::open(Dataset::SemanticKitti, val.path(), "val", &NuScenesOptions::default())
                .unwrap();
        assert!(split.labelled() && !split.check(false).is_ok());
    }

    #[test]
    fn train_skips_missing_sequences_but_check_reports_them() {
        let dir = kitti_root(&[("00", 2), ("05", 1)]);
        let split =
            Split::open(Dataset::SemanticKitti, dir.path(), "train", &NuScenesOptions::default())
                .unwrap();
        assert_eq!(split.len(), 3);
        assert_eq!(split.missing_sequences().len(), 8);
        let report = split.check(true);
        assert_eq!(report.problems.len(), 8);
        assert_eq!(report.points, 150);
        // No sequence of the split at all is an error.
        let err =
            Split::open(Dataset::SemanticPoss, dir.path(), "target", &NuScenesOptions::default())
                .unwrap_err();
        assert!(err.to_string().contains("03"), "{err}");
    }

    #[test]
    fn check_reports_every_bad_file() {
        let dir = kitti_root(&[("08", 5)]);
        let split =
            Split::open(Dataset::SemanticKitti, dir.path(), "val", &NuScenesOptions::default())
                .unwrap();
        let e = split.entries();
        std::fs::remove_file(e[1].labels.as_ref().unwrap()).unwrap();
        let bytes = std::fs::read(&e[2].points).unwrap();
        std::fs::write(&e[2].points, &bytes[..bytes.len() - 3]).unwrap();
        std::fs::write(&e[4].points, &bytes[..bytes.len() - 16]).unwrap();
        let report = split.check(false);
        let bad: Vec<Option<usize>> = report.problems.iter().map(|p| p.index).collect();
        assert_eq!(bad, [Some(1), Some(2), Some(4)]);
        assert!(matches!(report.problems[0].error, DataError::Io { .. }));
        assert!(matches!(
            report.problems[1].error,
            DataError::Truncated { len: 797, remainder: 13, .. }
        ));
        match &report.problems[2].error {
            DataError::CountMismatch { points, labels, .. } => {
                assert_eq!((*points, *labels), (49, 50))
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(report.points, 100);
        assert!(!report.is_ok());
    }

    #[test]
    fn nuscenes_split_through_tables_and_a_scene_list() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let fx = fixtures().join("nuscenes");
        let points =
            "samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin";
        let labels = "lidarseg/v1.0-mini/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin";
        std::fs::create_dir_all(root.join("samples/LIDAR_TOP")).unwrap();
        std::fs::create_dir_all(root.join("lidarseg/v1.0-mini")).unwrap();
        std::fs::copy(fx.join(points), root.join(points)).unwrap();
        std::fs::copy(
            fx.join("lidarseg/v1.0-trainval/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin"),
            root.join(labels),
        )
        .unwrap();
        // The few JSON rows the join needs, as the devkit writes them (extra fields are ignored).
        let table = |name: &str, json: &str| {
            std::fs::write(root.join("v1.0-mini").join(name), json).unwrap()
        };
        std::fs::create_dir_all(root.join("v1.0-mini")).unwrap();
        table(
            "sample_data.json",
            &format!(
                r#"[{{"token": "5f6c1e0a0c3b444b97e78d2aa3fa34d2", "sample_token": "smp", "ego_pose_token": "e",
                   "calibrated_sensor_token": "c", "timestamp": 1533201470948018, "fileformat": "pcd",
                   "is_key_frame": true, "height": 0, "width": 0, "filename": "{points}", "prev": "", "next": ""}}]"#
            ),
        );
        table(
            "sample.json",
            r#"[{"token": "smp", "timestamp": 1533201470948018, "prev": "", "next": "", "scene_token": "scn"}]"#,
        );
        table(
            "scene.json",
            r#"[{"token": "scn", "log_token": "l", "nbr_samples": 1, "first_sample_token": "smp", "last_sample_token": "smp", "name": "scene-0103", "description": "fixture"}]"#,
        );
        table(
            "lidarseg.json",
            &format!(
                r#"[{{"token": "ls", "sample_data_token": "5f6c1e0a0c3b444b97e78d2aa3fa34d2", "filename": "{labels}"}}]"#
            ),
        );
        std::fs::write(root.join("splits.py"), "mini_val = \\\n    ['scene-0103', 'scene-0916']\n")
            .unwrap();

        // splits.py names scene-0916, which this root does not hold: an inconsistent table.
        let err = Split::open(Dataset::NuScenes, root, "mini_val", &NuScenesOptions::default())
            .unwrap_err();
        assert!(err.to_string().contains("scene-0916"), "{err}");
        std::fs::create_dir_all(root.join("splits")).unwrap();
        std::fs::write(root.join("splits/mini_val.txt"), "scene-0103\n").unwrap();
        let split =
            Split::open(Dataset::NuScenes, root, "mini_val", &NuScenesOptions::default()).unwrap();
        assert_eq!(split.len(), 1);
        let scan = split.read(0).unwrap();
        assert_eq!((scan.id.sequence.as_str(), scan.id.frame, scan.len()), ("scene-0103", 0, 40));
        let direct =
            nuscenes::read_pair(scan.id.clone(), &fx.join(points), &root.join(labels)).unwrap();
        assert_eq!(direct, scan);
        assert!(split.check(true).is_ok());
        // `val` falls back to splits.py, which has no such list.
        let err =
            Split::open(Dataset::NuScenes, root, "val", &NuScenesOptions::default()).unwrap_err();
        assert!(
            err.to_string().contains("splits.py") && err.to_string().contains("`val = [...]`"),
            "{err}"
        );
        std::fs::remove_file(root.join("splits.py")).unwrap();
        let err =
            Split::open(Dataset::NuScenes, root, "val", &NuScenesOptions::default()).unwrap_err();
        assert!(err.to_string().contains("no scene list"), "{err}");
    }

    #[test]
    fn explicit_pairs_need_no_tables() {
        let fx = fixtures().join("nuscenes");
        let entry = ScanEntry {
            id: ScanId { dataset: Dataset::NuScenes, sequence: "given".into(), frame: 0 },
            points: fx.join("samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin"),
            labels: Some(fx.join("lidarseg/v1.0-trainval/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin")),
        };
        let split = Split::from_entries(Dataset::NuScenes, "pair", vec![entry]);
        assert_eq!(split.read(0).unwrap().len(), 40);
        assert_eq!(split.check(false).points, 40);
    }
}
