//! SemanticKITTI and SemanticPOSS on disk: `sequences/NN/velodyne/XXXXXX.bin` (little-endian
//! float32 x, y, z, remission per point) beside `sequences/NN/labels/XXXXXX.label` (uint32 per
//! point, lower 16 bits semantic id, upper 16 instance id). Both datasets share the layout and the
//! encodings; only the raw-id table differs ([`Dataset::to_common`]).
//!
//! Pure decode/encode functions over bytes, and thin file functions at the edge. The split logic
//! (which sequences, lazy reading, validation) lives in [`super::reader`].

use std::path::{Path, PathBuf};

use super::error::{DataError, Result};
use super::labels::Dataset;
use super::scan::{Scan, ScanId};

/// Bytes per point in a `.bin` file: four float32.
pub const POINT_BYTES: u64 = 16;
/// Bytes per label in a `.label` file: one uint32.
pub const LABEL_BYTES: u64 = 4;

/// SemanticKITTI sequences of the DGLSS train split: 00–07, 09, 10.
pub const KITTI_TRAIN: [&str; 10] = ["00", "01", "02", "03", "04", "05", "06", "07", "09", "10"];
/// SemanticKITTI validation split: sequence 08.
pub const KITTI_VAL: [&str; 1] = ["08"];
/// SemanticKITTI test sequences 11–21 (no labels are published for them).
pub const KITTI_TEST: [&str; 11] =
    ["11", "12", "13", "14", "15", "16", "17", "18", "19", "20", "21"];
/// SemanticPOSS target split of DGLSS: sequence 03.
pub const POSS_TARGET: [&str; 1] = ["03"];
/// SemanticPOSS sequences not in the target split.
pub const POSS_TRAIN: [&str; 5] = ["00", "01", "02", "04", "05"];

/// The sequences of a named split: `train`/`val`/`test` for SemanticKITTI, `target`/`train`/`all`
/// for SemanticPOSS.
pub fn split_sequences(dataset: Dataset, split: &str) -> Result<&'static [&'static str]> {
    const POSS_ALL: [&str; 6] = ["00", "01", "02", "03", "04", "05"];
    match (dataset, split) {
        (Dataset::SemanticKitti, "train") => Ok(&KITTI_TRAIN),
        (Dataset::SemanticKitti, "val") => Ok(&KITTI_VAL),
        (Dataset::SemanticKitti, "test") => Ok(&KITTI_TEST),
        (Dataset::SemanticPoss, "target") => Ok(&POSS_TARGET),
        (Dataset::SemanticPoss, "train") => Ok(&POSS_TRAIN),
        (Dataset::SemanticPoss, "all") => Ok(&POSS_ALL),
        (Dataset::SemanticKitti, other) => Err(DataError::invalid(
            "split",
            format!("SemanticKITTI has splits train, val, test; got {other:?}"),
        )),
        (Dataset::SemanticPoss, other) => Err(DataError::invalid(
            "split",
            format!("SemanticPOSS has splits target, train, all; got {other:?}"),
        )),
        (Dataset::NuScenes, _) => Err(DataError::invalid(
            "split",
            "nuScenes splits are scene lists, not KITTI-style sequences",
        )),
    }
}

/// Whether a named split publishes labels: all but SemanticKITTI's `test` (sequences 11–21,
/// whose labels are withheld for the benchmark's server). An unlabelled split can be checked and
/// predicted, not trained on or scored.
pub fn has_labels(dataset: Dataset, split: &str) -> bool {
    !(dataset == Dataset::SemanticKitti && split == "test")
}

/// The points and label file of one frame under a dataset root.
pub fn frame_paths(root: &Path, sequence: &str, frame: u32) -> (PathBuf, PathBuf) {
    let seq = root.join("sequences").join(sequence);
    (
        seq.join("velodyne").join(format!("{frame:06}.bin")),
        seq.join("labels").join(format!("{frame:06}.label")),
    )
}

/// The label file that belongs to a points file: `../labels/<stem>.label`.
pub fn label_path_for(points: &Path) -> PathBuf {
    let stem = points.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let seq = points.parent().and_then(Path::parent).unwrap_or_else(|| Path::new(""));
    seq.join("labels").join(format!("{stem}.label"))
}

