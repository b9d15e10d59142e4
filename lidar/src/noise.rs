//! Training-label noise (`shared/spec/method.md`, "Label noise"): symmetric, asymmetric
//! (class-confusion table) and the released code's flipping of ignored points.
//!
//! Every noisy label is a pure function of (noise seed, scan key, point index, clean label),
//! computed with a counter-based hash, so any point's noisy label can be derived alone, on any
//! peer, in any order. Evaluation labels are never passed through here.

use super::error::DataError;
use super::labels::{IGNORE, NUM_CLASSES};
use super::rng::{below_from, hash3, unit_f64};
use super::scan::Scan;

/// Which corruption a flipped label undergoes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NoiseKind {
    /// The paper's noise: a flipped label becomes one of the other 9 classes, uniformly.
    Symmetric,
    /// Class-dependent flips toward similar classes, drawn from [`ASYMMETRIC_CONFUSION`].
    Asymmetric,
}

/// How to corrupt training labels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseConfig {
    /// Symmetric or asymmetric.
    pub kind: NoiseKind,
    /// Flip probability η in `[0, 1]`.
    pub rate: f64,
    /// The noise seed; with the scan key and point index it fixes every draw.
    pub seed: u64,
    /// Released-code behaviour: ignored points (label 0) are also flipped, with probability η,
    /// into a class drawn uniformly from 1..=10.
    pub noise_ignored: bool,
}

impl NoiseConfig {
    /// No noise at all: every label is returned unchanged.
    pub const CLEAN: NoiseConfig =
        NoiseConfig { kind: NoiseKind::Symmetric, rate: 0.0, seed: 0, noise_ignored: false };

    /// Symmetric noise at rate `rate` (the paper's default: labelled points only).
    pub fn symmetric(rate: f64, seed: u64) -> Self {
        NoiseConfig { kind: NoiseKind::Symmetric, rate, seed, noise_ignored: false }
    }

    /// Checks that the rate is a probability.
    pub fn validate(&self) -> Result<(), DataError> {
        if !(0.0..=1.0).contains(&self.rate) {
            return Err(DataError::invalid(
                "noise rate",
                format!("η = {} is not a probability in [0, 1]", self.rate),
            ));
        }
        Ok(())
    }
}

/// Asymmetric confusion table, in percent: row `c - 1` gives, for a flipped label of true class
/// `c`, the probability of each target class `1..=10` (column `t - 1`).
///
/// Each row spreads its mass over classes a human annotator (or a label-propagation tool) plausibly
/// confuses with `c`: car→truck / other-vehicle, truck→other-vehicle / car,
/// other-vehicle→truck / car, bicycle↔motorcycle, pedestrian→bicycle (riders) / vegetation
/// (trunks), drivable-surface↔sidewalk (curbs), sidewalk→drivable-surface / terrain,
/// terrain↔vegetation. The diagonal is zero (a flip always changes the class) and every row sums to
/// 100; the tests check both.
pub const ASYMMETRIC_CONFUSION: [[u8; NUM_CLASSES]; NUM_CLASSES] = [
    //  car bic mot trk oth ped drv sid ter veg
    [0, 0, 0, 60, 40, 0, 0, 0, 0, 0], // car
    [0, 0, 80, 0, 0, 20, 0, 0, 0, 0], // bicycle
    [0, 80, 0, 0, 0, 20, 0, 0, 0, 0], // motorcycle
    [30, 0, 0, 0, 70, 0, 0, 0, 0, 0], // truck
    [30, 0, 0, 70, 0, 0, 0, 0, 0, 0], // other-vehicle
    [0, 60, 0, 0, 0, 0, 0, 0, 0, 40], // pedestrian
    [0, 0, 0, 0, 0, 0, 0, 70, 30, 0], // drivable-surface
    [0, 0, 0, 0, 0, 0, 70, 0, 30, 0], // sidewalk
    [0, 0, 0, 0, 0, 0, 0, 20, 0, 80], // terrain
    [0, 0, 0, 0, 0, 0, 0, 0, 100, 0], // vegetation
];

/// Hash streams: the flip decision and the target draw of a point are independent words.
const STREAM_FLIP: u64 = 0x6e6f_6973_655f_666c; // "noise_fl"
const STREAM_TARGET: u64 = 0x6e6f_6973_655f_7467; // "noise_tg"

/// The word of one (seed, scan, point, stream) draw.
#[inline]
fn draw(seed: u64, scan_key: u64, index: u64, stream: u64) -> u64 {
    hash3(seed ^ stream, scan_key, index)
}

