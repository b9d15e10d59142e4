//! Synthetic LiDAR domains, the embedded default of the project (`shared/spec/datasets.md`,
//! "Synthetic domains"): `synthetic-kitti`, `synthetic-nuscenes` and `synthetic-poss`.
//!
//! A scan is a procedural street scene ([`scene`]) ray-cast from a spinning LiDAR ([`sensor`]),
//! labelled in the imitated dataset's RAW ids and mapped to the common labels by the same tables
//! as real data. The domains differ in the sensor (64/32/40 beams, field of view, mounting height,
//! azimuth step, noise, dropout, range) and in the scene statistics (suburban K with much
//! vegetation and terrain, dense urban N with many vehicles and pedestrians, campus P with narrow
//! roads, many pedestrians, bicycles and trees), so K→N and K→P are real gaps.
//!
//! Each scan is a pure function of (domain, split, index, seed): nothing here reads a clock, a
//! file or a global generator. Consecutive indices are independent scenes, not a drive.
//!
//! This module does not train, augment or draw; [`write`] puts a domain on disk in its real
//! dataset's layout (the `plot` crate draws any scan as a bird's-eye picture).

pub mod geom;
pub mod kind;
pub mod rng;
pub mod scene;
pub mod sensor;
pub mod write;

use super::error::{DataError, Result};
use super::labels::Dataset;
use super::reader::DatasetReader;
use super::scan::{Scan, ScanId};
use rng::{Rng, hash, hash_str};
use scene::Style;
use sensor::Sensor;

/// Scans per scene of a synthetic nuScenes split (a real nuScenes scene has about 40 key frames).
pub const NUSCENES_FRAMES_PER_SCENE: u32 = 40;

/// One of the three synthetic domains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Domain {
    /// `synthetic-kitti`: HDL-64E, suburban streets.
    Kitti,
    /// `synthetic-nuscenes`: HDL-32E, dense urban traffic.
    NuScenes,
    /// `synthetic-poss`: Pandora 40, campus roads.
    Poss,
}

impl Domain {
    /// All domains.
    pub const ALL: [Domain; 3] = [Domain::Kitti, Domain::NuScenes, Domain::Poss];

