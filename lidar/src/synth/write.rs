//! Writes a synthetic split to disk in its real dataset's layout, so the real readers read it back:
//! SemanticKITTI/POSS `sequences/NN/{velodyne,labels}` with raw ids, nuScenes
//! `samples/LIDAR_TOP` + `lidarseg/v1.0-trainval` + the four devkit tables of the join, and the
//! split's scene list in `splits/<split>.txt`.
//!
//! The tables written hold what the pairing needs (tokens, file names, timestamps, scene names);
//! ego poses and calibrations are left empty, so the devkit itself cannot load them.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;

use super::rng::{hash, hash_str};
use super::{Domain, NUSCENES_FRAMES_PER_SCENE, SynthScan, generate};
use crate::error::{DataError, Result};
use crate::kitti;
use crate::nuscenes::{self, Lidarseg, Sample, SampleData, Scene, Tables};

/// The devkit version folder synthetic nuScenes splits are written to.
pub const NUSCENES_VERSION: &str = "v1.0-trainval";

/// What a write produced.
#[derive(Clone, Debug, PartialEq)]
pub struct WriteReport {
    /// Scans written.
    pub scans: u32,
    /// Points written.
    pub points: u64,
    /// Points per common class 0..=10 (0 = ignore).
    pub class_points: [u64; 11],
    /// Every file written, points and labels.
    pub files: usize,
}

/// Options of [`write_split`].
#[derive(Clone, Debug)]
pub struct WriteConfig {
    /// The data root to write under.
    pub root: PathBuf,
    /// The domain.
    pub domain: Domain,
    /// One of the domain's splits.
    pub split: String,
    /// Scans to write (indices `0..count`).
    pub count: u32,
    /// Generator seed.
    pub seed: u64,
    /// Generator threads (at least 1).
    pub threads: usize,
}

/// Generates and writes a split; `progress(done, total)` is called after each scan is written.
///
/// Writing the same split again replaces it: KITTI-style frames are overwritten in place (a
/// sequence that already holds frames past `count` is refused rather than left half stale), and
/// nuScenes table rows of the split's scenes are replaced. A nuScenes root whose tables hold
/// scenes that are not synthetic is refused, so a real dataset is never edited.
pub fn write_split(cfg: &WriteConfig, progress: &mut dyn FnMut(u32, u32)) -> Result<WriteReport> {
    cfg.domain.check_split(&cfg.split)?;
    match cfg.domain {
        Domain::NuScenes => write_nuscenes(cfg, progress),
        _ => write_kitti(cfg, progress),
    }
}

