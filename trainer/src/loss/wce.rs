//! Class-weighted cross-entropy, DGLSS's L_wce: weights ∝ 1 / (f_c + 1e-3) with f_c the voxel
//! label frequency of class c in the training set, the ignore label excluded.
//!
//! The loss is the weighted mean `Σ_i w_{y_i} · (−log p_{i,y_i}) / Σ_i w_{y_i}` over voxels whose
//! label is not ignore (PyTorch's `CrossEntropyLoss(weight=w, ignore_index=…)` with mean
//! reduction), so only the ratios of the weights matter.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::host::column;
use lidar::NUM_CLASSES;
use protocol::run::RealDataset;

/// Added to every frequency so that an absent class gets a large, finite weight.
pub const FREQUENCY_FLOOR: f64 = 1e-3;

/// Voxel counts per class (index c − 1 for class c) of a training set.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ClassCounts(pub [u64; NUM_CLASSES]);

impl ClassCounts {
    /// Adds one label per voxel; ignore labels and labels above the class range are skipped.
    pub fn add(&mut self, labels: &[u8]) {
        for c in labels.iter().filter_map(|&l| column(l)) {
            self.0[c] += 1;
        }
    }

    /// The DGLSS weights `1 / (f_c + 1e-3)`, normalised to mean 1 (only ratios matter).
    pub fn weights(&self) -> [f64; NUM_CLASSES] {
        let total: u64 = self.0.iter().sum();
        let mut w = [0.0; NUM_CLASSES];
        for (wc, &n) in w.iter_mut().zip(&self.0) {
            let f = if total == 0 { 0.0 } else { n as f64 / total as f64 };
            *wc = 1.0 / (f + FREQUENCY_FLOOR);
        }
        let mean = w.iter().sum::<f64>() / NUM_CLASSES as f64;
        w.map(|x| x / mean)
    }
}

/// The released DGLSS code's fixed weights of common classes 1..10 (its
/// `configs/label_mapping/common_map.yaml`, `kitti_weight` and the others), which it computed once
/// as `1 / (f_c + 1e-3)` from each dataset's clean point labels, background included in the
/// total (`utils/get_weights.py`). Its L_wce takes them as they are.
const DGLSS_KITTI: [f64; NUM_CLASSES] = [
    2.2931662281655925,
    85.7562778359303,
    71.51100522132707,
    31.59617735460997,
    35.62452085475386,
    74.76170038949417,
    0.4661708207360145,
    0.6900216757435922,
    1.2635480773821253,
    0.36516336596524734,
];
const DGLSS_NUSCENES: [f64; NUM_CLASSES] = [
    2.9640279496107373,
    89.0369152983204,
    73.81784075038686,
    6.849528809785587,
    9.223742276207105,
    33.97259739083017,
    0.3729372141612331,
    1.6682932547869675,
    1.6942486842803217,
    0.9612036267255913,
];
const DGLSS_POSS: [f64; NUM_CLASSES] = [
    1.0341863222858436,
    1.6761647845672236,
    100.0,
    100.0,
    100.0,
    4.93803034131137,
    0.5097348220028559,
    100.0,
    0.2714487709802895,
    100.0,
];

/// L_wce's class weights (mean 1: only their ratios matter) and where they came from; a run
/// computes its table once and its checkpoints record it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClassWeightTable {
    /// Where the weights came from, in words.
    pub origin: String,
    /// The voxel label counts they were computed from, when computed from labels.
    pub counts: Option<ClassCounts>,
    /// Weight of class `c` at index `c − 1`.
    pub weights: [f64; NUM_CLASSES],
}

impl ClassWeightTable {
    /// The DGLSS weights `1 / (f_c + 1e-3)` of `counts`.
    pub fn from_counts(counts: ClassCounts, origin: impl Into<String>) -> Self {
        ClassWeightTable { origin: origin.into(), weights: counts.weights(), counts: Some(counts) }
    }

    /// The released DGLSS code's fixed table of a real dataset's clean labels.
    pub fn dglss(dataset: RealDataset) -> Self {
        let raw = match dataset {
            RealDataset::SemanticKitti => DGLSS_KITTI,
            RealDataset::NuScenes => DGLSS_NUSCENES,
            RealDataset::SemanticPoss => DGLSS_POSS,
        };
        let mean = raw.iter().sum::<f64>() / NUM_CLASSES as f64;
        ClassWeightTable {
            origin: format!("the DGLSS table of {}'s clean labels", dataset.name()),
            counts: None,
            weights: raw.map(|w| w / mean),
        }
    }
}

