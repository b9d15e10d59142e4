//! The dataset readers on arbitrary bytes: SemanticKITTI and SemanticPOSS `.bin`/`.label` pairs,
//! nuScenes `.pcd.bin`/lidarseg pairs, the devkit's `splits.py`, and the devkit's JSON tables
//! with their join. Nothing may panic; what decodes must re-encode to the
//! same bytes and map every point to a common class.
//!
//! The first byte picks the reader; the rest is its input (pairs are cut in two at the offset the
//! next two bytes give; the tables are four JSON texts separated by NUL bytes).

#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lidar::nuscenes::{self, Tables};
use lidar::{Dataset, NUM_CLASSES, ScanId, kitti};

/// The split names the devkit's `splits.py` assigns, and one it does not.
const SPLIT_NAMES: [&str; 4] = ["train", "val", "mini_val", "absent"];

fn id(dataset: Dataset) -> ScanId {
    ScanId { dataset, sequence: "00".into(), frame: 0 }
}

/// Cuts `rest` in two at the offset its first two bytes name (modulo its length).
fn pair(rest: &[u8]) -> (&[u8], &[u8]) {
    let (cut, data) = match rest {
        [a, b, data @ ..] => (usize::from(u16::from_le_bytes([*a, *b])), data),
        _ => (0, rest),
    };
    data.split_at(cut % (data.len() + 1))
}

fn kitti_pair(dataset: Dataset, rest: &[u8]) {
    let (points_bytes, label_bytes) = pair(rest);
    let (pp, lp) = (Path::new("000000.bin"), Path::new("000000.label"));
    let points = kitti::decode_points(points_bytes, pp);
    if let Ok((xyz, remission)) = &points {
        assert_eq!(xyz.len(), remission.len());
        assert_eq!(kitti::encode_points(xyz, remission), points_bytes);
    } else {
        assert!(
            points_bytes.len() % 16 != 0,
            "{} bytes of whole records refused",
            points_bytes.len()
        );
    }
    let labels = kitti::decode_labels(label_bytes, lp);
    if let Ok(raw) = &labels {
        assert_eq!(kitti::encode_labels(raw), label_bytes);
    }
    if let (Ok(points), Ok(raw)) = (points, labels) {
        let n = points.0.len();
        match kitti::assemble(dataset, id(dataset), points, &raw, pp, lp) {
            Ok(scan) => {
                assert_eq!((scan.len(), raw.len()), (n, n));
                // 0 is ignore, 1..=NUM_CLASSES the common classes.
                assert!(scan.labels.iter().all(|&l| usize::from(l) <= NUM_CLASSES));
            }
            Err(error) => assert_ne!(n, raw.len(), "equal counts refused: {error}"),
        }
    }
}

fn nuscenes_pair(rest: &[u8]) {
    let (points_bytes, label_bytes) = pair(rest);
    let (pp, lp) = (Path::new("x.pcd.bin"), Path::new("x_lidarseg.bin"));
    if let Ok(points) = nuscenes::decode_points(points_bytes, pp) {
        assert_eq!(points.points.len(), points.intensity.len());
        assert_eq!(points.points.len(), points.ring.len());
        let encoded = nuscenes::encode_points(&points.points, &points.intensity, &points.ring);
        assert_eq!(encoded, points_bytes);
    }
    let in_range = label_bytes.iter().all(|&b| b <= nuscenes::MAX_RAW_ID);
    assert_eq!(nuscenes::check_label_values(label_bytes, lp).is_ok(), in_range);
    for &b in label_bytes {
        assert!(usize::from(Dataset::NuScenes.to_common(u32::from(b))) <= NUM_CLASSES);
    }
}

fn splits_py(rest: &[u8]) {
    let Some((&pick, text)) = rest.split_first() else { return };
    let Ok(text) = std::str::from_utf8(text) else { return };
    let name = SPLIT_NAMES[usize::from(pick) % SPLIT_NAMES.len()];
    if let Ok(names) = nuscenes::parse_splits_py(text, name) {
        // A name is the inside of one quoted literal on one line.
        assert!(names.iter().all(|n| !n.contains('\n')), "{names:?}");
    }
}

/// One devkit table as `Tables::load` reads it (serde_json into the row type), from memory: the
/// file round trip cost milliseconds an input.
fn table<T: serde::de::DeserializeOwned>(text: Option<&[u8]>) -> Option<Vec<T>> {
    serde_json::from_slice(text.unwrap_or(b"[]")).ok()
}

fn tables(rest: &[u8]) {
    let mut parts = rest.splitn(4, |&b| b == 0);
    let (Some(sample_data), Some(sample), Some(scene), Some(lidarseg)) =
        (table(parts.next()), table(parts.next()), table(parts.next()), table(parts.next()))
    else {
        return;
    };
    let tables = Tables { sample_data, sample, scene, lidarseg };
    let (root, dir) = (Path::new("/data/nuscenes"), Path::new("/data/nuscenes/v1.0-mini"));
    if let Ok(entries) = tables.join(root, dir, None) {
        assert!(entries.len() <= tables.lidarseg.len());
    }
    // A split of the first scene, and one naming a scene the table lacks.
    let first: Vec<String> = tables.scene.iter().take(1).map(|s| s.name.clone()).collect();
    if let Ok(entries) = tables.join(root, dir, Some(&first)) {
        assert!(entries.iter().all(|e| first.contains(&e.id.sequence)));
    }
    let absent = [String::from("no-such-scene")];
    if !tables.scene.iter().any(|s| s.name == absent[0]) {
        assert!(tables.join(root, dir, Some(&absent)).is_err(), "an unknown scene was accepted");
    }
}

fuzz_target!(|bytes: &[u8]| {
    let Some((&which, rest)) = bytes.split_first() else { return };
    match which % 5 {
        0 => kitti_pair(Dataset::SemanticKitti, rest),
        1 => kitti_pair(Dataset::SemanticPoss, rest),
        2 => nuscenes_pair(rest),
        3 => splits_py(rest),
        _ => tables(rest),
    }
});
