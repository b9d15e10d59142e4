//! nuScenes-lidarseg on disk: `samples/LIDAR_TOP/*.pcd.bin` (little-endian float32 x, y, z,
//! intensity, ring index per point) and `lidarseg/v1.0-*/<sample_data_token>_lidarseg.bin` (one
//! uint8 raw class id per point), paired through the devkit's JSON tables in `v1.0-*/`:
//! `lidarseg.json` (label file → sample_data token), `sample_data.json` (token → points file and
//! sample), `sample.json` (sample → scene) and `scene.json` (scene → name).
//!
//! A split is a list of scene names. The official lists live in the devkit's
//! `nuscenes/utils/splits.py`, which cannot be downloaded here: [`read_scene_list`] takes either
//! that file (copied into the data root, or anywhere) or a plain text file of scene names, one a
//! line. A caller holding a points file and its label file can also skip the tables entirely with
//! [`read_pair`].
//!
//! Pure decode and join functions, with file reading only in the `load`/`read` edges.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{DataError, Result};
use super::labels::Dataset;
use super::scan::{Scan, ScanEntry, ScanId};

/// Bytes per point in a `.pcd.bin` file: five float32.
pub const POINT_BYTES: u64 = 20;
/// The largest raw lidarseg class id (31, ego vehicle).
pub const MAX_RAW_ID: u8 = 31;
/// The devkit versions a data root may hold, in the order they are looked for.
pub const VERSIONS: [&str; 3] = ["v1.0-trainval", "v1.0-mini", "v1.0-test"];

/// One row of `sample_data.json`. Only `token`, `sample_token`, `filename` and `timestamp` take
/// part in the join; the other fields are kept so that written tables look like the devkit's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SampleData {
    /// Unique token.
    pub token: String,
    /// The sample (key frame) this file belongs to.
    pub sample_token: String,
    /// Ego pose token (not used by the reader).
    #[serde(default)]
    pub ego_pose_token: String,
    /// Calibrated sensor token (not used by the reader).
    #[serde(default)]
    pub calibrated_sensor_token: String,
    /// Microseconds since the epoch.
    pub timestamp: i64,
    /// File format, `pcd` for lidar.
    #[serde(default)]
    pub fileformat: String,
    /// Whether this is a key frame (only key frames carry lidarseg labels).
    #[serde(default)]
    pub is_key_frame: bool,
    /// Image height (0 for lidar).
    #[serde(default)]
    pub height: u32,
    /// Image width (0 for lidar).
    #[serde(default)]
    pub width: u32,
    /// Path relative to the data root, e.g. `samples/LIDAR_TOP/....pcd.bin`.
    pub filename: String,
    /// Previous sample_data token of the same sensor, or empty.
    #[serde(default)]
    pub prev: String,
    /// Next sample_data token of the same sensor, or empty.
    #[serde(default)]
    pub next: String,
}

/// One row of `sample.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Unique token.
    pub token: String,
    /// Microseconds since the epoch.
    #[serde(default)]
    pub timestamp: i64,
    /// Previous sample of the scene, or empty.
    #[serde(default)]
    pub prev: String,
    /// Next sample of the scene, or empty.
    #[serde(default)]
    pub next: String,
    /// The scene this sample belongs to.
    pub scene_token: String,
}

/// One row of `scene.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Unique token.
    pub token: String,
    /// Log token (not used by the reader).
    #[serde(default)]
    pub log_token: String,
    /// Number of samples.
    #[serde(default)]
    pub nbr_samples: u32,
    /// First sample token.
    #[serde(default)]
    pub first_sample_token: String,
    /// Last sample token.
    #[serde(default)]
    pub last_sample_token: String,
    /// Scene name, e.g. `scene-0003`: what split lists name.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
}

/// One row of `lidarseg.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Lidarseg {
    /// Unique token.
    pub token: String,
    /// The lidar sample_data this label file annotates.
    pub sample_data_token: String,
    /// Path relative to the data root, e.g. `lidarseg/v1.0-trainval/<token>_lidarseg.bin`.
    pub filename: String,
}