/// The number of whole records in a file of `len` bytes, or [`DataError::Truncated`].
pub fn record_count(path: &Path, len: u64, record: u64) -> Result<u64> {
    if !len.is_multiple_of(record) {
        return Err(DataError::Truncated {
            path: path.to_path_buf(),
            len,
            record,
            records: len / record,
            remainder: len % record,
        });
    }
    Ok(len / record)
}

/// Decodes a `.bin` file's bytes into points and remission; `path` only names the file in errors.
pub fn decode_points(bytes: &[u8], path: &Path) -> Result<(Vec<[f32; 3]>, Vec<f32>)> {
    let n = record_count(path, bytes.len() as u64, POINT_BYTES)? as usize;
    let mut points = Vec::with_capacity(n);
    let mut remission = Vec::with_capacity(n);
    for rec in bytes.chunks_exact(POINT_BYTES as usize) {
        let f = |i: usize| f32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
        points.push([f(0), f(4), f(8)]);
        remission.push(f(12));
    }
    Ok((points, remission))
}

/// Decodes a `.label` file's bytes into raw label words (semantic id in the lower 16 bits).
pub fn decode_labels(bytes: &[u8], path: &Path) -> Result<Vec<u32>> {
    record_count(path, bytes.len() as u64, LABEL_BYTES)?;
    Ok(bytes
        .chunks_exact(LABEL_BYTES as usize)
        .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]))
        .collect())
}

/// Encodes points and remission as a `.bin` file. The slices must have the same length.
pub fn encode_points(points: &[[f32; 3]], remission: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * POINT_BYTES as usize);
    for (p, r) in points.iter().zip(remission) {
        for v in [p[0], p[1], p[2], *r] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Encodes raw label words as a `.label` file.
pub fn encode_labels(raw: &[u32]) -> Vec<u8> {
    raw.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// Builds a scan from decoded points and raw label words, mapping through `dataset`'s table.
pub fn assemble(
    dataset: Dataset,
    id: ScanId,
    (points, remission): (Vec<[f32; 3]>, Vec<f32>),
    raw: &[u32],
    points_path: &Path,
    labels_path: &Path,
) -> Result<Scan> {
    if points.len() != raw.len() {
        return Err(DataError::CountMismatch {
            points_path: points_path.to_path_buf(),
            points: points.len() as u64,
            labels_path: labels_path.to_path_buf(),
            labels: raw.len() as u64,
        });
    }
    let labels = raw.iter().map(|&w| dataset.to_common(w & 0xFFFF)).collect();
    Ok(Scan { id, points, remission, labels })
}

/// Reads one scan from a points file and its label file (any paths: the layout is not needed).
pub fn read_pair(
    dataset: Dataset,
    id: ScanId,
    points_path: &Path,
    labels_path: &Path,
) -> Result<Scan> {
    let pts = std::fs::read(points_path).map_err(|e| DataError::io("read", points_path, e))?;
    let lab = std::fs::read(labels_path).map_err(|e| DataError::io("read", labels_path, e))?;
    let decoded = decode_points(&pts, points_path)?;
    let raw = decode_labels(&lab, labels_path)?;
    assemble(dataset, id, decoded, &raw, points_path, labels_path)
}

/// Reads the points of a scan whose split publishes no labels: every label is 0 (ignore).
pub fn read_unlabelled(id: ScanId, points_path: &Path) -> Result<Scan> {
    let pts = std::fs::read(points_path).map_err(|e| DataError::io("read", points_path, e))?;
    let (points, remission) = decode_points(&pts, points_path)?;
    let labels = vec![0; points.len()];
    Ok(Scan { id, points, remission, labels })
}

/// Reads only the raw label words of a `.label` file.
pub fn read_raw_labels(path: &Path) -> Result<Vec<u32>> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io("read", path, e))?;
    decode_labels(&bytes, path)
}

/// Checks a frame's two files from their sizes alone (existence, whole records, equal counts),
/// without reading them. Returns the number of points.
pub fn check_pair(points_path: &Path, labels_path: &Path) -> Result<u64> {
    let points = record_count(points_path, file_size(points_path)?, POINT_BYTES)?;
    let labels = record_count(labels_path, file_size(labels_path)?, LABEL_BYTES)?;
    same_count(points_path, points, labels_path, labels)
}

