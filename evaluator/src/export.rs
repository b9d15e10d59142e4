//! Writes an inference run in SemanticKITTI's label format, for an outside evaluator to score
//! (`reference/score.py` in this repository): per scan, `sequences/<seq>/predictions/NNNNNN.label`
//! and `sequences/<seq>/labels/NNNNNN.label`, one little-endian `u32` per point with the common
//! class (0..=10, 0 = ignore) in the low 16 bits and instance 0 in the high 16; and
//! `scores.json`, this crate's own numbers for the same points under both scoring rules.
//!
//! The export holds the common labels, not the datasets' raw ids: the reference scores the same
//! classes the sweep does, so the only thing it checks is the counting and the IoU arithmetic.
//! This module does not score anything itself; it formats what [`crate::score`] computed.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use lidar::CLASS_NAMES;

use crate::infer::{Inference, ScanPrediction};
use crate::score::{CLASSES, Confusion, DomainScore, ScoringRule};

/// Name of the scores file in the export directory.
pub const SCORES_FILE: &str = "scores.json";

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file or directory could not be written.
    #[error("{op} {path}: {source}")]
    Io {
        /// `create` or `write`.
        op: &'static str,
        /// Where.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The run did not keep every scan's predictions, so the files would not match the scores.
    #[error(
        "the run kept predictions of {kept} of its {scans} scans; export needs all of them \
         (InferConfig::keeping(0..n))"
    )]
    NotAllKept {
        /// Scans kept.
        kept: usize,
        /// Scans in the run.
        scans: usize,
    },
    /// A sequence name that is not a plain directory name.
    #[error("scan {index}: sequence {sequence:?} is not a plain directory name")]
    BadSequence {
        /// The scan's index.
        index: usize,
        /// The name.
        sequence: String,
    },
    /// Two scans with the same sequence and frame would write the same file.
    #[error("scans {first} and {second} are both {sequence}/{frame:06}")]
    Duplicate {
        /// The earlier scan's index.
        first: usize,
        /// The later scan's index.
        second: usize,
        /// Their sequence.
        sequence: String,
        /// Their frame.
        frame: u32,
    },
    /// A scan whose predictions do not cover its points.
    #[error("scan {index}: {points} points but {predictions} predictions")]
    LengthMismatch {
        /// The scan's index.
        index: usize,
        /// Points.
        points: usize,
        /// Predictions.
        predictions: usize,
    },
}

/// What [`export`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExportReport {
    /// Scans written (two label files each).
    pub scans: usize,
    /// Points written per file kind.
    pub points: u64,
    /// The scores file.
    pub scores: PathBuf,
}

/// The label word of a common class: class in the low 16 bits, instance 0.
pub fn label_word(class: u8) -> u32 {
    u32::from(class)
}

/// Writes `inference` under `dir` (created if missing): every kept scan's predictions and ground
/// truth as `.label` files and [`SCORES_FILE`] with the run's own scores. The run must have kept
/// every scan, so that the files hold exactly the points the scores count.
pub fn export(dir: &Path, inference: &Inference) -> Result<ExportReport, ExportError> {
    if inference.kept.len() != inference.scans {
        return Err(ExportError::NotAllKept { kept: inference.kept.len(), scans: inference.scans });
    }
    check_names(&inference.kept)?;
    let mut points = 0u64;
    for s in &inference.kept {
        if s.predictions.len() != s.scan.len() || s.scan.labels.len() != s.scan.len() {
            return Err(ExportError::LengthMismatch {
                index: s.index,
                points: s.scan.len(),
                predictions: s.predictions.len(),
            });
        }
        let seq = dir.join("sequences").join(&s.scan.id.sequence);
        let name = format!("{:06}.label", s.scan.id.frame);
        write_labels(&seq.join("predictions"), &name, &s.predictions)?;
        write_labels(&seq.join("labels"), &name, &s.scan.labels)?;
        points += s.scan.len() as u64;
    }
    let scores = dir.join(SCORES_FILE);
    let json = scores_json(&inference.confusion, inference.scans, points);
    std::fs::write(&scores, json).map_err(|source| ExportError::Io {
        op: "write",
        path: scores.clone(),
        source,
    })?;
    Ok(ExportReport { scans: inference.scans, points, scores })
}