/// The four devkit tables the pairing needs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tables {
    /// `sample_data.json`.
    pub sample_data: Vec<SampleData>,
    /// `sample.json`.
    pub sample: Vec<Sample>,
    /// `scene.json`.
    pub scene: Vec<Scene>,
    /// `lidarseg.json`.
    pub lidarseg: Vec<Lidarseg>,
}

/// How many offending rows an error message lists before it just counts.
const LIST_AT_MOST: usize = 5;

fn parse_table<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io("read", path, e))?;
    serde_json::from_slice(&bytes)
        .map_err(|e| DataError::table(path, format!("not a JSON array of rows: {e}")))
}

fn write_table<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let text = serde_json::to_vec_pretty(rows)
        .map_err(|e| DataError::table(path, format!("cannot encode: {e}")))?;
    std::fs::write(path, text).map_err(|e| DataError::io("write", path, e))
}

/// Describes the first few of `bad` and how many there are.
fn summarise(bad: &[String], total: usize, what: &str) -> String {
    let shown: Vec<&str> = bad.iter().take(LIST_AT_MOST).map(String::as_str).collect();
    let more = if bad.len() > LIST_AT_MOST {
        format!(" and {} more", bad.len() - LIST_AT_MOST)
    } else {
        String::new()
    };
    format!("{} of {total} rows {what}: {}{more}", bad.len(), shown.join("; "))
}

/// Indexes rows by token, reporting duplicate tokens as a bad table.
fn by_token<'a, T>(
    path: &Path,
    rows: &'a [T],
    token: impl Fn(&T) -> &str,
) -> Result<HashMap<&'a str, &'a T>> {
    let mut map = HashMap::with_capacity(rows.len());
    let mut dups = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        if map.insert(token(row), row).is_some() {
            dups.push(format!("row {i} token {}", token(row)));
        }
    }
    if dups.is_empty() {
        Ok(map)
    } else {
        Err(DataError::table(path, summarise(&dups, rows.len(), "repeat a token")))
    }
}

impl Tables {
    /// The table directory of a data root: `<root>/<version>`.
    pub fn dir(root: &Path, version: &str) -> PathBuf {
        root.join(version)
    }

    /// Loads the four tables from `dir` (a `v1.0-*` folder).
    pub fn load(dir: &Path) -> Result<Tables> {
        Ok(Tables {
            sample_data: parse_table(&dir.join("sample_data.json"))?,
            sample: parse_table(&dir.join("sample.json"))?,
            scene: parse_table(&dir.join("scene.json"))?,
            lidarseg: parse_table(&dir.join("lidarseg.json"))?,
        })
    }