    /// The domain's name: `synthetic-kitti`, `synthetic-nuscenes`, `synthetic-poss`.
    pub fn name(self) -> &'static str {
        match self {
            Domain::Kitti => "synthetic-kitti",
            Domain::NuScenes => "synthetic-nuscenes",
            Domain::Poss => "synthetic-poss",
        }
    }

    /// The domain of a name (see [`Domain::name`]).
    pub fn from_name(name: &str) -> Result<Domain> {
        Domain::ALL.into_iter().find(|d| d.name() == name).ok_or_else(|| {
            DataError::invalid(
                "domain",
                format!("{name:?} is not one of {}", Domain::ALL.map(Domain::name).join(", ")),
            )
        })
    }

    /// The real dataset whose layout, label ids and sensor the domain imitates.
    pub fn dataset(self) -> Dataset {
        match self {
            Domain::Kitti => Dataset::SemanticKitti,
            Domain::NuScenes => Dataset::NuScenes,
            Domain::Poss => Dataset::SemanticPoss,
        }
    }

    /// The domain's splits, named as the real dataset's.
    pub fn splits(self) -> &'static [&'static str] {
        match self {
            Domain::Kitti | Domain::NuScenes => &["train", "val"],
            Domain::Poss => &["train", "target"],
        }
    }

    /// Checks that `split` is one of the domain's splits.
    pub fn check_split(self, split: &str) -> Result<()> {
        if self.splits().contains(&split) {
            Ok(())
        } else {
            Err(DataError::invalid(
                "split",
                format!("{} has splits {}; got {split:?}", self.name(), self.splits().join(", ")),
            ))
        }
    }

    /// The sensor of the domain.
    pub fn sensor(self) -> Sensor {
        match self {
            Domain::Kitti => Sensor::hdl64(),
            Domain::NuScenes => Sensor::hdl32(),
            Domain::Poss => Sensor::pandora(),
        }
    }

    /// The id scan `index` of `split` gets: the sequence the real layout puts it in (KITTI train
    /// in `00`, val in `08`; POSS train in `00`, target in `03`; nuScenes scenes of
    /// [`NUSCENES_FRAMES_PER_SCENE`] frames named `synthetic-<split>-NNNN`), so that a split
    /// written to disk reads back with the same ids in the same order.
    pub fn scan_id(self, split: &str, index: u32) -> ScanId {
        let dataset = self.dataset();
        let (sequence, frame) = match (self, split) {
            (Domain::NuScenes, _) => (
                format!("synthetic-{split}-{:04}", index / NUSCENES_FRAMES_PER_SCENE),
                index % NUSCENES_FRAMES_PER_SCENE,
            ),
            (Domain::Kitti, "val") => ("08".to_string(), index),
            (Domain::Poss, "target") => ("03".to_string(), index),
            _ => ("00".to_string(), index),
        };
        ScanId { dataset, sequence, frame }
    }

    /// The scene statistics of the domain.
    pub fn style(self) -> Style {
        match self {
            // Suburban Karlsruhe: two-lane streets, lawns, houses set back, many trees, few people.
            Domain::Kitti => Style {
                heading_sigma: 0.05,
                road_width: (6.5, 9.0),
                lane_width: 3.4,
                cross_prob: 0.35,
                cross_at: (12.0, 45.0),
                cross_width: (6.0, 8.5),
                curb: (0.1, 0.15),
                verge: (0.6, (1.0, 3.5)),
                sidewalk: (0.85, (1.5, 2.5)),
                setback: (3.0, 12.0),
                building_prob: 0.75,
                building: ((8.0, 16.0), (8.0, 13.0), (5.0, 10.0)),
                building_gap: (4.0, 14.0),
                hedge_fence: (0.6, 0.5),
                street_trees: ((5.0, 11.0), 0.8),
                lawn_trees: (15, 35),
                bushes: (25, 60),
                tree: ((2.0, 4.0), (1.5, 3.5), (1.0, 2.2)),
                pole_spacing: (20.0, 35.0),
                parked: 0.35,
                moving: (0, 3),
                vehicle_mix: [0.86, 0.06, 0.02, 0.03, 0.03],
                pedestrians: (0, 4),
                group_prob: 0.1,
                walk_zones: [0.8, 0.15, 0.05],
                bike_rows: ((0, 1), (1, 3)),
                cyclists: (0, 1),
                motorcycles: ((0, 1), (0, 1)),
                cones: (0, 0),
                extent: 70.0,
                ego_visible: false,
            },
            // Boston and Singapore downtown: wide multi-lane roads, facades at the sidewalk,
            // dense traffic, crowds, intersections.
            Domain::NuScenes => Style {
                heading_sigma: 0.08,
                road_width: (10.0, 16.0),
                lane_width: 3.3,
                cross_prob: 0.65,
                cross_at: (8.0, 35.0),
                cross_width: (9.0, 14.0),
                curb: (0.12, 0.18),
                verge: (0.15, (0.8, 1.5)),
                sidewalk: (1.0, (3.0, 5.5)),
                setback: (0.05, 1.0),
                building_prob: 0.92,
                building: ((10.0, 30.0), (10.0, 20.0), (10.0, 35.0)),
                building_gap: (0.0, 4.0),
                hedge_fence: (0.0, 0.0),
                street_trees: ((6.0, 14.0), 0.6),
                lawn_trees: (0, 4),
                bushes: (5, 15),
                tree: ((1.8, 3.5), (1.5, 3.0), (1.5, 3.0)),
                pole_spacing: (12.0, 20.0),
                parked: 0.7,
                moving: (5, 14),
                vehicle_mix: [0.62, 0.14, 0.1, 0.06, 0.08],
                pedestrians: (25, 60),
                group_prob: 0.2,
                walk_zones: [0.8, 0.05, 0.15],
                bike_rows: ((0, 2), (1, 4)),
                cyclists: (0, 3),
                motorcycles: ((0, 3), (0, 2)),
                cones: (0, 8),
                extent: 60.0,
                ego_visible: true,
            },
            // Peking University campus: narrow roads shared with people, lawns and many trees,
            // rows of parked bicycles, buildings far back, few cars.
            Domain::Poss => Style {
                heading_sigma: 0.1,
                road_width: (4.5, 7.0),
                lane_width: 3.2,
                cross_prob: 0.45,
                cross_at: (8.0, 30.0),
                cross_width: (4.0, 6.0),
                curb: (0.08, 0.15),
                verge: (0.8, (1.0, 4.0)),
                sidewalk: (0.85, (2.0, 5.0)),
                setback: (6.0, 20.0),
                building_prob: 0.6,
                building: ((15.0, 40.0), (10.0, 20.0), (8.0, 20.0)),
                building_gap: (6.0, 20.0),
                hedge_fence: (0.5, 0.2),
                street_trees: ((5.0, 10.0), 0.85),
                lawn_trees: (15, 35),
                bushes: (20, 50),
                tree: ((2.0, 4.0), (1.8, 3.5), (1.6, 2.6)),
                pole_spacing: (20.0, 30.0),
                parked: 0.1,
                moving: (0, 2),
                vehicle_mix: [0.95, 0.05, 0.0, 0.0, 0.0],
                pedestrians: (15, 45),
                group_prob: 0.4,
                walk_zones: [0.45, 0.25, 0.3],
                bike_rows: ((2, 6), (4, 14)),
                cyclists: (3, 10),
                motorcycles: ((0, 3), (0, 2)),
                cones: (0, 0),
                extent: 50.0,
                ego_visible: false,
            },
        }
    }

    /// The base seed of one scan: mixes every input, so that two splits or two domains never share
    /// a scene.
    fn scan_seed(self, split: &str, index: u32, seed: u64) -> u64 {
        hash(&[seed, hash_str(self.name()), hash_str(split), u64::from(index)])
    }
}

