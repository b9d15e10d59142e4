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
