//! The common label set and the raw-id maps of SemanticKITTI, nuScenes-lidarseg and SemanticPOSS
//! (`shared/spec/datasets.md`). Every reader and every synthetic domain maps through these tables.

/// The label of points that are never scored and never trained on.
pub const IGNORE: u8 = 0;
/// Number of predicted classes: the common labels 1..=10.
pub const NUM_CLASSES: usize = 10;
/// Names of the common classes 1..=10, index 0 is class 1.
pub const CLASS_NAMES: [&str; NUM_CLASSES] = [
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "pedestrian",
    "drivable-surface",
    "sidewalk",
    "terrain",
    "vegetation",
];

/// The real dataset whose layout, label ids and sensor a domain follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dataset {
    /// SemanticKITTI ("K").
    SemanticKitti,
    /// nuScenes-lidarseg ("N").
    NuScenes,
    /// SemanticPOSS ("P").
    SemanticPoss,
}

impl Dataset {
    /// Maps a raw semantic id of this dataset to a common label (0 = ignore).
    ///
    /// For SemanticKITTI and SemanticPOSS `raw` is the lower 16 bits of a `.label` word; for
    /// nuScenes it is the lidarseg byte.
    pub fn to_common(self, raw: u32) -> u8 {
        match self {
            Dataset::SemanticKitti => kitti_to_common(raw),
            Dataset::NuScenes => nuscenes_to_common(raw),
            Dataset::SemanticPoss => poss_to_common(raw),
        }
    }

    /// The raw id written for a predicted common label: the dataset's own id of that class (the
    /// first of several, e.g. SemanticKITTI's `car` 10 rather than `moving-car` 252), so that its
    /// devkit reads the file. [`Dataset::to_common`] maps it back to `common`, except where the
    /// dataset has no such class: SemanticPOSS has no motorcycle, truck, other-vehicle or
    /// sidewalk (written 0, unlabelled) and one `plants` id for terrain and vegetation (which its
    /// scoring rule merges anyway). nuScenes' other-vehicle is written as `vehicle.bus.rigid` (16).
    pub fn raw_of(self, common: u8) -> u32 {
        const KITTI: [u32; 11] = [0, 10, 11, 15, 18, 20, 30, 40, 48, 72, 70];
        const NUSCENES: [u32; 11] = [0, 17, 14, 21, 23, 16, 2, 24, 26, 27, 30];
        const POSS: [u32; 11] = [0, 7, 21, 0, 0, 0, 4, 22, 0, 9, 9];
        let table = match self {
            Dataset::SemanticKitti => &KITTI,
            Dataset::NuScenes => &NUSCENES,
            Dataset::SemanticPoss => &POSS,
        };
        table.get(usize::from(common)).copied().unwrap_or(0)
    }

    /// The one-letter name the paper uses: K, N or P.
    pub fn letter(self) -> &'static str {
        match self {
            Dataset::SemanticKitti => "K",
            Dataset::NuScenes => "N",
            Dataset::SemanticPoss => "P",
        }
    }
}

/// SemanticKITTI raw id (lower 16 bits of the label word) to common label.
pub fn kitti_to_common(raw: u32) -> u8 {
    match raw & 0xFFFF {
        10 | 252 => 1,
        11 => 2,
        15 => 3,
        18 | 258 => 4,
        13 | 16 | 20 | 256 | 257 | 259 => 5,
        30 | 254 => 6,
        40 | 44 | 60 => 7,
        48 => 8,
        72 => 9,
        70 | 71 => 10,
        _ => IGNORE,
    }
}

/// nuScenes-lidarseg raw id (0..31) to common label.
pub fn nuscenes_to_common(raw: u32) -> u8 {
    match raw {
        2 | 3 | 4 | 6 => 6,
        14 => 2,
        15 | 16 | 18 | 22 => 5,
        17 => 1,
        21 => 3,
        23 => 4,
        24 => 7,
        26 => 8,
        27 => 9,
        30 => 10,
        _ => IGNORE,
    }
}

/// SemanticPOSS raw id (lower 16 bits of the label word) to common label.
pub fn poss_to_common(raw: u32) -> u8 {
    match raw & 0xFFFF {
        4 | 5 => 6,
        7 => 1,
        8 | 9 => 9,
        21 => 2,
        22 => 7,
        _ => IGNORE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_ids_written_for_predictions_map_back_to_their_class() {
        for dataset in [Dataset::SemanticKitti, Dataset::NuScenes, Dataset::SemanticPoss] {
            assert_eq!(dataset.raw_of(IGNORE), 0);
            assert_eq!(dataset.raw_of(11), 0, "past the classes");
            for class in 1..=NUM_CLASSES as u8 {
                let back = dataset.to_common(dataset.raw_of(class));
                let want = match (dataset, class) {
                    (Dataset::SemanticPoss, 3 | 4 | 5 | 8) => IGNORE,
                    (Dataset::SemanticPoss, 10) => 9,
                    _ => class,
                };
                assert_eq!(back, want, "{dataset:?} class {class}");
            }
        }
        // The devkits' own ids of a few classes, from datasets.md.
        assert_eq!(Dataset::SemanticKitti.raw_of(1), 10);
        assert_eq!(Dataset::SemanticKitti.raw_of(10), 70);
        assert_eq!(Dataset::NuScenes.raw_of(7), 24);
        assert_eq!(Dataset::SemanticPoss.raw_of(6), 4);
    }

    /// The tables of datasets.md, written out as (raw, common) pairs; every id not listed maps to 0.
    fn check(dataset: Dataset, table: &[(u32, u8)], max_raw: u32) {
        for raw in 0..=max_raw {
            let want = table.iter().find(|(r, _)| *r == raw).map_or(IGNORE, |(_, c)| *c);
            assert_eq!(dataset.to_common(raw), want, "{dataset:?} raw id {raw}");
        }
    }

    #[test]
    fn kitti_map_matches_spec() {
        let table = [
            (10, 1),
            (11, 2),
            (13, 5),
            (15, 3),
            (16, 5),
            (18, 4),
            (20, 5),
            (30, 6),
            (40, 7),
            (44, 7),
            (48, 8),
            (60, 7),
            (70, 10),
            (71, 10),
            (72, 9),
            (252, 1),
            (254, 6),
            (256, 5),
            (257, 5),
            (258, 4),
            (259, 5),
        ];
        check(Dataset::SemanticKitti, &table, 300);
        // The instance id in the upper 16 bits never changes the class.
        assert_eq!(kitti_to_common((7 << 16) | 10), 1);
    }

    #[test]
    fn nuscenes_map_matches_spec() {
        let table = [
            (2, 6),
            (3, 6),
            (4, 6),
            (6, 6),
            (14, 2),
            (15, 5),
            (16, 5),
            (17, 1),
            (18, 5),
            (21, 3),
            (22, 5),
            (23, 4),
            (24, 7),
            (26, 8),
            (27, 9),
            (30, 10),
        ];
        check(Dataset::NuScenes, &table, 255);
    }

    #[test]
    fn poss_map_matches_spec() {
        let table = [(4, 6), (5, 6), (7, 1), (8, 9), (9, 9), (21, 2), (22, 7)];
        check(Dataset::SemanticPoss, &table, 300);
    }
}
