//! End-to-end tests of `sweep data synth|show|check`: the real binary, real files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use integration::{sweep_binary, workspace_path};

/// A fresh directory under the system temp dir, removed when dropped.
fn temp_dir(name: &str) -> tempfile::TempDir {
    integration::temp_dir(&format!("data-cli-{name}")).expect("create the test directory")
}

fn sweep(args: &[&str]) -> Output {
    Command::new(sweep_binary()).args(args).output().expect("run sweep")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn fixtures() -> PathBuf {
    workspace_path!("data/fixtures")
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("read the PNG");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn synth_writes_kitti_layout_that_check_accepts_and_show_renders() {
    let dir = temp_dir("kitti");
    let out = dir.path().to_str().unwrap();
    let run = sweep(&[
        "data",
        "synth",
        "--domain",
        "synthetic-kitti",
        "--split",
        "val",
        "--count",
        "2",
        "--out",
        out,
        "--seed",
        "5",
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let stdout = text(&run.stdout);
    assert!(stdout.contains("wrote 2 scans of synthetic-kitti val"), "{stdout}");
    assert!(stdout.contains("drivable-surface"), "{stdout}");
    assert!(text(&run.stderr).contains("2/2 scans"), "progress line: {}", text(&run.stderr));
    for f in
        ["velodyne/000000.bin", "velodyne/000001.bin", "labels/000000.label", "labels/000001.label"]
    {
        assert!(dir.path().join("sequences/08").join(f).is_file(), "{f}");
    }
    // The raw ids on disk are SemanticKITTI's: 40 (road) is the most common word.
    let labels = std::fs::read(dir.path().join("sequences/08/labels/000000.label")).unwrap();
    let road = labels
        .chunks_exact(4)
        .filter(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) == 40)
        .count();
    assert!(road * 10 > labels.len() / 4, "road words: {road}");

    let check = sweep(&[
        "data",
        "check",
        "--dataset",
        "semantic-kitti",
        "--root",
        out,
        "--split",
        "val",
        "--deep",
    ]);
    assert!(check.status.success(), "{}", text(&check.stderr));
    assert!(text(&check.stdout).contains("2 scans") && text(&check.stdout).contains("0 problems"));

    let png = dir.path().join("scan.png");
    let bin = dir.path().join("sequences/08/velodyne/000001.bin");
    let show = sweep(&[
        "data",
        "show",
        "--path",
        bin.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--pixels",
        "300",
    ]);
    assert!(show.status.success(), "{}", text(&show.stderr));
    assert_eq!(png_size(&png), (300 + 330, 356));
}

#[test]
fn check_lists_every_bad_file_and_fails() {
    let dir = temp_dir("bad");
    let out = dir.path().to_str().unwrap();
    let run = sweep(&[
        "data",
        "synth",
        "--domain",
        "synthetic-poss",
        "--split",
        "target",
        "--count",
        "3",
        "--out",
        out,
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let seq = dir.path().join("sequences/03");
    let bytes = std::fs::read(seq.join("velodyne/000000.bin")).unwrap();
    std::fs::write(seq.join("velodyne/000000.bin"), &bytes[..bytes.len() - 5]).unwrap();
    std::fs::remove_file(seq.join("labels/000002.label")).unwrap();
    let check =
        sweep(&["data", "check", "--dataset", "semantic-poss", "--root", out, "--split", "target"]);
    assert!(!check.status.success());
    let err = text(&check.stderr);
    assert!(
        err.contains("bad scan 0") && err.contains("truncated") && err.contains("11 stray bytes"),
        "{err}"
    );
    assert!(err.contains("bad scan 2") && err.contains("000002.label"), "{err}");
    assert!(!err.contains("bad scan 1"), "{err}");
    assert!(text(&check.stdout).contains("2 problems"));
}

#[test]
fn nuscenes_output_pairs_through_its_tables() {
    let dir = temp_dir("nuscenes");
    let out = dir.path().to_str().unwrap();
    let run = sweep(&[
        "data",
        "synth",
        "--domain",
        "synthetic-nuscenes",
        "--split",
        "val",
        "--count",
        "1",
        "--out",
        out,
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    for f in [
        "v1.0-trainval/lidarseg.json",
        "v1.0-trainval/sample_data.json",
        "v1.0-trainval/sample.json",
        "v1.0-trainval/scene.json",
        "splits/val.txt",
    ] {
        assert!(dir.path().join(f).is_file(), "{f}");
    }
    let check = sweep(&[
        "data",
        "check",
        "--dataset",
        "nuscenes",
        "--root",
        out,
        "--split",
        "val",
        "--deep",
    ]);
    assert!(check.status.success(), "{}", text(&check.stderr));
    let lidar = std::fs::read_dir(dir.path().join("samples/LIDAR_TOP"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let png = dir.path().join("n.png");
    // No --labels: the label file is found through lidarseg.json.
    let show = sweep(&[
        "data",
        "show",
        "--path",
        lidar.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--pixels",
        "200",
    ]);
    assert!(show.status.success(), "{}", text(&show.stderr));
    assert!(png.is_file());
}

#[test]
fn show_renders_synthetic_scans_and_real_fixtures() {
    let dir = temp_dir("show");
    let png = dir.path().join("p.png");
    let show = sweep(&[
        "data",
        "show",
        "--domain",
        "synthetic-poss",
        "--split",
        "target",
        "--index",
        "0",
        "--out",
        png.to_str().unwrap(),
        "--pixels",
        "400",
    ]);
    assert!(show.status.success(), "{}", text(&show.stderr));
    assert_eq!(png_size(&png), (400 + 330, 430));

    let nu = fixtures().join("nuscenes");
    let points = nu.join(
        "samples/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin",
    );
    let labels = nu.join("lidarseg/v1.0-trainval/5f6c1e0a0c3b444b97e78d2aa3fa34d2_lidarseg.bin");
    let png = dir.path().join("fixture.png");
    let show = sweep(&[
        "data",
        "show",
        "--path",
        points.to_str().unwrap(),
        "--labels",
        labels.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--pixels",
        "200",
    ]);
    assert!(show.status.success(), "{}", text(&show.stderr));
    assert!(text(&show.stdout).contains("40 points"), "{}", text(&show.stdout));
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = temp_dir("errors");
    let out = dir.path().to_str().unwrap();
    let run = sweep(&[
        "data",
        "synth",
        "--domain",
        "synthetic-waymo",
        "--split",
        "val",
        "--count",
        "1",
        "--out",
        out,
    ]);
    assert!(!run.status.success());
    assert!(
        text(&run.stderr).contains("synthetic-waymo")
            && text(&run.stderr).contains("synthetic-kitti")
    );

    let run = sweep(&[
        "data",
        "synth",
        "--domain",
        "synthetic-poss",
        "--split",
        "val",
        "--count",
        "1",
        "--out",
        out,
    ]);
    assert!(!run.status.success());
    assert!(text(&run.stderr).contains("target"), "{}", text(&run.stderr));

    let missing = dir.path().join("nope/000000.bin");
    let png = dir.path().join("x.png");
    let show = sweep(&[
        "data",
        "show",
        "--path",
        missing.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(!show.status.success());
    assert!(text(&show.stderr).contains("nope/000000.bin"), "{}", text(&show.stderr));

    let show = sweep(&["data", "show", "--out", png.to_str().unwrap()]);
    assert!(!show.status.success(), "neither --domain nor --path");

    let check =
        sweep(&["data", "check", "--dataset", "semantic-kitti", "--root", out, "--split", "val"]);
    assert!(!check.status.success());
    assert!(text(&check.stderr).contains("08"), "{}", text(&check.stderr));

    // The real fixture reads and renders with its labels found by the layout.
    let kitti = fixtures().join("semantickitti/sequences/00/velodyne/000000.bin");
    let show = sweep(&[
        "data",
        "show",
        "--path",
        kitti.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--pixels",
        "100",
    ]);
    assert!(show.status.success(), "{}", text(&show.stderr));
    assert!(text(&show.stdout).contains("50 points"));
}