/// Checks a points file without labels from its size alone. Returns the number of points.
pub fn check_points(points_path: &Path) -> Result<u64> {
    record_count(points_path, file_size(points_path)?, POINT_BYTES)
}

/// A file's size in bytes, or an I/O error naming it.
pub(crate) fn file_size(path: &Path) -> Result<u64> {
    std::fs::metadata(path).map(|m| m.len()).map_err(|e| DataError::io("stat", path, e))
}

/// `points` when the points and labels files hold as many records each, else
/// [`DataError::CountMismatch`] naming both files and both counts.
pub(crate) fn same_count(
    points_path: &Path,
    points: u64,
    labels_path: &Path,
    labels: u64,
) -> Result<u64> {
    if points != labels {
        return Err(DataError::CountMismatch {
            points_path: points_path.to_path_buf(),
            points,
            labels_path: labels_path.to_path_buf(),
            labels,
        });
    }
    Ok(points)
}

/// The frames of one sequence: every `velodyne/*.bin` whose stem is a frame number, sorted by
/// frame. Files with other names are reported, not skipped silently.
pub fn list_sequence(root: &Path, sequence: &str) -> Result<Vec<(u32, PathBuf)>> {
    let dir = root.join("sequences").join(sequence).join("velodyne");
    let entries = std::fs::read_dir(&dir).map_err(|e| DataError::io("list", &dir, e))?;
    let mut frames = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DataError::io("list", &dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("bin") {
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let frame = stem.parse::<u32>().map_err(|_| {
            DataError::invalid(
                "scan file name",
                format!("{}: the stem {stem:?} is not a frame number", path.display()),
            )
        })?;
        frames.push((frame, path));
    }
    frames.sort();
    Ok(frames)
}

/// Writes one frame in the layout (creating the directories): points, remission and raw label
/// words. The slices must have the same length.
pub fn write_frame(
    root: &Path,
    sequence: &str,
    frame: u32,
    points: &[[f32; 3]],
    remission: &[f32],
    raw: &[u32],
) -> Result<(PathBuf, PathBuf)> {
    if points.len() != raw.len() || points.len() != remission.len() {
        return Err(DataError::invalid(
            "frame",
            format!(
                "{} points, {} remission values and {} labels must be equally many",
                points.len(),
                remission.len(),
                raw.len()
            ),
        ));
    }
    let (pp, lp) = frame_paths(root, sequence, frame);
    for p in [&pp, &lp] {
        if let Some(dir) = p.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DataError::io("create", dir, e))?;
        }
    }
    std::fs::write(&pp, encode_points(points, remission))
        .map_err(|e| DataError::io("write", &pp, e))?;
    std::fs::write(&lp, encode_labels(raw)).map_err(|e| DataError::io("write", &lp, e))?;
    Ok((pp, lp))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fixtures/semantickitti")
    }

    fn id(frame: u32) -> ScanId {
        ScanId { dataset: Dataset::SemanticKitti, sequence: "00".into(), frame }
    }

    #[test]
    fn fixture_points_match_an_independent_decode() {
        let (pp, lp) = frame_paths(&fixture(), "00", 0);
        let scan = read_pair(Dataset::SemanticKitti, id(0), &pp, &lp).unwrap();
        assert_eq!(scan.len(), 50);
        // Bit patterns read once with `od -t x4` from the fixture file.
        let bits =
            |p: [f32; 3], r: f32| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), r.to_bits()];
        assert_eq!(
            bits(scan.points[0], scan.remission[0]),
            [0xc0b93c0f, 0xc1994563, 0x3f2c3986, 0x3e8a3d71]
        );
        assert_eq!(
            bits(scan.points[1], scan.remission[1]),
            [0x3fa3ebc9, 0xc11a9e47, 0x3ef6cd46, 0x3f000000]
        );
        assert_eq!(
            bits(scan.points[49], scan.remission[49]),
            [0xc0c24048, 0xc1974dc2, 0x3f2b7040, 0x3e8a3d71]
        );
        assert!((scan.points[0][0] - -5.788_581).abs() < 1e-6);
        assert!((scan.remission[1] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn fixture_labels_carry_the_expected_raw_ids_and_map_per_the_table() {
        let (pp, lp) = frame_paths(&fixture(), "00", 0);
        let raw = read_raw_labels(&lp).unwrap();
        // Counts read once with `od -t u4`: 25×50, 17×70, 3×71, 2×0, 2×80, 1×52.
        let count = |id: u32| raw.iter().filter(|&&w| w & 0xFFFF == id).count();
        assert_eq!(
            [count(0), count(50), count(52), count(70), count(71), count(80)],
            [2, 25, 1, 17, 3, 2]
        );
        let scan = read_pair(Dataset::SemanticKitti, id(0), &pp, &lp).unwrap();
        for (i, &w) in raw.iter().enumerate() {
            // 70 and 71 (vegetation, trunk) are vegetation; 0, 50, 52, 80 are ignored.
            let want = match w & 0xFFFF {
                70 | 71 => 10,
                0 | 50 | 52 | 80 => 0,
                other => panic!("unexpected raw id {other}"),
            };
            assert_eq!(scan.labels[i], want, "point {i}");
        }
        // Point 3 is raw 70 and point 13 is raw 52 (see `od`).
        assert_eq!((scan.labels[3], scan.labels[13]), (10, 0));
    }

    #[test]
    fn listing_finds_the_fixture_frame() {
        let frames = list_sequence(&fixture(), "00").unwrap();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].0, 0);
        assert_eq!(label_path_for(&frames[0].1), frame_paths(&fixture(), "00", 0).1);
        assert_eq!(check_pair(&frames[0].1, &label_path_for(&frames[0].1)).unwrap(), 50);
    }

    #[test]
    fn truncated_points_name_the_file_and_the_bytes() {
        let path = Path::new("x/000007.bin");
        let err = decode_points(&[0u8; 37], path).unwrap_err();
        match &err {
            DataError::Truncated { len, record, records, remainder, .. } => {
                assert_eq!((*len, *record, *records, *remainder), (37, 16, 2, 5));
            }
            other => panic!("wrong error {other:?}"),
        }
        let text = err.to_string();
        assert!(text.contains("x/000007.bin") && text.contains("37 bytes"), "{text}");
    }

    #[test]
    fn encode_then_decode_is_the_identity_and_counts_must_match() {
        let pts = vec![[1.0, -2.5, 3.25], [f32::MIN_POSITIVE, 0.0, -0.0]];
        let rem = vec![0.5, 1.0];
        let raw = vec![(3 << 16) | 10, 72];
        let path = Path::new("a.bin");
        assert_eq!(
            decode_points(&encode_points(&pts, &rem), path).unwrap(),
            (pts.clone(), rem.clone())
        );
        assert_eq!(decode_labels(&encode_labels(&raw), path).unwrap(), raw);
        let scan =
            assemble(Dataset::SemanticKitti, id(1), (pts.clone(), rem.clone()), &raw, path, path)
                .unwrap();
        assert_eq!(scan.labels, vec![1, 9]);
        let err = assemble(
            Dataset::SemanticKitti,
            id(1),
            (pts, rem),
            &raw[..1],
            path,
            Path::new("a.label"),
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("2 points") && err.to_string().contains("1 labels"),
            "{err}"
        );
    }

    #[test]
    fn poss_maps_its_own_ids() {
        let path = Path::new("p.bin");
        let pts = vec![[0.0; 3]; 3];
        let scan = assemble(
            Dataset::SemanticPoss,
            ScanId { dataset: Dataset::SemanticPoss, sequence: "03".into(), frame: 0 },
            (pts, vec![0.0; 3]),
            &[22, 8, (1 << 16) | 5],
            path,
            path,
        )
        .unwrap();
        assert_eq!(scan.labels, vec![7, 9, 6]);
    }

    #[test]
    fn named_splits_follow_the_spec() {
        assert_eq!(split_sequences(Dataset::SemanticKitti, "train").unwrap().len(), 10);
        assert!(!split_sequences(Dataset::SemanticKitti, "train").unwrap().contains(&"08"));
        assert_eq!(split_sequences(Dataset::SemanticKitti, "val").unwrap(), ["08"]);
        assert_eq!(split_sequences(Dataset::SemanticPoss, "target").unwrap(), ["03"]);
        assert!(split_sequences(Dataset::SemanticKitti, "target").is_err());
    }
}
