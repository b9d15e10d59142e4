//! Which classes L_wce's class weights pull off their true label under symmetric noise, whatever
//! the network: for each noise rate, the true classes whose weighted noisy-label optimum
//! (`ClassWeightTable::noisy_optimum_flips`) is another class, and the share of the source's
//! labelled voxels they hold. Printed for the released DGLSS table of SemanticKITTI (the `clean`
//! weights of a real KITTI source) and for the `clean` and `noisy` weights the trainer computes
//! on synthetic-KITTI (first SCANS training scans at VOXEL metres, default 8 and 0.4).
//!
//! `cargo run --release --example noisy_optimum -p trainer -- [SCANS] [VOXEL]`

use lidar::noise::{NoiseConfig, noisy_labels};
use lidar::source::SYNTHETIC_DATA_SEED;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::{Volume, VoxelConfig, voxelize};
use lidar::{CLASS_NAMES, DataError};
use protocol::run::RealDataset;
use trainer::loss::wce::{ClassCounts, ClassWeightTable};

const RATES: [f64; 6] = [0.0, 0.02, 0.05, 0.1, 0.2, 0.5];

fn main() -> Result<(), DataError> {
    let mut args = std::env::args().skip(1);
    let scans: u32 = args.next().map_or(Ok(8), |s| s.parse()).map_err(|_| bad("SCANS"))?;
    let voxel: f32 = args.next().map_or(Ok(0.4), |s| s.parse()).map_err(|_| bad("VOXEL"))?;
    let split = SynthSplit::new(Domain::Kitti, "train", scans, SYNTHETIC_DATA_SEED)?;
    let cfg = VoxelConfig::new(voxel, Volume::SEMANTIC_KITTI)?;
    let mut clean = ClassCounts::default();
    let mut noisy: Vec<ClassCounts> = RATES.iter().map(|_| ClassCounts::default()).collect();
    for index in 0..scans as usize {
        let scan = split.generate(index)?.scan;
        clean.add(&voxelize(&scan.points, &scan.labels, &cfg)?.labels);
        for (counts, &eta) in noisy.iter_mut().zip(&RATES) {
            let labels = noisy_labels(&NoiseConfig::symmetric(eta, 0), scan.id.key(), &scan.labels);
            counts.add(&voxelize(&scan.points, &labels, &cfg)?.labels);
        }
    }
    let total: u64 = clean.0.iter().sum();
    let share = |flips: &[(usize, usize)]| -> f64 {
        let n: u64 = flips.iter().map(|&(c, _)| clean.0[c]).sum();
        100.0 * n as f64 / total.max(1) as f64
    };
    let released = ClassWeightTable::dglss(RealDataset::SemanticKitti);
    let synthetic = ClassWeightTable::from_counts(clean.clone(), "clean");
    println!(
        "Classes whose weighted noisy-label optimum is another class (synthetic-KITTI train, \
         {scans} scans, {voxel} m voxels; voxel shares of its clean labels)\n"
    );
    println!(
        "| noise | released KITTI table (`clean`, real source) | synthetic `clean` | synthetic `noisy` |"
    );
    println!("|---|---|---|---|");
    for (eta, noisy_counts) in RATES.iter().zip(&noisy) {
        let noisy_table = ClassWeightTable::from_counts(noisy_counts.clone(), "noisy");
        let cells: Vec<String> = [&released, &synthetic, &noisy_table]
            .iter()
            .map(|t| {
                let flips = t.noisy_optimum_flips(*eta);
                if flips.is_empty() {
                    return "none".to_string();
                }
                let names: Vec<String> = flips
                    .iter()
                    .map(|&(c, to)| format!("{} → {}", CLASS_NAMES[c], CLASS_NAMES[to]))
                    .collect();
                format!("{} ({:.0} % of voxels)", names.join(", "), share(&flips))
            })
            .collect();
        println!("| {:.0} % | {} |", 100.0 * eta, cells.join(" | "));
    }
    println!("\nWeights (mean 1):\n");
    println!("| class | released KITTI | synthetic clean | synthetic noisy, 50 % |");
    println!("|---|---|---|---|");
    let half = ClassWeightTable::from_counts(noisy[RATES.len() - 1].clone(), "noisy");
    for (c, name) in CLASS_NAMES.iter().enumerate() {
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} |",
            released.weights[c], synthetic.weights[c], half.weights[c]
        );
    }
    Ok(())
}

fn bad(what: &str) -> DataError {
    DataError::invalid(what, "expected a number")
}