/// Whether `name` is one path component that stays inside its directory (no `.`, `..`,
/// separators or odd characters).
pub(crate) fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name != "."
        && name != ".."
        && name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.+".contains(c))
}

/// Refuses sequence names that would leave the directory and scans that would share a file.
fn check_names(scans: &[ScanPrediction]) -> Result<(), ExportError> {
    let mut seen = std::collections::HashMap::new();
    for s in scans {
        let seq = &s.scan.id.sequence;
        if !is_plain_name(seq) {
            return Err(ExportError::BadSequence { index: s.index, sequence: seq.clone() });
        }
        if let Some(first) = seen.insert((seq.clone(), s.scan.id.frame), s.index) {
            return Err(ExportError::Duplicate {
                first,
                second: s.index,
                sequence: seq.clone(),
                frame: s.scan.id.frame,
            });
        }
    }
    Ok(())
}

fn write_labels(dir: &Path, name: &str, classes: &[u8]) -> Result<(), ExportError> {
    std::fs::create_dir_all(dir).map_err(|source| ExportError::Io {
        op: "create",
        path: dir.to_path_buf(),
        source,
    })?;
    let bytes: Vec<u8> = classes.iter().flat_map(|&c| label_word(c).to_le_bytes()).collect();
    let path = dir.join(name);
    std::fs::write(&path, bytes).map_err(|source| ExportError::Io { op: "write", path, source })
}

/// The scores file: class names, the confusion matrix, and per rule the per-class IoU (`null`
/// where the rule does not score a class), mIoU, things, stuff and points.
pub fn scores_json(confusion: &Confusion, scans: usize, points: u64) -> String {
    let mut s = String::new();
    let names: Vec<String> = CLASS_NAMES.iter().map(|n| format!("\"{n}\"")).collect();
    let _ = writeln!(s, "{{");
    let _ = writeln!(s, "  \"classes\": [{}],", names.join(", "));
    let _ = writeln!(s, "  \"scans\": {scans},");
    let _ = writeln!(s, "  \"points\": {points},");
    let rows: Vec<String> = (1..=CLASSES as u8)
        .map(|t| {
            let row: Vec<String> =
                (1..=CLASSES as u8).map(|p| confusion.get(t, p).to_string()).collect();
            format!("    [{}]", row.join(", "))
        })
        .collect();
    let _ = writeln!(s, "  \"confusion\": [\n{}\n  ],", rows.join(",\n"));
    let _ = writeln!(s, "  \"rules\": {{");
    let rules = [("all_classes", ScoringRule::AllClasses), ("poss", ScoringRule::Poss)];
    for (k, (name, rule)) in rules.iter().enumerate() {
        let comma = if k + 1 < rules.len() { "," } else { "" };
        let _ = writeln!(s, "    \"{name}\": {}{comma}", score_json(&confusion.score(*rule)));
    }
    let _ = writeln!(s, "  }}");
    let _ = writeln!(s, "}}");
    s
}