/// The noisy label of point `index` of scan `scan_key` whose clean label is `label`.
///
/// Labels above 10 are returned unchanged (they are not common labels; readers never produce them).
#[inline]
pub fn noisy_label(cfg: &NoiseConfig, scan_key: u64, index: u64, label: u8) -> u8 {
    let is_class = (1..=NUM_CLASSES as u8).contains(&label);
    let eligible = is_class || (label == IGNORE && cfg.noise_ignored);
    if !eligible || cfg.rate <= 0.0 {
        return label;
    }
    if unit_f64(draw(cfg.seed, scan_key, index, STREAM_FLIP)) >= cfg.rate {
        return label;
    }
    let word = draw(cfg.seed, scan_key, index, STREAM_TARGET);
    if label == IGNORE {
        return 1 + below_from(word, NUM_CLASSES as u64) as u8;
    }
    match cfg.kind {
        NoiseKind::Symmetric => {
            // Uniform over the other 9: draw 0..9 and skip over the true class.
            let t = 1 + below_from(word, NUM_CLASSES as u64 - 1) as u8;
            if t >= label { t + 1 } else { t }
        }
        NoiseKind::Asymmetric => asymmetric_target(label, word),
    }
}

/// Draws the target of a flipped label `label` (1..=10) from its confusion row.
fn asymmetric_target(label: u8, word: u64) -> u8 {
    let row = &ASYMMETRIC_CONFUSION[usize::from(label - 1)];
    let mut pick = below_from(word, 100) as u32;
    for (t, &w) in row.iter().enumerate() {
        if pick < u32::from(w) {
            return t as u8 + 1;
        }
        pick -= u32::from(w);
    }
    // Rows sum to 100 (tested), so the loop always returns; the fallback keeps the label valid.
    label
}

/// The noisy labels of a whole label vector of scan `scan_key`.
pub fn noisy_labels(cfg: &NoiseConfig, scan_key: u64, labels: &[u8]) -> Vec<u8> {
    labels.iter().enumerate().map(|(i, &l)| noisy_label(cfg, scan_key, i as u64, l)).collect()
}