/// Generates scans `0..count` on `threads` threads and hands each to `sink` on the calling thread,
/// in completion order. Stops at the first error (of generation or of the sink).
fn produce(cfg: &WriteConfig, sink: &mut dyn FnMut(u32, SynthScan) -> Result<()>) -> Result<()> {
    let next = AtomicU32::new(0);
    let threads = cfg.threads.max(1);
    let (tx, rx) = mpsc::sync_channel::<(u32, Result<SynthScan>)>(threads * 2);
    std::thread::scope(|s| {
        for _ in 0..threads {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= cfg.count {
                        break;
                    }
                    let scan = generate(cfg.domain, &cfg.split, i, cfg.seed);
                    // A closed channel means the writer stopped on an error: stop too.
                    if tx.send((i, scan)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, scan) in rx {
            sink(i, scan?)?;
        }
        Ok(())
    })
}

fn tally(report: &mut WriteReport, s: &SynthScan) {
    report.scans += 1;
    report.points += s.scan.len() as u64;
    for &l in &s.scan.labels {
        report.class_points[usize::from(l.min(10))] += 1;
    }
    report.files += 2;
}

fn write_kitti(cfg: &WriteConfig, progress: &mut dyn FnMut(u32, u32)) -> Result<WriteReport> {
    let sequence = cfg.domain.scan_id(&cfg.split, 0).sequence;
    let dir = cfg.root.join("sequences").join(&sequence).join("velodyne");
    if dir.is_dir() {
        let stale: Vec<u32> = kitti::list_sequence(&cfg.root, &sequence)?
            .into_iter()
            .map(|(f, _)| f)
            .filter(|f| *f >= cfg.count)
            .collect();
        if let Some(first) = stale.first() {
            return Err(DataError::invalid(
                "output",
                format!(
                    "{} already holds {} frames at or past --count {} (the first is {first:06}); \
                     remove them or write to another directory",
                    dir.display(),
                    stale.len(),
                    cfg.count
                ),
            ));
        }
    }
    let mut report = WriteReport { scans: 0, points: 0, class_points: [0; 11], files: 0 };
    produce(cfg, &mut |i, s| {
        kitti::write_frame(&cfg.root, &sequence, i, &s.scan.points, &s.scan.remission, &s.raw)?;
        tally(&mut report, &s);
        progress(report.scans, cfg.count);
        Ok(())
    })?;
    Ok(report)
}

/// A devkit-style token (32 hex digits) for one row: a function of the domain, split, index and
/// table, not of the seed, so a rewrite with another seed replaces the same files.
fn token(cfg: &WriteConfig, table: &str, index: u32) -> String {
    let base =
        [hash_str(cfg.domain.name()), hash_str(&cfg.split), hash_str(table), u64::from(index)];
    let a = hash(&base);
    let b = hash(&[a, 0x70_6b_65_6e]);
    format!("{a:016x}{b:016x}")
}

/// Microseconds of scan `index`: key frames 0.5 s apart, scenes 100 s apart, splits far apart.
fn timestamp(split: &str, index: u32) -> i64 {
    let split_base = 1_600_000_000_000_000 + (hash_str(split) % 1000) as i64 * 1_000_000_000;
    let scene = i64::from(index / NUSCENES_FRAMES_PER_SCENE);
    let frame = i64::from(index % NUSCENES_FRAMES_PER_SCENE);
    split_base + scene * 100_000_000 + frame * 500_000
}

fn write_nuscenes(cfg: &WriteConfig, progress: &mut dyn FnMut(u32, u32)) -> Result<WriteReport> {
    let root = &cfg.root;
    let dir = Tables::dir(root, NUSCENES_VERSION);
    let prefix = format!("synthetic-{}-", cfg.split);
    let mut tables =
        if dir.join("lidarseg.json").is_file() { Tables::load(&dir)? } else { Tables::default() };
    if let Some(real) = tables.scene.iter().find(|s| !s.name.starts_with("synthetic-")) {
        return Err(DataError::table(
            dir.join("scene.json"),
            format!(
                "holds the non-synthetic scene {:?}: refusing to edit a real dataset's tables",
                real.name
            ),
        ));
    }
    drop_scenes(&mut tables, &prefix);

    let lidar_dir = root.join("samples").join("LIDAR_TOP");
    let seg_dir = root.join("lidarseg").join(NUSCENES_VERSION);
    for d in [&lidar_dir, &seg_dir] {
        std::fs::create_dir_all(d).map_err(|e| DataError::io("create", d, e))?;
    }
    let mut report = WriteReport { scans: 0, points: 0, class_points: [0; 11], files: 0 };
    produce(cfg, &mut |i, s| {
        let sd = token(cfg, "sample_data", i);
        let points_name = format!(
            "samples/LIDAR_TOP/n000-synthetic__LIDAR_TOP__{}.pcd.bin",
            timestamp(&cfg.split, i)
        );
        let labels_name = format!("lidarseg/{NUSCENES_VERSION}/{sd}_lidarseg.bin");
        let ring: Vec<f32> = s.ring.iter().map(|&r| f32::from(r)).collect();
        let raw: Vec<u8> = s.raw.iter().map(|&r| u8::try_from(r).unwrap_or(0)).collect();
        let (pp, lp) = (root.join(&points_name), root.join(&labels_name));
        std::fs::write(&pp, nuscenes::encode_points(&s.scan.points, &s.scan.remission, &ring))
            .map_err(|e| DataError::io("write", &pp, e))?;
        std::fs::write(&lp, &raw).map_err(|e| DataError::io("write", &lp, e))?;
        tally(&mut report, &s);
        progress(report.scans, cfg.count);
        Ok(())
    })?;

    // Rows in index order, linked within each scene.
    let scenes = cfg.count.div_ceil(NUSCENES_FRAMES_PER_SCENE);
    let mut names = Vec::new();
    for k in 0..scenes {
        let first = k * NUSCENES_FRAMES_PER_SCENE;
        let last = (first + NUSCENES_FRAMES_PER_SCENE).min(cfg.count) - 1;
        let name = cfg.domain.scan_id(&cfg.split, first).sequence;
        let scene_token = token(cfg, "scene", k);
        for i in first..=last {
            let link = |table: &str, j: u32| {
                if (first..=last).contains(&j) { token(cfg, table, j) } else { String::new() }
            };
            let prev = i.checked_sub(1).unwrap_or(u32::MAX);
            tables.sample.push(Sample {
                token: token(cfg, "sample", i),
                timestamp: timestamp(&cfg.split, i),
                prev: link("sample", prev),
                next: link("sample", i + 1),
                scene_token: scene_token.clone(),
            });
            let sd = token(cfg, "sample_data", i);
            tables.sample_data.push(SampleData {
                token: sd.clone(),
                sample_token: token(cfg, "sample", i),
                timestamp: timestamp(&cfg.split, i),
                fileformat: "pcd".into(),
                is_key_frame: true,
                filename: format!(
                    "samples/LIDAR_TOP/n000-synthetic__LIDAR_TOP__{}.pcd.bin",
                    timestamp(&cfg.split, i)
                ),
                prev: link("sample_data", prev),
                next: link("sample_data", i + 1),
                ..SampleData::default()
            });
            tables.lidarseg.push(Lidarseg {
                token: token(cfg, "lidarseg", i),
                sample_data_token: sd.clone(),
                filename: format!("lidarseg/{NUSCENES_VERSION}/{sd}_lidarseg.bin"),
            });
        }
        tables.scene.push(Scene {
            token: scene_token,
            nbr_samples: last - first + 1,
            first_sample_token: token(cfg, "sample", first),
            last_sample_token: token(cfg, "sample", last),
            name: name.clone(),
            description: format!("{} {} seed {}", cfg.domain.name(), cfg.split, cfg.seed),
            ..Scene::default()
        });
        names.push(name);
    }
    tables.save(&dir)?;
    let list = root.join("splits").join(format!("{}.txt", cfg.split));
    if let Some(parent) = list.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DataError::io("create", parent, e))?;
    }
    let text =
        format!("# {} {} seed {}\n{}\n", cfg.domain.name(), cfg.split, cfg.seed, names.join("\n"));
    std::fs::write(&list, text).map_err(|e| DataError::io("write", &list, e))?;
    report.files += 5;
    Ok(report)
}