fn score_json(score: &DomainScore) -> String {
    // Rust prints f64 as the shortest text that reads back to the same value.
    let num = |v: Option<f64>| v.map_or_else(|| "null".to_string(), |x| format!("{x:?}"));
    let iou: Vec<String> = score.iou.iter().map(|v| num(*v)).collect();
    format!(
        "{{\"iou\": [{}], \"miou\": {}, \"things\": {}, \"stuff\": {}, \"points\": {}}}",
        iou.join(", "),
        num(Some(score.miou)),
        num(score.things),
        num(score.stuff),
        score.points
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use lidar::{Dataset, Scan, ScanId};
    use std::time::Duration;

    fn scan(seq: &str, frame: u32, labels: Vec<u8>) -> Scan {
        let n = labels.len();
        Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: seq.into(), frame },
            points: vec![[1.0, 2.0, 0.0]; n],
            remission: vec![0.0; n],
            labels,
        }
    }

    fn inference(kept: Vec<ScanPrediction>) -> Inference {
        let mut confusion = Confusion::new();
        for k in &kept {
            confusion.add(&k.scan.labels, &k.predictions).expect("valid");
        }
        Inference {
            confusion,
            scans: kept.len(),
            points: kept.iter().map(|k| k.scan.len() as u64).sum(),
            kept,
            elapsed: Duration::ZERO,
        }
    }

    fn read_words(path: &Path) -> Vec<u32> {
        let bytes = std::fs::read(path).expect("written");
        bytes.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    }

    #[test]
    fn files_in_the_kitti_layout_and_scores_that_parse_back() {
        let dir = tempfile::tempdir().expect("tempdir");
        let run = inference(vec![
            ScanPrediction {
                index: 0,
                scan: scan("08", 7, vec![1, 1, 0, 9]),
                predictions: vec![1, 2, 3, 10],
            },
            ScanPrediction {
                index: 1,
                scan: scan("scene-0103", 0, vec![7, 10]),
                predictions: vec![7, 9],
            },
        ]);
        let report = export(dir.path(), &run).expect("exports");
        assert_eq!((report.scans, report.points), (2, 6));
        let seq = dir.path().join("sequences/08");
        assert_eq!(read_words(&seq.join("labels/000007.label")), [1, 1, 0, 9]);
        assert_eq!(read_words(&seq.join("predictions/000007.label")), [1, 2, 3, 10]);
        let nu = dir.path().join("sequences/scene-0103/predictions/000000.label");
        assert_eq!(read_words(&nu), [7, 9]);

        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report.scores).expect("written"))
                .expect("valid JSON");
        assert_eq!(json["scans"], 2);
        assert_eq!(json["points"], 6);
        assert_eq!(json["classes"][9], "vegetation");
        assert_eq!(json["confusion"][0][1], 1, "car predicted as bicycle");
        assert_eq!(json["confusion"][8][9], 1, "terrain predicted as vegetation");
        let all = &json["rules"]["all_classes"];
        // Car: tp 1, fn 1 → 1/2; terrain: fn 1, vegetation: fp 1 + fn 1 → 0.
        assert_eq!(all["iou"][0], 0.5);
        assert_eq!(all["iou"][8], 0.0);
        assert_eq!(all["points"], 5);
        let poss = &json["rules"]["poss"];
        // Under the POSS rule the vegetation predictions count as terrain: terrain's one point
        // is right, and the vegetation point predicted as terrain is a false positive: 1/2.
        assert_eq!(poss["iou"][8], 0.5);
        assert!(poss["iou"][9].is_null() && poss["iou"][3].is_null());
        let m = poss["miou"].as_f64().expect("number");
        let want = run.confusion.score(ScoringRule::Poss).miou;
        assert_eq!(m.to_bits(), want.to_bits(), "the JSON keeps every bit");
        assert!((want - (0.5 + 0.0 + 0.0 + 1.0 + 0.5) / 5.0).abs() < 1e-12);
    }

    #[test]
    fn refuses_partial_runs_bad_names_and_duplicates() {
        let dir = tempfile::tempdir().expect("tempdir");
        let one = ScanPrediction { index: 0, scan: scan("08", 0, vec![1]), predictions: vec![1] };
        let mut partial = inference(vec![one.clone()]);
        partial.scans = 2;
        let e = export(dir.path(), &partial).expect_err("partial");
        assert!(matches!(e, ExportError::NotAllKept { kept: 1, scans: 2 }), "{e}");

        let evil = ScanPrediction { scan: scan("../x", 0, vec![1]), ..one.clone() };
        let e = export(dir.path(), &inference(vec![evil])).expect_err("path");
        assert!(e.to_string().contains("../x"), "{e}");

        let twin = ScanPrediction { index: 1, ..one.clone() };
        let e = export(dir.path(), &inference(vec![one.clone(), twin])).expect_err("dup");
        assert!(matches!(e, ExportError::Duplicate { first: 0, second: 1, .. }), "{e}");

        let short = ScanPrediction { predictions: vec![], ..one };
        let mut run = inference(vec![]);
        run.kept = vec![short];
        run.scans = 1;
        let e = export(dir.path(), &run).expect_err("length");
        assert!(matches!(e, ExportError::LengthMismatch { index: 0, points: 1, .. }), "{e}");
        assert!(!dir.path().join("sequences").exists(), "nothing written for refused runs");
    }
}