/// Replaces the labels of `scan` by their noisy version (keyed on [`super::ScanId::key`]).
pub fn apply_noise(cfg: &NoiseConfig, scan: &mut Scan) -> Result<(), DataError> {
    cfg.validate()?;
    let key = scan.id.key();
    for (i, l) in scan.labels.iter_mut().enumerate() {
        *l = noisy_label(cfg, key, i as u64, *l);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Dataset, ScanId};

    const N: u64 = 1_000_000;

    /// Critical value of chi-square at p = 0.001 with 8 degrees of freedom.
    const CHI2_8DOF_P001: f64 = 26.124;

    /// Labels 1..=10 cycling over `N` points.
    fn cycling(n: u64) -> impl Iterator<Item = (u64, u8)> {
        (0..n).map(|i| (i, (i % 10) as u8 + 1))
    }

    #[test]
    fn flip_rate_matches_eta_within_0_3_points() {
        for &eta in &[0.02, 0.05, 0.10, 0.20, 0.50] {
            for kind in [NoiseKind::Symmetric, NoiseKind::Asymmetric] {
                let cfg = NoiseConfig { kind, rate: eta, seed: 11, noise_ignored: false };
                let flips = cycling(N).filter(|&(i, l)| noisy_label(&cfg, 42, i, l) != l).count();
                let rate = flips as f64 / N as f64;
                assert!((rate - eta).abs() < 0.003, "{kind:?} η={eta}: flip rate {rate}");
            }
        }
    }

    #[test]
    fn true_class_is_never_drawn_and_targets_are_classes() {
        for kind in [NoiseKind::Symmetric, NoiseKind::Asymmetric] {
            let cfg = NoiseConfig { kind, rate: 1.0, seed: 5, noise_ignored: false };
            for (i, l) in cycling(200_000) {
                let t = noisy_label(&cfg, 9, i, l);
                assert_ne!(t, l, "{kind:?}: point {i} kept its class at η=1");
                assert!((1..=10).contains(&t), "{kind:?}: target {t} is not a class");
            }
        }
    }

    /// Chi-square statistic of the flip targets of each true class against a uniform distribution
    /// over the other 9 classes; `sample(index, label)` is the noisy label at η = 1.
    fn chi2_per_class(sample: impl Fn(u64, u8) -> u8) -> [f64; 10] {
        let mut counts = [[0u64; 11]; 11];
        for (i, l) in cycling(N) {
            counts[usize::from(l)][usize::from(sample(i, l))] += 1;
        }
        let mut out = [0.0; 10];
        for c in 1..=10usize {
            let total: u64 = (1..=10).filter(|&t| t != c).map(|t| counts[c][t]).sum();
            let expected = total as f64 / 9.0;
            out[c - 1] = (1..=10)
                .filter(|&t| t != c)
                .map(|t| (counts[c][t] as f64 - expected).powi(2) / expected)
                .sum();
        }
        out
    }

    #[test]
    fn symmetric_targets_pass_chi_square_uniformity() {
        let cfg = NoiseConfig::symmetric(1.0, 2024);
        let chi2 = chi2_per_class(|i, l| noisy_label(&cfg, 7, i, l));
        for (c, x) in chi2.iter().enumerate() {
            assert!(*x < CHI2_8DOF_P001, "class {}: chi2 {x} ≥ {CHI2_8DOF_P001}", c + 1);
        }
    }

    #[test]
    fn chi_square_catches_a_biased_sampler() {
        // A classic bug: draw uniformly from all 10 and, on hitting the true class, take the next
        // one. Class c+1 then gets twice the share of the others.
        let biased = |i: u64, l: u8| {
            let t = 1 + below_from(hash3(3, 7, i), 10) as u8;
            if t == l { l % 10 + 1 } else { t }
        };
        let chi2 = chi2_per_class(biased);
        for (c, x) in chi2.iter().enumerate() {
            assert!(*x > CHI2_8DOF_P001, "class {}: biased sampler passed, chi2 {x}", c + 1);
        }
    }

    #[test]
    fn asymmetric_targets_follow_the_table() {
        for row in &ASYMMETRIC_CONFUSION {
            assert_eq!(row.iter().map(|&w| u32::from(w)).sum::<u32>(), 100);
        }
        for (c, row) in ASYMMETRIC_CONFUSION.iter().enumerate() {
            assert_eq!(row[c], 0, "class {} confused with itself", c + 1);
        }
        let cfg =
            NoiseConfig { kind: NoiseKind::Asymmetric, rate: 1.0, seed: 1, noise_ignored: false };
        let mut counts = [[0u64; 11]; 11];
        for (i, l) in cycling(N) {
            counts[usize::from(l)][usize::from(noisy_label(&cfg, 3, i, l))] += 1;
        }
        for c in 1..=10usize {
            let row = &ASYMMETRIC_CONFUSION[c - 1];
            let total: u64 = counts[c].iter().sum();
            let mut chi2 = 0.0;
            let mut cells = 0;
            for t in 1..=10usize {
                let p = f64::from(row[t - 1]) / 100.0;
                if p == 0.0 {
                    assert_eq!(counts[c][t], 0, "class {c} flipped to {t}, not in its row");
                } else {
                    let e = p * total as f64;
                    chi2 += (counts[c][t] as f64 - e).powi(2) / e;
                    cells += 1;
                }
            }
            // Rows have at most 2 targets, so at most 1 degree of freedom: critical 10.828.
            if cells > 1 {
                assert!(chi2 < 10.828, "class {c}: chi2 {chi2} against its row");
            }
        }
    }

    #[test]
    fn ignored_points_flip_only_when_asked() {
        let mut cfg = NoiseConfig::symmetric(0.3, 8);
        assert!((0..100_000).all(|i| noisy_label(&cfg, 1, i, IGNORE) == IGNORE));
        cfg.noise_ignored = true;
        let mut counts = [0u64; 11];
        let n = 500_000;
        for i in 0..n {
            counts[usize::from(noisy_label(&cfg, 1, i, IGNORE))] += 1;
        }
        let rate = 1.0 - counts[0] as f64 / n as f64;
        assert!((rate - 0.3).abs() < 0.003, "ignored flip rate {rate}");
        let flipped = (n - counts[0]) as f64;
        let chi2: f64 =
            (1..=10).map(|t| (counts[t] as f64 - flipped / 10.0).powi(2) / (flipped / 10.0)).sum();
        // 9 degrees of freedom at p = 0.001.
        assert!(chi2 < 27.877, "ignored targets not uniform over 1..=10: chi2 {chi2}");
    }

    #[test]
    fn same_inputs_same_outputs_and_keys_matter() {
        let cfg = NoiseConfig::symmetric(0.5, 77);
        let labels: Vec<u8> = cycling(10_000).map(|(_, l)| l).collect();
        let a = noisy_labels(&cfg, 123, &labels);
        assert_eq!(a, noisy_labels(&cfg, 123, &labels));
        // One point alone gives the same answer as the whole vector.
        assert_eq!(noisy_label(&cfg, 123, 4321, labels[4321]), a[4321]);
        assert_ne!(a, noisy_labels(&cfg, 124, &labels), "scan key ignored");
        let other_seed = NoiseConfig { seed: 78, ..cfg };
        assert_ne!(a, noisy_labels(&other_seed, 123, &labels), "seed ignored");
    }

    #[test]
    fn zero_rate_leaves_labels_untouched() {
        for kind in [NoiseKind::Symmetric, NoiseKind::Asymmetric] {
            let cfg = NoiseConfig { kind, rate: 0.0, seed: 3, noise_ignored: true };
            let labels: Vec<u8> = (0..50_000u32).map(|i| (i % 11) as u8).collect();
            assert_eq!(noisy_labels(&cfg, 5, &labels), labels);
        }
    }

    #[test]
    fn apply_noise_uses_the_scan_key_and_rejects_bad_rates() {
        let id = ScanId { dataset: Dataset::SemanticKitti, sequence: "00".into(), frame: 3 };
        let labels: Vec<u8> = (0..1000u32).map(|i| (i % 10) as u8 + 1).collect();
        let mut scan = Scan {
            id: id.clone(),
            points: vec![[0.0; 3]; 1000],
            remission: vec![0.0; 1000],
            labels: labels.clone(),
        };
        let cfg = NoiseConfig::symmetric(0.2, 1);
        apply_noise(&cfg, &mut scan).expect("valid rate");
        assert_eq!(scan.labels, noisy_labels(&cfg, id.key(), &labels));
        let bad = NoiseConfig::symmetric(1.5, 1);
        let err = apply_noise(&bad, &mut scan).expect_err("rate 1.5");
        assert!(err.to_string().contains("1.5"), "{err}");
    }
}