/// A generated scan with what a writer needs besides the common labels.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthScan {
    /// The scan as every later stage sees it (common labels).
    pub scan: Scan,
    /// Raw label id of each point in the domain's dataset vocabulary.
    pub raw: Vec<u32>,
    /// Beam index of each point (0 = lowest beam), as nuScenes stores it.
    pub ring: Vec<u8>,
}

/// Generates scan `index` of `split` of `domain` under `seed`.
pub fn generate(domain: Domain, split: &str, index: u32, seed: u64) -> Result<SynthScan> {
    domain.check_split(split)?;
    let base = domain.scan_seed(split, index, seed);
    let sensor = domain.sensor();
    let mut scene_rng = Rng::new(hash(&[base, 1]));
    let scene = scene::build(&domain.style(), sensor.height, &mut scene_rng);
    let out = sensor::cast(&scene, &sensor, hash(&[base, 2]));
    let dataset = domain.dataset();
    let raw: Vec<u32> = out.kinds.iter().map(|k| k.raw_id(dataset)).collect();
    let labels = raw.iter().map(|&r| dataset.to_common(r)).collect();
    Ok(SynthScan {
        scan: Scan {
            id: domain.scan_id(split, index),
            points: out.points,
            remission: out.intensity,
            labels,
        },
        raw,
        ring: out.ring,
    })
}

/// A synthetic split: `count` scans of one split of one domain under one seed, generated on
/// demand.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SynthSplit {
    /// The domain.
    pub domain: Domain,
    /// The split name (one of [`Domain::splits`]).
    pub split: String,
    /// Number of scans.
    pub count: u32,
    /// Generator seed.
    pub seed: u64,
}

impl SynthSplit {
    /// A split, checking its name.
    pub fn new(domain: Domain, split: &str, count: u32, seed: u64) -> Result<SynthSplit> {
        domain.check_split(split)?;
        Ok(SynthSplit { domain, split: split.to_string(), count, seed })
    }

    fn check_index(&self, index: usize) -> Result<u32> {
        u32::try_from(index).ok().filter(|i| *i < self.count).ok_or_else(|| {
            DataError::invalid(
                "scan index",
                format!(
                    "{index} is past the end of {} {} ({} scans)",
                    self.domain.name(),
                    self.split,
                    self.count
                ),
            )
        })
    }

    /// Generates scan `index` with its raw labels and rings.
    pub fn generate(&self, index: usize) -> Result<SynthScan> {
        let i = self.check_index(index)?;
        generate(self.domain, &self.split, i, self.seed)
    }
}

impl DatasetReader for SynthSplit {
    fn dataset(&self) -> Dataset {
        self.domain.dataset()
    }

    fn len(&self) -> usize {
        self.count as usize
    }

    fn id(&self, index: usize) -> Result<ScanId> {
        Ok(self.domain.scan_id(&self.split, self.check_index(index)?))
    }

    fn read(&self, index: usize) -> Result<Scan> {
        Ok(self.generate(index)?.scan)
    }
}