impl ClassWeightTable {
    /// Under symmetric noise at rate `eta` (a label flips to one of the other nine classes,
    /// uniformly), the prediction that minimises L_wce's expected value for a voxel of each true
    /// class: the expected loss `Σ_y w_y · P(y | c) · (−log p_y)` is least at `p_y ∝ w_y · P(y | c)`,
    /// so its top class is `argmax_y w_y · P(y | c)` with `P(c | c) = 1 − η`, `P(y | c) = η / 9`.
    /// Returns the pairs (true column, optimal column) where they differ: the classes a network
    /// that fits the noisy labels under these weights is pulled off, whatever its capacity.
    #[must_use]
    pub fn noisy_optimum_flips(&self, eta: f64) -> Vec<(usize, usize)> {
        let off = eta / (NUM_CLASSES - 1) as f64;
        (0..NUM_CLASSES)
            .filter_map(|c| {
                let score = |y: usize| self.weights[y] * if y == c { 1.0 - eta } else { off };
                // The highest score; a tie keeps the true class (the fold starts from it).
                let best = (0..NUM_CLASSES).fold(c, |b, y| if score(y) > score(b) { y } else { b });
                (best != c).then_some((c, best))
            })
            .collect()
    }
}

/// Per-voxel targets and per-voxel weights for [`weighted_cross_entropy`]: the target column
/// (`label − 1`, 0 for ignored voxels) and the class weight (0 for ignored voxels).
pub fn targets_and_weights(
    labels: &[u8],
    class_weights: &[f64; NUM_CLASSES],
    device: &Device,
) -> (Tensor<1, Int>, Tensor<1>) {
    let n = labels.len();
    let mut cols = Vec::with_capacity(n);
    let mut w = Vec::with_capacity(n);
    for &l in labels {
        match column(l) {
            Some(c) => {
                cols.push(c as i64);
                w.push(class_weights[c] as f32);
            }
            None => {
                cols.push(0);
                w.push(0.0);
            }
        }
    }
    (
        Tensor::from_data(TensorData::new(cols, [n]), device),
        Tensor::from_data(TensorData::new(w, [n]), device),
    )
}