/// Removes the scenes whose names start with `prefix`, with their samples, sample data and labels.
fn drop_scenes(tables: &mut Tables, prefix: &str) {
    use std::collections::HashSet;
    let scenes: HashSet<String> = tables
        .scene
        .iter()
        .filter(|s| s.name.starts_with(prefix))
        .map(|s| s.token.clone())
        .collect();
    tables.scene.retain(|s| !scenes.contains(&s.token));
    let samples: HashSet<String> = tables
        .sample
        .iter()
        .filter(|s| scenes.contains(&s.scene_token))
        .map(|s| s.token.clone())
        .collect();
    tables.sample.retain(|s| !samples.contains(&s.token));
    let sds: HashSet<String> = tables
        .sample_data
        .iter()
        .filter(|s| samples.contains(&s.sample_token))
        .map(|s| s.token.clone())
        .collect();
    tables.sample_data.retain(|s| !sds.contains(&s.token));
    tables.lidarseg.retain(|s| !sds.contains(&s.sample_data_token));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::{DatasetReader, NuScenesOptions, Split};
    use std::path::Path;

    fn cfg(root: &Path, domain: Domain, split: &str, count: u32) -> WriteConfig {
        WriteConfig {
            root: root.to_path_buf(),
            domain,
            split: split.into(),
            count,
            seed: 3,
            threads: 2,
        }
    }

    /// Generated == read back, point for point, through the real reader of each layout.
    #[test]
    fn every_domain_reads_back_identically() {
        for (domain, split, count) in
            [(Domain::Kitti, "val", 2), (Domain::Poss, "target", 2), (Domain::NuScenes, "val", 41)]
        {
            let dir = tempfile::tempdir().unwrap();
            let c = cfg(dir.path(), domain, split, count);
            let mut calls = Vec::new();
            let report = write_split(&c, &mut |d, t| calls.push((d, t))).unwrap();
            assert_eq!(report.scans, count);
            assert_eq!(calls.last(), Some(&(count, count)));
            let back =
                Split::open(domain.dataset(), dir.path(), split, &NuScenesOptions::default())
                    .unwrap();
            assert_eq!(back.len(), count as usize, "{domain:?}");
            assert!(back.check(true).is_ok());
            // Reading every scan back is slow in debug builds: compare the first and the last.
            for i in [0, count - 1] {
                let want = generate(domain, split, i, 3).unwrap().scan;
                let got = back.read(i as usize).unwrap();
                assert_eq!(got.id, want.id, "{domain:?} scan {i}");
                assert_eq!(got, want, "{domain:?} scan {i}");
            }
            assert_eq!(report.points, back.check(false).points);
        }
    }

    #[test]
    fn rewriting_replaces_and_stale_frames_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        write_split(&cfg(dir.path(), Domain::Poss, "target", 2), &mut |_, _| {}).unwrap();
        // Same count again: overwritten in place.
        write_split(&cfg(dir.path(), Domain::Poss, "target", 2), &mut |_, _| {}).unwrap();
        let err = write_split(&cfg(dir.path(), Domain::Poss, "target", 1), &mut |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains("000001") && err.contains("--count 1"), "{err}");
    }

    #[test]
    fn nuscenes_splits_share_a_root_and_real_tables_are_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        write_split(&cfg(dir.path(), Domain::NuScenes, "train", 1), &mut |_, _| {}).unwrap();
        write_split(&cfg(dir.path(), Domain::NuScenes, "val", 2), &mut |_, _| {}).unwrap();
        // Rewriting val with fewer scans replaces its rows.
        write_split(&cfg(dir.path(), Domain::NuScenes, "val", 1), &mut |_, _| {}).unwrap();
        let tables = Tables::load(&Tables::dir(dir.path(), NUSCENES_VERSION)).unwrap();
        assert_eq!((tables.scene.len(), tables.lidarseg.len()), (2, 2));
        let val =
            Split::open(crate::Dataset::NuScenes, dir.path(), "val", &NuScenesOptions::default())
                .unwrap();
        assert_eq!(val.len(), 1);
        let train =
            Split::open(crate::Dataset::NuScenes, dir.path(), "train", &NuScenesOptions::default())
                .unwrap();
        assert_eq!(train.entries()[0].id.sequence, "synthetic-train-0000");

        let mut real = tables.clone();
        real.scene[0].name = "scene-0001".into();
        real.save(&Tables::dir(dir.path(), NUSCENES_VERSION)).unwrap();
        let err = write_split(&cfg(dir.path(), Domain::NuScenes, "val", 1), &mut |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains("scene-0001") && err.contains("scene.json"), "{err}");
    }
}
