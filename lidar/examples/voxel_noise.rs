//! How much of the per-point label noise reaches the training voxels.
//!
//! Noise is drawn per point (`shared/spec/method.md`), but a voxel whose points disagree gets the
//! ignore label, so a voxel keeps a label only where its noisy points agree. This prints, per
//! voxel size and noise ratio, over the first scans of synthetic-KITTI train: voxels per scan, the
//! share of voxels that keep a label (clean and noisy), and the share of the kept noisy labels
//! that are wrong (differ from the voxel's clean label, or the clean voxel was mixed): the noise
//! the network actually trains on.
//!
//! `cargo run --release --example voxel_noise -p lidar -- [SCANS]` (default 16).

use lidar::noise::{NoiseConfig, noisy_labels};
use lidar::source::SYNTHETIC_DATA_SEED;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::{Volume, VoxelConfig, voxelize};
use lidar::{DataError, IGNORE};

/// Counts over all scans for one (voxel size, noise) cell.
#[derive(Default)]
struct Tally {
    voxels: u64,
    clean_labelled: u64,
    noisy_labelled: u64,
    noisy_wrong: u64,
    single_point: u64,
}

fn main() -> Result<(), DataError> {
    let scans: u32 = match std::env::args().nth(1) {
        Some(s) => s.parse().map_err(|_| DataError::invalid("SCANS", format!("{s:?}")))?,
        None => 16,
    };
    let split = SynthSplit::new(Domain::Kitti, "train", scans, SYNTHETIC_DATA_SEED)?;
    let sizes = [0.1f32, 0.2, 0.3, 0.4, 0.6];
    let ratios = [0.1f64, 0.2, 0.5];
    let mut tallies: Vec<Tally> =
        (0..sizes.len() * ratios.len()).map(|_| Tally::default()).collect();
    let mut points = 0u64;
    for index in 0..scans as usize {
        let scan = split.generate(index)?.scan;
        points += scan.len() as u64;
        for (si, &size) in sizes.iter().enumerate() {
            let cfg = VoxelConfig::new(size, Volume::SEMANTIC_KITTI)?;
            let clean = voxelize(&scan.points, &scan.labels, &cfg)?;
            for (ri, &ratio) in ratios.iter().enumerate() {
                let noisy_cfg = NoiseConfig::symmetric(ratio, 0);
                let labels = noisy_labels(&noisy_cfg, scan.id.key(), &scan.labels);
                let noisy = voxelize(&scan.points, &labels, &cfg)?;
                let t = &mut tallies[si * ratios.len() + ri];
                t.voxels += clean.len() as u64;
                for v in 0..clean.len() {
                    let (c, n) = (clean.labels[v], noisy.labels[v]);
                    t.clean_labelled += u64::from(c != IGNORE);
                    t.single_point += u64::from(clean.counts[v] == 1);
                    if n != IGNORE {
                        t.noisy_labelled += 1;
                        t.noisy_wrong += u64::from(n != c);
                    }
                }
            }
        }
    }
    println!("synthetic-kitti train, {scans} scans, {} points per scan", points / u64::from(scans));
    println!(
        "| voxel (m) | noise | voxels/scan | 1-point voxels | labelled, clean | labelled, noisy | wrong of the noisy labelled |"
    );
    println!("|---|---|---|---|---|---|---|");
    let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
    for (si, size) in sizes.iter().enumerate() {
        for (ri, ratio) in ratios.iter().enumerate() {
            let t = &tallies[si * ratios.len() + ri];
            println!(
                "| {size} | {:.0} % | {} | {:.1} % | {:.1} % | {:.1} % | {:.1} % |",
                100.0 * ratio,
                t.voxels / u64::from(scans),
                pct(t.single_point, t.voxels),
                pct(t.clean_labelled, t.voxels),
                pct(t.noisy_labelled, t.voxels),
                pct(t.noisy_wrong, t.noisy_labelled),
            );
        }
    }
    Ok(())
}