/// Fraction of points in each common class 0..=10 (0 = ignore).
pub fn class_fractions(labels: &[u8]) -> [f64; 11] {
    let mut counts = [0u64; 11];
    for &l in labels {
        counts[usize::from(l.min(10))] += 1;
    }
    let n = labels.len().max(1) as f64;
    counts.map(|c| c as f64 / n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::NUM_CLASSES;

    #[test]
    fn names_round_trip_and_bad_names_are_errors() {
        for d in Domain::ALL {
            assert_eq!(Domain::from_name(d.name()).unwrap(), d);
        }
        let err = Domain::from_name("synthetic-waymo").unwrap_err().to_string();
        assert!(err.contains("synthetic-waymo") && err.contains("synthetic-poss"), "{err}");
        assert!(generate(Domain::Poss, "val", 0, 0).unwrap_err().to_string().contains("target"));
    }

    #[test]
    fn ids_follow_the_real_layouts() {
        assert_eq!(Domain::Kitti.scan_id("val", 7).sequence, "08");
        assert_eq!(Domain::Poss.scan_id("target", 7).sequence, "03");
        let id = Domain::NuScenes.scan_id("val", 83);
        assert_eq!((id.sequence.as_str(), id.frame), ("synthetic-val-0002", 3));
    }

    #[test]
    fn scans_are_pure_functions_of_their_inputs() {
        let a = generate(Domain::NuScenes, "val", 3, 11).unwrap();
        let b = generate(Domain::NuScenes, "val", 3, 11).unwrap();
        assert_eq!(a, b);
        let c = generate(Domain::NuScenes, "val", 4, 11).unwrap();
        assert_ne!(a.scan.points, c.scan.points);
        let d = generate(Domain::NuScenes, "val", 3, 12).unwrap();
        assert_ne!(a.scan.points, d.scan.points);
        let e = generate(Domain::NuScenes, "train", 3, 11).unwrap();
        assert_ne!(a.scan.points, e.scan.points);
    }

    /// Every domain: sizes near the real sensors', labels consistent with the raw ids, and the
    /// classes the domain is meant to be rich in actually present.
    #[test]
    fn domains_look_like_their_datasets() {
        for (domain, split, lo, hi) in [
            (Domain::Kitti, "train", 80_000, 128_000),
            (Domain::NuScenes, "val", 24_000, 38_400),
            (Domain::Poss, "target", 45_000, 72_000),
        ] {
            let mut fr = [0.0f64; 11];
            let scans = 3;
            for i in 0..scans {
                let s = generate(domain, split, i, 0).unwrap();
                let n = s.scan.len();
                assert!((lo..=hi).contains(&n), "{domain:?} scan {i}: {n} points");
                assert_eq!(s.raw.len(), n);
                assert_eq!(s.ring.len(), n);
                assert_eq!(s.scan.remission.len(), n);
                let dataset = domain.dataset();
                assert!(s.raw.iter().zip(&s.scan.labels).all(|(r, l)| dataset.to_common(*r) == *l));
                let max_ring = domain.sensor().beams.len() as u8;
                assert!(s.ring.iter().all(|r| *r < max_ring));
                for (f, x) in fr.iter_mut().zip(class_fractions(&s.scan.labels)) {
                    *f += x / f64::from(scans);
                }
            }
            assert!(fr[7] > 0.1, "{domain:?}: drivable surface {fr:?}");
            assert!(fr[1] > 0.01, "{domain:?}: cars {fr:?}");
            match domain {
                Domain::Kitti => assert!(fr[9] + fr[10] > 0.2, "K is green: {fr:?}"),
                Domain::NuScenes => {
                    assert!(fr[6] > 0.005 && fr[8] > 0.05, "N has crowds and sidewalks: {fr:?}")
                }
                Domain::Poss => {
                    assert_eq!(fr[10], 0.0, "POSS has no vegetation class: {fr:?}");
                    assert!(
                        fr[6] > 0.01 && fr[2] > 0.002 && fr[9] > 0.2,
                        "P: people, bikes, plants: {fr:?}"
                    );
                }
            }
            assert_eq!(fr.len(), NUM_CLASSES + 1);
        }
    }

    #[test]
    fn synth_split_reads_by_index() {
        let split = SynthSplit::new(Domain::Poss, "target", 2, 9).unwrap();
        assert_eq!(split.len(), 2);
        assert_eq!(split.id(1).unwrap(), split.read(1).unwrap().id);
        assert!(split.read(2).unwrap_err().to_string().contains("past the end"));
    }
}