    /// Writes the four tables into `dir`, creating it.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| DataError::io("create", dir, e))?;
        write_table(&dir.join("sample_data.json"), &self.sample_data)?;
        write_table(&dir.join("sample.json"), &self.sample)?;
        write_table(&dir.join("scene.json"), &self.scene)?;
        write_table(&dir.join("lidarseg.json"), &self.lidarseg)
    }

    /// Joins the tables into scan entries: every lidarseg row, through its sample_data, sample and
    /// scene, restricted to the scenes named in `scenes` (all scenes when `None`). Paths are under
    /// `root`; `dir` names the tables in errors. Entries are sorted by scene name, then timestamp;
    /// a scan's frame is its position within its scene.
    ///
    /// Every broken reference, repeated token and unknown scene name is an error naming the table.
    pub fn join(
        &self,
        root: &Path,
        dir: &Path,
        scenes: Option<&[String]>,
    ) -> Result<Vec<ScanEntry>> {
        let sd_path = dir.join("sample_data.json");
        let sample_path = dir.join("sample.json");
        let scene_path = dir.join("scene.json");
        let seg_path = dir.join("lidarseg.json");
        let sample_data = by_token(&sd_path, &self.sample_data, |r| &r.token)?;
        let samples = by_token(&sample_path, &self.sample, |r| &r.token)?;
        let scene_rows = by_token(&scene_path, &self.scene, |r| &r.token)?;
        by_token(&seg_path, &self.lidarseg, |r| &r.token)?;

        let wanted: Option<HashSet<&str>> = scenes.map(|s| s.iter().map(String::as_str).collect());
        if let Some(wanted) = &wanted {
            let known: HashSet<&str> = self.scene.iter().map(|s| s.name.as_str()).collect();
            let mut missing: Vec<String> =
                wanted.iter().filter(|n| !known.contains(*n)).map(|n| n.to_string()).collect();
            if !missing.is_empty() {
                missing.sort();
                return Err(DataError::table(
                    &scene_path,
                    format!(
                        "{} of the split's {} scenes are not in the table ({} scenes): {}",
                        missing.len(),
                        wanted.len(),
                        self.scene.len(),
                        missing.iter().take(LIST_AT_MOST).cloned().collect::<Vec<_>>().join(", ")
                    ),
                ));
            }
        }

        let mut broken_seg = Vec::new();
        let mut broken_sd = Vec::new();
        let mut broken_sample = Vec::new();
        let mut labelled = HashSet::new();
        // scene name -> (timestamp, sample_data token, points, labels)
        let mut per_scene: BTreeMap<&str, Vec<(i64, &str, &str, &str)>> = BTreeMap::new();
        for (i, seg) in self.lidarseg.iter().enumerate() {
            let Some(sd) = sample_data.get(seg.sample_data_token.as_str()) else {
                broken_seg.push(format!("row {i} names sample_data {}", seg.sample_data_token));
                continue;
            };
            if !labelled.insert(sd.token.as_str()) {
                broken_seg.push(format!("row {i} labels sample_data {} a second time", sd.token));
                continue;
            }
            let Some(sample) = samples.get(sd.sample_token.as_str()) else {
                broken_sd.push(format!("token {} names sample {}", sd.token, sd.sample_token));
                continue;
            };
            let Some(scene) = scene_rows.get(sample.scene_token.as_str()) else {
                broken_sample
                    .push(format!("token {} names scene {}", sample.token, sample.scene_token));
                continue;
            };
            if wanted.as_ref().is_some_and(|w| !w.contains(scene.name.as_str())) {
                continue;
            }
            per_scene.entry(&scene.name).or_default().push((
                sd.timestamp,
                &sd.token,
                &sd.filename,
                &seg.filename,
            ));
        }
        for (path, bad, total, what) in [
            (
                &seg_path,
                &broken_seg,
                self.lidarseg.len(),
                "do not pair with exactly one sample_data.json row",
            ),
            (
                &sd_path,
                &broken_sd,
                self.sample_data.len(),
                "name a sample missing from sample.json",
            ),
            (
                &sample_path,
                &broken_sample,
                self.sample.len(),
                "name a scene missing from scene.json",
            ),
        ] {
            if !bad.is_empty() {
                return Err(DataError::table(path, summarise(bad, total, what)));
            }
        }

        let mut entries = Vec::new();
        for (scene, mut rows) in per_scene {
            rows.sort();
            for (frame, (_, _, points, labels)) in rows.into_iter().enumerate() {
                let frame = u32::try_from(frame).map_err(|_| {
                    DataError::table(&seg_path, format!("scene {scene} has over 2^32 scans"))
                })?;
                entries.push(ScanEntry {
                    id: ScanId { dataset: Dataset::NuScenes, sequence: scene.to_string(), frame },
                    points: root.join(points),
                    labels: Some(root.join(labels)),
                });
            }
        }
        Ok(entries)
    }
}

/// The first devkit version folder present under `root` (see [`VERSIONS`]).
pub fn find_version(root: &Path) -> Result<&'static str> {
    VERSIONS.iter().copied().find(|v| root.join(v).join("lidarseg.json").is_file()).ok_or_else(
        || {
            DataError::invalid(
                "nuScenes data root",
                format!(
                    "{}: none of {} holds a lidarseg.json",
                    root.display(),
                    VERSIONS.join(", ")
                ),
            )
        },
    )
}

