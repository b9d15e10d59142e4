//! How wrong the labels of PolarMix's pasted points are under symmetric noise.
//!
//! PolarMix rotate-pastes the partner's "instance" points, chosen by the label the run trains on.
//! Under symmetric noise a background point takes an instance label with probability η · 6/9
//! (6 of the 9 other classes are the paper variant's instance classes), so at high noise many
//! pasted points are background that carries a wrong instance label. This prints, per noise ratio
//! and PolarMix variant, over pairs of synthetic-KITTI train scans (scan i with scan i + 1): the
//! share of the strong view's labelled points that are pasted, the share of the pasted points
//! whose training label is wrong (differs from the clean label), the wrong share of the whole
//! strong view against the weak view (the scan alone), and the same at 0.2 m voxels (a voxel
//! keeps a label only where its points agree), beside the closed form for the pasted points.
//!
//! `cargo run --release --example polarmix_noise -p lidar -- [SCANS]` (default 32).

use lidar::augment::{Origin, Source};
use lidar::noise::{NoiseConfig, noisy_labels};
use lidar::polarmix::{PolarMixVariant, polarmix_pasting};
use lidar::rng::SplitMix64;
use lidar::source::SYNTHETIC_DATA_SEED;
use lidar::synth::{Domain, SynthSplit};
use lidar::voxel::{Volume, VoxelConfig, voxelize};
use lidar::{DataError, IGNORE};

/// Wrong-label counts over some labelled points (or voxels).
#[derive(Default, Clone, Copy)]
struct Share {
    labelled: u64,
    wrong: u64,
}

impl Share {
    fn add(&mut self, clean: u8, noisy: u8) {
        if clean != IGNORE && noisy != IGNORE {
            self.labelled += 1;
            self.wrong += u64::from(clean != noisy);
        }
    }

    fn pct(self) -> f64 {
        100.0 * self.wrong as f64 / self.labelled.max(1) as f64
    }
}

/// Counts over all pairs for one (noise, variant) cell.
#[derive(Default)]
struct Tally {
    strong_points: Share,
    pasted: Share,
    weak_points: Share,
    strong_voxels: Share,
    weak_voxels: Share,
}

fn main() -> Result<(), DataError> {
    let scans: u32 = match std::env::args().nth(1) {
        Some(s) => s.parse().map_err(|_| DataError::invalid("SCANS", format!("{s:?}")))?,
        None => 32,
    };
    let split = SynthSplit::new(Domain::Kitti, "train", scans, SYNTHETIC_DATA_SEED)?;
    let voxels = VoxelConfig::new(VoxelConfig::PAPER_VOXEL_SIZE, Volume::SEMANTIC_KITTI)?;
    let ratios = [0.1f64, 0.2, 0.5];
    let variants = [PolarMixVariant::Paper, PolarMixVariant::Released, PolarMixVariant::CleanPaste];
    let mut tallies: Vec<Tally> =
        (0..ratios.len() * variants.len()).map(|_| Tally::default()).collect();
    let generated: Vec<_> =
        (0..scans as usize).map(|i| split.generate(i).map(|g| g.scan)).collect::<Result<_, _>>()?;
    // The clean instance and background shares of the labelled points, for the closed form.
    let (mut instance, mut background) = (0u64, 0u64);
    for scan in &generated {
        for &l in &scan.labels {
            instance += u64::from(PolarMixVariant::Paper.is_instance(l));
            background += u64::from(l != IGNORE && !PolarMixVariant::Paper.is_instance(l));
        }
    }
    for (ri, &ratio) in ratios.iter().enumerate() {
        let noise = NoiseConfig::symmetric(ratio, 0);
        let noisy: Vec<Vec<u8>> =
            generated.iter().map(|s| noisy_labels(&noise, s.id.key(), &s.labels)).collect();
        for a in 0..generated.len() {
            let b = (a + 1) % generated.len();
            let (scan, partner) = (&generated[a], &generated[b]);
            let weak = voxelize(&scan.points, &noisy[a], &voxels)?;
            let weak_clean = voxelize(&scan.points, &scan.labels, &voxels)?;
            for (vi, &variant) in variants.iter().enumerate() {
                let t = &mut tallies[ri * variants.len() + vi];
                for (&c, &n) in scan.labels.iter().zip(&noisy[a]) {
                    t.weak_points.add(c, n);
                }
                for (&c, &n) in weak_clean.labels.iter().zip(&weak.labels) {
                    t.weak_voxels.add(c, n);
                }
                let paste_by =
                    if variant.pastes_by_clean_label() { &partner.labels } else { &noisy[b] };
                let (view, _) = polarmix_pasting(
                    &scan.points,
                    &noisy[a],
                    &partner.points,
                    &noisy[b],
                    paste_by,
                    variant,
                    &mut SplitMix64::new(a as u64),
                )?;
                let clean_of = |o: &Origin| match o.source {
                    Source::Own => scan.labels[o.index as usize],
                    Source::Partner | Source::Pasted(_) => partner.labels[o.index as usize],
                };
                let clean: Vec<u8> = view.origin.iter().map(clean_of).collect();
                for ((o, &c), &n) in view.origin.iter().zip(&clean).zip(&view.labels) {
                    t.strong_points.add(c, n);
                    if matches!(o.source, Source::Pasted(_)) {
                        t.pasted.add(c, n);
                    }
                }
                let strong = voxelize(&view.points, &view.labels, &voxels)?;
                let strong_clean = voxelize(&view.points, &clean, &voxels)?;
                for (&c, &n) in strong_clean.labels.iter().zip(&strong.labels) {
                    t.strong_voxels.add(c, n);
                }
            }
        }
    }
    let (i, b) = (instance as f64, background as f64);
    println!(
        "synthetic-kitti train, {scans} scans paired with the next; labelled points {:.1} % \
         instance (classes 1..=6), {:.1} % background",
        100.0 * i / (i + b),
        100.0 * b / (i + b)
    );
    println!(
        "| noise | variant | pasted of the strong view's labelled points | wrong of the pasted | \
         closed form (paper) | wrong, strong view | wrong, weak view | wrong voxels, strong | \
         wrong voxels, weak |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (ri, &eta) in ratios.iter().enumerate() {
        // Pasted by the noisy label: background turned instance (η·6/9) and instances kept as an
        // instance class (1 − η, or η·5/9 flipped to another instance class).
        let wrong = b * eta * 6.0 / 9.0 + i * eta * 5.0 / 9.0;
        let closed = 100.0 * wrong / (wrong + i * (1.0 - eta));
        for (vi, variant) in variants.iter().enumerate() {
            let t = &tallies[ri * variants.len() + vi];
            let pasted_share =
                100.0 * t.pasted.labelled as f64 / t.strong_points.labelled.max(1) as f64;
            let form = if *variant == PolarMixVariant::Paper {
                format!("{closed:.1} %")
            } else {
                "–".to_owned()
            };
            println!(
                "| {:.0} % | {variant:?} | {pasted_share:.1} % | {:.1} % | {form} | {:.1} % | \
                 {:.1} % | {:.1} % | {:.1} % |",
                100.0 * eta,
                t.pasted.pct(),
                t.strong_points.pct(),
                t.weak_points.pct(),
                t.strong_voxels.pct(),
                t.weak_voxels.pct(),
            );
        }
    }
    Ok(())
}