/// L_wce over `logits` `[N, classes]` with per-voxel `labels` (common labels, ignore = 0).
/// Returns a `[1]` tensor; 0 when every voxel is ignored.
///
/// # Shapes
/// - `logits`: `[N, NUM_CLASSES]`
/// - output: `[1]`
pub fn weighted_cross_entropy(
    logits: Tensor<2>,
    labels: &[u8],
    class_weights: &[f64; NUM_CLASSES],
) -> Tensor<1> {
    let device = logits.device();
    let n = labels.len();
    let (cols, w) = targets_and_weights(labels, class_weights, &device);
    let nll = -log_softmax(logits, 1).gather(1, cols.reshape([n, 1])).reshape([n]);
    let total_weight = w.clone().sum();
    // An all-ignored batch contributes nothing (and no NaN): divide by max(Σw, tiny).
    (nll * w).sum() / total_weight.clamp_min(1e-12)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::loss::host::scalar as value;
    use lidar::IGNORE;

    #[test]
    fn weights_follow_inverse_frequency_and_only_ratios_matter() {
        let mut c = ClassCounts::default();
        // 3 voxels of class 1, 1 of class 2, ignore and out-of-range labels skipped.
        c.add(&[1, 1, 1, 2, 0, 11, 200]);
        assert_eq!(c.0[..3], [3, 1, 0]);
        let w = c.weights();
        let raw = [1.0 / (0.75 + 1e-3), 1.0 / (0.25 + 1e-3), 1.0 / 1e-3];
        assert!((w[0] / w[1] - raw[0] / raw[1]).abs() < 1e-12);
        assert!((w[2] / w[0] - raw[2] / raw[0]).abs() < 1e-9);
        assert!((w.iter().sum::<f64>() - NUM_CLASSES as f64).abs() < 1e-9);
    }

    #[test]
    fn symmetric_noise_pulls_common_classes_to_the_heaviest_weight_past_a_threshold() {
        // The released KITTI table, by hand (ratios; its mean-1 scaling cancels): bicycle
        // (column 1) weighs 85.76, drivable (6) 0.466, sidewalk (7) 0.690, terrain (8) 1.264,
        // vegetation (9) 0.365. At η = 0.05 a noisy bicycle scores 0.05/9 · 85.76 = 0.476: above
        // drivable's 0.95 · 0.466 = 0.443 and vegetation's 0.347, below sidewalk's 0.656.
        let t = ClassWeightTable::dglss(RealDataset::SemanticKitti);
        assert!(t.noisy_optimum_flips(0.0).is_empty() && t.noisy_optimum_flips(0.02).is_empty());
        assert_eq!(t.noisy_optimum_flips(0.05), [(6, 1), (9, 1)]);
        // η = 0.1: 0.953 beats sidewalk's 0.9 · 0.690 = 0.621 too, not terrain's 1.137.
        assert_eq!(t.noisy_optimum_flips(0.1), [(6, 1), (7, 1), (9, 1)]);
        // Equal weights never flip below η = 0.9 (1 − η > η / 9).
        let flat = ClassWeightTable { origin: String::new(), counts: None, weights: [1.0; 10] };
        assert!(
            flat.noisy_optimum_flips(0.5).is_empty() && flat.noisy_optimum_flips(0.89).is_empty()
        );
        assert_eq!(flat.noisy_optimum_flips(0.95).len(), NUM_CLASSES);
    }

    #[test]
    fn the_dglss_tables_keep_the_released_ratios() {
        let t = ClassWeightTable::dglss(RealDataset::SemanticKitti);
        assert!(t.counts.is_none() && t.origin.contains("semantickitti"), "{t:?}");
        assert!((t.weights.iter().sum::<f64>() - NUM_CLASSES as f64).abs() < 1e-9);
        // bicycle / car and vegetation / car as in the released table.
        assert!((t.weights[1] / t.weights[0] - 85.7562778359303 / 2.2931662281655925).abs() < 1e-9);
        assert!(
            (t.weights[9] / t.weights[0] - 0.36516336596524734 / 2.2931662281655925).abs() < 1e-12
        );
        // Bicycles weigh far more than the drivable surface where they are rare.
        for d in [RealDataset::SemanticKitti, RealDataset::NuScenes] {
            let w = ClassWeightTable::dglss(d).weights;
            assert!(w[1] > 10.0 * w[6], "{d:?}: {w:?}");
        }
        // SemanticPOSS lacks five common classes; the released table gives them 100.
        let w = ClassWeightTable::dglss(RealDataset::SemanticPoss).weights;
        assert_eq!([2, 3, 4, 7, 9].map(|c| w[c] == w[2]), [true; 5]);
        assert!(w[2] > 50.0 * w[6], "{w:?}");
        let c = ClassWeightTable::from_counts(ClassCounts([1, 0, 0, 0, 0, 0, 0, 0, 0, 3]), "x");
        assert_eq!(c.weights, ClassCounts([1, 0, 0, 0, 0, 0, 0, 0, 0, 3]).weights());
    }

    #[test]
    fn matches_a_hand_computed_weighted_mean() {
        let device = Device::flex();
        // Two classes shown, logits over 10 columns: voxel 0 class 1, voxel 1 class 3, voxel 2
        // ignored (its huge logit must not matter).
        let mut rows = vec![0.0f32; 30];
        rows[0] = 2.0; // voxel 0: column 0 high
        rows[10 + 2] = -1.0; // voxel 1: its true column low
        rows[20 + 5] = 50.0;
        let logits = Tensor::<2>::from_data(TensorData::new(rows, [3, 10]), &device);
        let mut w = [1.0; NUM_CLASSES];
        w[0] = 2.0;
        w[2] = 0.5;
        let got = value(weighted_cross_entropy(logits, &[1, 3, IGNORE], &w));
        let nll0 = -(2f64.exp() / (2f64.exp() + 9.0)).ln();
        let nll1 = -((-1f64).exp() / ((-1f64).exp() + 9.0)).ln();
        let want = (2.0 * nll0 + 0.5 * nll1) / 2.5;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn all_ignored_gives_zero_not_nan() {
        let device = Device::flex();
        let logits = Tensor::<2>::ones([2, 10], &device);
        let got = value(weighted_cross_entropy(logits, &[IGNORE, IGNORE], &[1.0; NUM_CLASSES]));
        assert_eq!(got, 0.0);
    }

    #[test]
    fn gradient_flows_only_from_labelled_voxels() {
        let device = Device::flex().autodiff();
        let logits = Tensor::<2>::zeros([2, 10], &device).require_grad();
        let loss = weighted_cross_entropy(logits.clone(), &[4, IGNORE], &[1.0; NUM_CLASSES]);
        let grads = loss.backward();
        let g = logits.grad(&grads).expect("grad").into_data().try_to_vec::<f32>().expect("f32");
        // Uniform softmax: dL/dz = p − onehot = 0.1 − [c = 3] on the labelled row, 0 elsewhere.
        for (j, &v) in g[..10].iter().enumerate() {
            let want = if j == 3 { -0.9 } else { 0.1 };
            assert!((f64::from(v) - want).abs() < 1e-6, "col {j}: {v}");
        }
        assert!(g[10..].iter().all(|&v| v == 0.0));
    }
}