/// Reads a list of scene names. A `.py` file is read as the devkit's `splits.py`: the literal list
/// assigned to `list_name` (`val = \ ['scene-0003', ...]`). Any other file is plain text, one scene
/// name a line, with blank lines and `#` comments ignored (`list_name` is then unused).
pub fn read_scene_list(path: &Path, list_name: &str) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io("read", path, e))?;
    if path.extension().and_then(|e| e.to_str()) == Some("py") {
        parse_splits_py(&text, list_name).map_err(|detail| DataError::table(path, detail))
    } else {
        Ok(text
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect())
    }
}

/// Extracts the literal list of strings assigned to `name` in a Python source (the devkit's
/// `splits.py` layout). The error names the line.
pub fn parse_splits_py(text: &str, name: &str) -> std::result::Result<Vec<String>, String> {
    let mut offset = 0;
    let mut start = None;
    for line in text.split_inclusive('\n') {
        let rest = line.strip_prefix(name).map(str::trim_start);
        if let Some(rest) = rest
            && let Some(after) = rest.strip_prefix('=')
            && !after.starts_with('=')
        {
            start = Some(offset + (line.len() - after.len()));
            break;
        }
        offset += line.len();
    }
    let start =
        start.ok_or_else(|| format!("no assignment `{name} = [...]` at the start of a line"))?;
    let line_of = |at: usize| text[..at].matches('\n').count() + 1;
    let mut chars = text[start..].char_indices().map(|(i, c)| (i + start, c)).peekable();
    // Skip blanks and line continuations up to the opening bracket.
    loop {
        match chars.next() {
            Some((_, c)) if c.is_whitespace() || c == '\\' => {}
            Some((_, '[')) => break,
            Some((at, c)) => {
                return Err(format!(
                    "line {}: `{name}` is not a literal list (found {c:?})",
                    line_of(at)
                ));
            }
            None => return Err(format!("`{name} =` has no list after it")),
        }
    }
    let mut names = Vec::new();
    loop {
        match chars.next() {
            Some((_, c)) if c.is_whitespace() || c == ',' => {}
            Some((_, ']')) => return Ok(names),
            Some((at, q @ ('\'' | '"'))) => {
                let mut s = String::new();
                loop {
                    match chars.next() {
                        Some((_, c)) if c == q => break,
                        Some((_, '\n')) | None => {
                            return Err(format!("line {}: unterminated string", line_of(at)));
                        }
                        Some((_, c)) => s.push(c),
                    }
                }
                names.push(s);
            }
            Some((_, '#')) => {
                for (_, c) in chars.by_ref() {
                    if c == '\n' {
                        break;
                    }
                }
            }
            Some((at, c)) => {
                return Err(format!("line {}: unexpected {c:?} in the list `{name}`", line_of(at)));
            }
            None => return Err(format!("the list `{name}` is not closed with `]`")),
        }
    }
}

/// The columns of a `.pcd.bin` file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LidarPoints {
    /// x, y, z in metres.
    pub points: Vec<[f32; 3]>,
    /// Intensity, 0..255.
    pub intensity: Vec<f32>,
    /// Ring (beam) index, stored as a float.
    pub ring: Vec<f32>,
}

/// Decodes a `.pcd.bin` file's bytes into points, intensity and ring index.
pub fn decode_points(bytes: &[u8], path: &Path) -> Result<LidarPoints> {
    let n = super::kitti::record_count(path, bytes.len() as u64, POINT_BYTES)? as usize;
    let mut out = LidarPoints {
        points: Vec::with_capacity(n),
        intensity: Vec::with_capacity(n),
        ring: Vec::with_capacity(n),
    };
    for rec in bytes.chunks_exact(POINT_BYTES as usize) {
        let f = |i: usize| f32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
        out.points.push([f(0), f(4), f(8)]);
        out.intensity.push(f(12));
        out.ring.push(f(16));
    }
    Ok(out)
}

/// Encodes points, intensity and ring index as a `.pcd.bin` file (equal lengths).
pub fn encode_points(points: &[[f32; 3]], intensity: &[f32], ring: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * POINT_BYTES as usize);
    for ((p, i), r) in points.iter().zip(intensity).zip(ring) {
        for v in [p[0], p[1], p[2], *i, *r] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Checks that every byte of a lidarseg file is a class id (0..=31).
pub fn check_label_values(raw: &[u8], path: &Path) -> Result<()> {
    let mut bad = raw.iter().enumerate().filter(|(_, v)| **v > MAX_RAW_ID);
    if let Some((point, value)) = bad.next() {
        return Err(DataError::LabelOutOfRange {
            path: path.to_path_buf(),
            point: point as u64,
            value: u64::from(*value),
            max: u64::from(MAX_RAW_ID),
            count: 1 + bad.count() as u64,
        });
    }
    Ok(())
}

/// Reads one scan from a points file and its lidarseg label file, given directly.
pub fn read_pair(id: ScanId, points_path: &Path, labels_path: &Path) -> Result<Scan> {
    let pts = std::fs::read(points_path).map_err(|e| DataError::io("read", points_path, e))?;
    let raw = std::fs::read(labels_path).map_err(|e| DataError::io("read", labels_path, e))?;
    let LidarPoints { points, intensity: remission, .. } = decode_points(&pts, points_path)?;
    if points.len() != raw.len() {
        return Err(DataError::CountMismatch {
            points_path: points_path.to_path_buf(),
            points: points.len() as u64,
            labels_path: labels_path.to_path_buf(),
            labels: raw.len() as u64,
        });
    }
    check_label_values(&raw, labels_path)?;
    let labels = raw.iter().map(|&b| Dataset::NuScenes.to_common(u32::from(b))).collect();
    Ok(Scan { id, points, remission, labels })
}

/// Checks a pair from file sizes alone; returns the number of points.
pub fn check_pair(points_path: &Path, labels_path: &Path) -> Result<u64> {
    use super::kitti::{file_size, record_count, same_count};
    let points = record_count(points_path, file_size(points_path)?, POINT_BYTES)?;
    // One label byte per point.
    same_count(points_path, points, labels_path, file_size(labels_path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    const POINTS: &str =
        "samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin";
    const LABELS: &str = "lidarseg/v1.0-trainval/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin";
    const SD_TOKEN: &str = "5f6c1e0a0c3b444b97e78d2aa3fa34d2";

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fixtures/nuscenes")
    }

    fn id() -> ScanId {
        ScanId { dataset: Dataset::NuScenes, sequence: "scene-0001".into(), frame: 0 }
    }

    /// The tables that pair the fixture: one scene with one sample whose lidar file is the fixture,
    /// and a second scene with no labels.
    fn tables() -> Tables {
        Tables {
            sample_data: vec![SampleData {
                token: SD_TOKEN.into(),
                sample_token: "s1".into(),
                timestamp: 1_533_201_470_948_018,
                filename: POINTS.into(),
                is_key_frame: true,
                ..Default::default()
            }],
            sample: vec![Sample {
                token: "s1".into(),
                scene_token: "sc1".into(),
                ..Default::default()
            }],
            scene: vec![
                Scene { token: "sc1".into(), name: "scene-0001".into(), ..Default::default() },
                Scene { token: "sc2".into(), name: "scene-0002".into(), ..Default::default() },
            ],
            lidarseg: vec![Lidarseg {
                token: "l1".into(),
                sample_data_token: SD_TOKEN.into(),
                filename: LABELS.into(),
            }],
        }
    }

    #[test]
    fn fixture_pair_matches_an_independent_decode() {
        let root = fixture();
        let scan = read_pair(id(), &root.join(POINTS), &root.join(LABELS)).unwrap();
        assert_eq!(scan.len(), 40);
        // Bit patterns read once with `od -t x4`; point 0 is (3.7575, -0.3804, -1.8963), intensity 6.
        let p0 = scan.points[0].map(f32::to_bits);
        assert_eq!(p0, [0x40707b07, 0xbec2be0b, 0xbff2badc]);
        assert_eq!(scan.remission[0], 6.0);
        assert_eq!(scan.points[39].map(f32::to_bits), [0xbfd6937f, 0xc06f6585, 0xbfa3b4ae]);
        assert_eq!(scan.remission[39], 3.0);
        // Raw bytes 24 24 28 28 24 31 ... (od -t u1): driveable 24 -> 7, manmade 28 and ego 31 -> 0.
        assert_eq!(&scan.labels[..6], &[7, 7, 0, 0, 7, 0]);
        // Byte 21 is 17 (car -> 1), byte 14 is 27 (terrain -> 9), byte 34 is 30 (vegetation -> 10).
        assert_eq!((scan.labels[21], scan.labels[14], scan.labels[34]), (1, 9, 10));
        let count = |c: u8| scan.labels.iter().filter(|&&l| l == c).count();
        // 15 driveable, 2 car, 1 terrain, 1 vegetation; 12 manmade + 9 ego are ignored.
        assert_eq!([count(7), count(1), count(9), count(10), count(0)], [15, 2, 1, 1, 21]);
        let ring = decode_points(&std::fs::read(root.join(POINTS)).unwrap(), Path::new(POINTS))
            .unwrap()
            .ring;
        assert_eq!((ring[0], ring[39]), (3.0, 10.0));
    }

    #[test]
    fn table_join_pairs_the_fixture_through_written_json() {
        let dir = tempfile::tempdir().unwrap();
        let tables = tables();
        tables.save(dir.path()).unwrap();
        let loaded = Tables::load(dir.path()).unwrap();
        assert_eq!(loaded, tables);
        let root = fixture();
        let entries = loaded.join(&root, dir.path(), Some(&["scene-0001".to_string()])).unwrap();
        assert_eq!(entries.len(), 1);
        assert_eq!(entries[0].points, root.join(POINTS));
        assert_eq!(entries[0].labels, Some(root.join(LABELS)));
        assert_eq!(entries[0].id, id());
        // A split of the other scene holds nothing; all scenes hold the one scan.
        assert!(
            loaded.join(&root, dir.path(), Some(&["scene-0002".to_string()])).unwrap().is_empty()
        );
        assert_eq!(loaded.join(&root, dir.path(), None).unwrap().len(), 1);
    }

    #[test]
    fn frames_follow_timestamps_within_a_scene() {
        let mut t = tables();
        t.sample_data[0].timestamp = 20;
        t.sample_data.push(SampleData {
            token: "early".into(),
            sample_token: "s1".into(),
            timestamp: 10,
            filename: "samples/LIDAR_TOP/early.pcd.bin".into(),
            ..Default::default()
        });
        t.lidarseg.push(Lidarseg {
            token: "l2".into(),
            sample_data_token: "early".into(),
            filename: "e.bin".into(),
        });
        let entries = t.join(Path::new("/r"), Path::new("/r/v"), None).unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(
            (entries[0].id.frame, entries[0].labels.as_deref()),
            (0, Some(Path::new("/r/e.bin")))
        );
        assert_eq!(entries[1].id.frame, 1);
    }

    #[test]
    fn inconsistent_tables_name_the_table_and_the_rows() {
        let dir = Path::new("/data/v1.0-mini");
        let mut t = tables();
        t.lidarseg[0].sample_data_token = "nope".into();
        let err = t.join(Path::new("/data"), dir, None).unwrap_err().to_string();
        assert!(
            err.contains("lidarseg.json") && err.contains("1 of 1 rows") && err.contains("nope"),
            "{err}"
        );

        let mut t = tables();
        t.sample[0].scene_token = "lost".into();
        let err = t.join(Path::new("/data"), dir, None).unwrap_err().to_string();
        assert!(err.contains("sample.json") && err.contains("lost"), "{err}");

        let mut t = tables();
        t.scene.push(t.scene[0].clone());
        let err = t.join(Path::new("/data"), dir, None).unwrap_err().to_string();
        assert!(err.contains("scene.json") && err.contains("repeat a token"), "{err}");

        let err = tables()
            .join(Path::new("/data"), dir, Some(&["scene-9999".to_string()]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("scene.json")
                && err.contains("1 of the split's 1 scenes")
                && err.contains("scene-9999"),
            "{err}"
        );
    }

    #[test]
    fn unreadable_tables_are_bad_tables() {
        let dir = tempfile::tempdir().unwrap();
        tables().save(dir.path()).unwrap();
        std::fs::write(dir.path().join("sample.json"), b"[{\"token\": 3}]").unwrap();
        let err = Tables::load(dir.path()).unwrap_err();
        assert!(matches!(err, DataError::BadTable { .. }), "{err:?}");
        assert!(
            err.to_string().contains("sample.json") && err.to_string().contains("line 1"),
            "{err}"
        );
        std::fs::remove_file(dir.path().join("scene.json")).unwrap();
        std::fs::write(dir.path().join("sample.json"), b"[]").unwrap();
        assert!(matches!(Tables::load(dir.path()).unwrap_err(), DataError::Io { .. }));
    }

    #[test]
    fn splits_py_lists_are_parsed() {
        let text = "import x\n\ntrain = \\\n    ['scene-0001', 'scene-0002',\n     'scene-0004']\n\nval = \\\n    ['scene-0003', # c\n 'scene-0012']\nval_x = ['no']\n";
        assert_eq!(
            parse_splits_py(text, "train").unwrap(),
            ["scene-0001", "scene-0002", "scene-0004"]
        );
        assert_eq!(parse_splits_py(text, "val").unwrap(), ["scene-0003", "scene-0012"]);
        assert!(parse_splits_py(text, "test").unwrap_err().contains("no assignment"));
        let err = parse_splits_py("val = list(x)\n", "val").unwrap_err();
        assert!(err.contains("line 1") && err.contains("not a literal list"), "{err}");
        assert!(parse_splits_py("val = ['a'\n", "val").unwrap_err().contains("not closed"));
    }

    #[test]
    fn text_scene_lists_skip_comments() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("val.txt");
        std::fs::write(&path, "# official val\nscene-0003\n\n scene-0012  # second\n").unwrap();
        assert_eq!(read_scene_list(&path, "val").unwrap(), ["scene-0003", "scene-0012"]);
    }

    #[test]
    fn bad_label_files_are_reported_with_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let root = fixture();
        let labels = dir.path().join("short_lidarseg.bin");
        std::fs::write(&labels, [24u8; 39]).unwrap();
        let err = read_pair(id(), &root.join(POINTS), &labels).unwrap_err().to_string();
        assert!(
            err.contains("40 points")
                && err.contains("39 labels")
                && err.contains("short_lidarseg.bin"),
            "{err}"
        );
        assert!(check_pair(&root.join(POINTS), &labels).is_err());
        let mut bytes = vec![24u8; 40];
        bytes[7] = 200;
        bytes[9] = 32;
        std::fs::write(&labels, &bytes).unwrap();
        let err = read_pair(id(), &root.join(POINTS), &labels).unwrap_err();
        assert!(
            matches!(err, DataError::LabelOutOfRange { point: 7, value: 200, count: 2, .. }),
            "{err:?}"
        );
        let points = dir.path().join("cut.pcd.bin");
        std::fs::write(&points, &std::fs::read(root.join(POINTS)).unwrap()[..798]).unwrap();
        let err = read_pair(id(), &points, &root.join(LABELS)).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::Truncated { len: 798, record: 20, records: 39, remainder: 18, .. }
            ),
            "{err:?}"
        );
        let err = read_pair(id(), &dir.path().join("absent.pcd.bin"), &labels).unwrap_err();
        assert!(err.to_string().contains("absent.pcd.bin"), "{err}");
    }
}
