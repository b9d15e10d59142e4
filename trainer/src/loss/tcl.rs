//! The TCL baseline adapted to voxels: a two-component Gaussian mixture over per-voxel
//! normalised losses separates clean from noisy labels, and a supervised-contrastive term with
//! pseudo-labels runs on a small subset of aligned voxels.
//!
//! - Per-voxel loss: the cross-entropy `−log p_{i,y_i}` of the strong branch toward the given
//!   label (detached), min-max normalised to [0, 1] over the batch's labelled voxels.
//! - [`Gmm`]: a 1-D two-component mixture fitted by EM in f64 on the host, initialised from the
//!   a 1-D 2-means from the extremes (deterministic), bounded iterations, variances floored by
//!   `reg_covar` (sklearn's `GaussianMixture` defaults, which DivideMix and TCL use). The clean
//!   probability of a voxel is its posterior under the lower-mean component. When every loss is
//!   equal there is nothing to separate and every voxel is clean (probability 1).
//! - Clean-weighted CE: `Σ_i w_i · CE_i / n`, mean over the `n` labelled voxels, so voxels judged
//!   noisy simply count less (the weights are constants).
//! - Pseudo-labels: the given label where `w_i > 0.5`, otherwise the strong prediction.
//! - Contrastive term: SupCon (Khosla et al.) over at most `contrastive_cap` aligned pairs
//!   (strong voxel, weak voxel of the same scan and coordinate), evenly spaced over the pair
//!   list (deterministic), both views as samples with the strong voxel's pseudo-label, on
//!   L2-normalised features; the two views of a voxel are always positives of each other. The
//!   cap bounds the cost the paper calls too high for all points.

use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

use super::error::LossError;
use super::host::{argmax, check_pairs, check_rows, column, index, l2_normalise, matrix};
use super::host::{probabilities, zero};
use lidar::NUM_CLASSES;

/// The EM knobs.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GmmConfig {
    /// EM iterations at most.
    pub max_iters: usize,
    /// Stop when the mean log-likelihood changes by less than this.
    pub tol: f64,
    /// Added to every variance (keeps a tight cluster from collapsing).
    pub reg_covar: f64,
}

impl Default for GmmConfig {
    fn default() -> Self {
        GmmConfig { max_iters: 100, tol: 1e-6, reg_covar: 5e-4 }
    }
}

/// A fitted two-component 1-D Gaussian mixture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gmm {
    /// Mixing weights.
    pub weights: [f64; 2],
    /// Component means.
    pub means: [f64; 2],
    /// Component variances.
    pub variances: [f64; 2],
    /// EM iterations run.
    pub iterations: usize,
}

impl Gmm {
    /// Fits the mixture to `xs` by EM. Errors on no data or non-finite values.
    pub fn fit(xs: &[f64], cfg: &GmmConfig) -> Result<Gmm, LossError> {
        if xs.is_empty() {
            return Err(LossError::shape("GMM data", "no values to fit"));
        }
        if let Some(i) = xs.iter().position(|x| !x.is_finite()) {
            return Err(LossError::shape("GMM data", format!("value {i} is {}", xs[i])));
        }
        if cfg.max_iters == 0 || cfg.reg_covar.is_nan() || cfg.reg_covar <= 0.0 {
            return Err(LossError::config(
                "GMM",
                format!(
                    "max_iters {} and reg_covar {}: need ≥ 1 and > 0",
                    cfg.max_iters, cfg.reg_covar
                ),
            ));
        }
        let mut g = Gmm::initial(xs, cfg.reg_covar);
        let n = xs.len() as f64;
        let mut previous = f64::NEG_INFINITY;
        let mut resp = vec![[0.0; 2]; xs.len()];
        for it in 1..=cfg.max_iters {
            let mut ll = 0.0;
            for (r, &x) in resp.iter_mut().zip(xs) {
                let (post, lse) = g.posterior_and_log_density(x);
                *r = post;
                ll += lse;
            }
            g.iterations = it;
            g.maximise(xs, &resp, cfg.reg_covar);
            if (ll / n - previous).abs() < cfg.tol {
                break;
            }
            previous = ll / n;
        }
        Ok(g)
    }

    /// 1-D 2-means from the extremes (sklearn also starts EM from k-means): means and
    /// fractions of the two clusters, their variances plus `reg`.
    fn initial(xs: &[f64], reg: f64) -> Gmm {
        let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut centres = [lo, hi];
        let mut split = vec![false; xs.len()];
        for _ in 0..100 {
            let mid = 0.5 * (centres[0] + centres[1]);
            let mut sums = [0.0f64; 2];
            let mut counts = [0usize; 2];
            for (s, &x) in split.iter_mut().zip(xs) {
                *s = x > mid;
                sums[usize::from(*s)] += x;
                counts[usize::from(*s)] += 1;
            }
            let next = [0, 1]
                .map(|k| if counts[k] == 0 { centres[k] } else { sums[k] / counts[k] as f64 });
            if next == centres {
                break;
            }
            centres = next;
        }
        let mut g = Gmm { weights: [0.5; 2], means: centres, variances: [reg; 2], iterations: 0 };
        let hard: Vec<[f64; 2]> =
            split.iter().map(|&s| if s { [0.0, 1.0] } else { [1.0, 0.0] }).collect();
        g.maximise(xs, &hard, reg);
        g
    }

    /// The M-step; a component with (almost) no responsibility keeps its mean and variance.
    fn maximise(&mut self, xs: &[f64], resp: &[[f64; 2]], reg: f64) {
        let n = xs.len() as f64;
        for k in 0..2 {
            let nk: f64 = resp.iter().map(|r| r[k]).sum();
            self.weights[k] = nk / n;
            if nk < 1e-10 * n {
                continue;
            }
            let mean = resp.iter().zip(xs).map(|(r, x)| r[k] * x).sum::<f64>() / nk;
            let var = resp.iter().zip(xs).map(|(r, x)| r[k] * (x - mean).powi(2)).sum::<f64>() / nk;
            self.means[k] = mean;
            self.variances[k] = var + reg;
        }
    }

    /// Posterior of each component at `x` and the log mixture density there.
    fn posterior_and_log_density(&self, x: f64) -> ([f64; 2], f64) {
        let log = |k: usize| {
            let v = self.variances[k];
            self.weights[k].ln()
                - 0.5 * ((2.0 * std::f64::consts::PI * v).ln() + (x - self.means[k]).powi(2) / v)
        };
        let (a, b) = (log(0), log(1));
        let m = a.max(b);
        let lse = m + ((a - m).exp() + (b - m).exp()).ln();
        ([(a - lse).exp(), (b - lse).exp()], lse)
    }

    /// Posterior probability of each component at `x`.
    pub fn posterior(&self, x: f64) -> [f64; 2] {
        self.posterior_and_log_density(x).0
    }

    /// The component with the lower mean: small losses, clean labels.
    pub fn clean_component(&self) -> usize {
        usize::from(self.means[1] < self.means[0])
    }

    /// The posterior probability that a voxel with normalised loss `x` is clean.
    pub fn clean_probability(&self, x: f64) -> f64 {
        self.posterior(x)[self.clean_component()]
    }
}

/// Min-max normalisation to [0, 1]; all zeros when every value is equal.
pub fn normalise_losses(losses: &[f64]) -> Vec<f64> {
    let lo = losses.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = losses.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = hi - lo;
    losses.iter().map(|l| if range > 0.0 { (l - lo) / range } else { 0.0 }).collect()
}

/// Clean probabilities of per-voxel losses: normalise, fit, posterior of the low component.
/// Equal losses (or a single voxel) give probability 1 for every voxel.
pub fn clean_probabilities(losses: &[f64], cfg: &GmmConfig) -> Result<Vec<f64>, LossError> {
    let x = normalise_losses(losses);
    if x.iter().all(|&v| v == 0.0) {
        return Ok(vec![1.0; x.len()]);
    }
    let g = Gmm::fit(&x, cfg)?;
    Ok(x.iter().map(|&v| g.clean_probability(v)).collect())
}

/// Evenly spaced indices `⌊j · len / cap⌋`, `j < cap`, of a list of `len` (all when it fits).
pub fn contrastive_subset(len: usize, cap: usize) -> Vec<usize> {
    if len <= cap {
        return (0..len).collect();
    }
    (0..cap).map(|j| j * len / cap).collect()
}

/// SupCon over L2-normalised samples `z` with class `labels`: for each anchor with a positive,
/// `−mean_{p ∈ P(a)} log(exp(z_a·z_p/τ) / Σ_{b≠a} exp(z_a·z_b/τ))`, averaged over those anchors;
/// 0 when no anchor has a positive.
///
/// # Shapes
/// - `z`: `[M, D]`, output `[1]`
pub fn supervised_contrastive(z: Tensor<2>, labels: &[usize], temperature: f64) -> Tensor<1> {
    let device = z.device();
    let m = labels.len();
    let mut positives = vec![0.0f32; m * m];
    let mut not_self = vec![1.0f32; m * m];
    let mut anchors = vec![0.0f32; m];
    let mut counted = 0usize;
    for a in 0..m {
        not_self[a * m + a] = 0.0;
        let n = (0..m).filter(|&b| b != a && labels[b] == labels[a]).count();
        if n > 0 {
            counted += 1;
            anchors[a] = 1.0;
            for b in (0..m).filter(|&b| b != a && labels[b] == labels[a]) {
                positives[a * m + b] = 1.0 / n as f32;
            }
        }
    }
    if counted == 0 {
        return zero(&device);
    }
    let sim = z.clone().matmul(z.transpose()) / temperature;
    // A per-row constant (detached) cancels in the log-ratio and keeps exp in range.
    let sim = sim.clone() - sim.detach().max_dim(1);
    let not_self = matrix(not_self, m, m, &device);
    let log_denominator = (sim.clone().exp() * not_self).sum_dim(1).log();
    let log_prob = sim - log_denominator;
    let per_anchor = (matrix(positives, m, m, &device) * log_prob).sum_dim(1);
    -(per_anchor * matrix(anchors, m, 1, &device)).sum() / counted as f64
}

/// The knobs of the TCL loss.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TclConfig {
    /// The mixture fit.
    pub gmm: GmmConfig,
    /// Aligned pairs in the contrastive term at most (512).
    pub contrastive_cap: usize,
    /// SupCon temperature (0.1).
    pub temperature: f64,
    /// Weight of the contrastive term (1).
    pub contrastive_weight: f64,
}

impl Default for TclConfig {
    fn default() -> Self {
        TclConfig {
            gmm: GmmConfig::default(),
            contrastive_cap: 512,
            temperature: 0.1,
            contrastive_weight: 1.0,
        }
    }
}

/// The TCL terms, each `[1]`, plus the mean clean probability for progress.
#[derive(Clone, Debug)]
pub struct TclTerms {
    /// Clean-weighted CE.
    pub ce: Tensor<1>,
    /// SupCon on the aligned subset.
    pub contrastive: Tensor<1>,
    /// `ce + contrastive_weight · contrastive`.
    pub total: Tensor<1>,
    /// Mean clean probability over labelled voxels (1 when there are none).
    pub clean_fraction: f64,
}

/// The TCL loss on the strong branch, with `pairs` = (strong row, weak row) aligned voxels.
///
/// # Shapes
/// - `logits`: `[N_s, 10]`; `strong_feats`: `[N_s, D]`; `weak_feats`: `[N_w, D]`
pub fn tcl_loss(
    logits: Tensor<2>,
    labels: &[u8],
    strong_feats: Tensor<2>,
    weak_feats: Tensor<2>,
    pairs: &[(u32, u32)],
    cfg: &TclConfig,
) -> Result<TclTerms, LossError> {
    let k = NUM_CLASSES;
    let n = labels.len();
    check_rows("TCL logits", &logits, n, Some(k))?;
    check_rows("TCL strong features", &strong_feats, n, None)?;
    check_rows(
        "TCL weak features",
        &weak_feats,
        weak_feats.dims()[0],
        Some(strong_feats.dims()[1]),
    )?;
    check_pairs("TCL pairs", pairs, n, weak_feats.dims()[0])?;
    let device = logits.device();
    let probs = probabilities(&logits, "TCL probabilities")?;
    let labelled: Vec<usize> = (0..n).filter(|&i| column(labels[i]).is_some()).collect();
    if labelled.is_empty() {
        let z = zero(&device);
        return Ok(TclTerms {
            ce: z.clone(),
            contrastive: z.clone(),
            total: z,
            clean_fraction: 1.0,
        });
    }
    let losses: Vec<f64> = labelled
        .iter()
        .map(|&i| {
            let y = column(labels[i]).expect("invariant: labelled voxels have a column");
            -f64::from(probs[i * k + y]).max(1e-12).ln()
        })
        .collect();
    let clean = clean_probabilities(&losses, &cfg.gmm)?;
    let mut weights = vec![0.0f32; n * k];
    let mut pseudo = vec![None; n];
    for (&i, &w) in labelled.iter().zip(&clean) {
        let y = column(labels[i]).expect("invariant: labelled voxels have a column");
        weights[i * k + y] = w as f32;
        pseudo[i] = Some(if w > 0.5 { y } else { argmax(&probs[i * k..(i + 1) * k]).0 });
    }
    let ce =
        -(matrix(weights, n, k, &device) * log_softmax(logits, 1)).sum() / labelled.len() as f64;

    let usable: Vec<(u32, u32)> =
        pairs.iter().copied().filter(|p| pseudo[p.0 as usize].is_some()).collect();
    let chosen: Vec<(u32, u32)> = contrastive_subset(usable.len(), cfg.contrastive_cap)
        .into_iter()
        .map(|j| usable[j])
        .collect();
    let contrastive = if chosen.is_empty() {
        zero(&device)
    } else {
        let (s, w): (Vec<u32>, Vec<u32>) = chosen.iter().copied().unzip();
        let z = Tensor::cat(
            vec![
                l2_normalise(strong_feats.select(0, index(&s, &device))),
                l2_normalise(weak_feats.select(0, index(&w, &device))),
            ],
            0,
        );
        let classes: Vec<usize> = s
            .iter()
            .chain(&s)
            .map(|&r| pseudo[r as usize].expect("invariant: usable pairs are labelled"))
            .collect();
        supervised_contrastive(z, &classes, cfg.temperature)
    };
    let total = ce.clone() + contrastive.clone() * cfg.contrastive_weight;
    let clean_fraction = clean.iter().sum::<f64>() / clean.len() as f64;
    Ok(TclTerms { ce, contrastive, total, clean_fraction })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};
    use lidar::IGNORE;

    fn value(t: &Tensor<1>) -> f64 {
        f64::from(t.clone().into_scalar::<f32>())
    }

    fn tensor<const C: usize>(rows: &[[f32; C]], device: &Device) -> Tensor<2> {
        let v: Vec<f32> = rows.iter().flatten().copied().collect();
        Tensor::from_data(TensorData::new(v, [rows.len(), C]), device)
    }

    /// A logit row with probability `p` on column `c`.
    fn peaked(c: usize, p: f64) -> [f32; 10] {
        let mut r = [0.0f32; 10];
        r[c] = (p / ((1.0 - p) / 9.0)).ln() as f32;
        r
    }

    #[test]
    fn posterior_by_hand() {
        let g = Gmm { weights: [0.5; 2], means: [0.0, 1.0], variances: [1.0; 2], iterations: 0 };
        assert!((g.posterior(0.5)[0] - 0.5).abs() < 1e-12);
        // N(0; 0, 1) / N(0; 1, 1) = e^0.5.
        let e = 0.5f64.exp();
        assert!((g.posterior(0.0)[0] - e / (1.0 + e)).abs() < 1e-12);
        assert_eq!(g.clean_component(), 0);
    }

    #[test]
    fn em_separates_hand_separated_clusters() {
        // 80 values around 0.1 and 20 around 0.9, offsets ±0.02 in a fixed pattern.
        let off = |i: usize| [-0.02, 0.0, 0.02, 0.01, -0.01][i % 5];
        let xs: Vec<f64> =
            (0..100).map(|i| if i < 80 { 0.1 + off(i) } else { 0.9 + off(i) }).collect();
        let g = Gmm::fit(&xs, &GmmConfig::default()).unwrap();
        let (lo, hi) = (g.clean_component(), 1 - g.clean_component());
        assert!((g.means[lo] - 0.1).abs() < 1e-6 && (g.means[hi] - 0.9).abs() < 1e-6, "{g:?}");
        assert!((g.weights[lo] - 0.8).abs() < 1e-6, "{g:?}");
        // Variance of the offsets (0.0002) plus reg_covar.
        assert!((g.variances[lo] - (2e-4 + 5e-4)).abs() < 1e-9, "{g:?}");
        assert!(g.iterations < 100);
        assert!(g.clean_probability(0.12) > 0.999 && g.clean_probability(0.88) < 1e-3);
        assert!(Gmm::fit(&[], &GmmConfig::default()).is_err());
        assert!(Gmm::fit(&[0.1, f64::NAN], &GmmConfig::default()).is_err());
    }

    #[test]
    fn normalisation_and_degenerate_clean_probabilities() {
        assert_eq!(normalise_losses(&[2.0, 4.0, 3.0]), vec![0.0, 1.0, 0.5]);
        assert_eq!(normalise_losses(&[2.0, 2.0]), vec![0.0, 0.0]);
        let cfg = GmmConfig::default();
        assert_eq!(clean_probabilities(&[0.7, 0.7, 0.7], &cfg).unwrap(), vec![1.0; 3]);
        let p = clean_probabilities(&[0.1, 0.1, 5.0, 5.0], &cfg).unwrap();
        assert!(p[0] > 0.999 && p[1] > 0.999 && p[2] < 1e-3 && p[3] < 1e-3, "{p:?}");
    }

    #[test]
    fn subset_is_evenly_spaced_and_capped() {
        assert_eq!(contrastive_subset(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(contrastive_subset(3, 4), vec![0, 1, 2]);
        assert_eq!(contrastive_subset(5, 0), Vec::<usize>::new());
    }

    #[test]
    fn supcon_by_hand() {
        let device = Device::flex();
        let z = tensor(&[[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], &device);
        // Anchors 0 and 1: −log(e / (e + 1)); anchor 2 has no positive.
        let got = value(&supervised_contrastive(z, &[3, 3, 5], 1.0));
        let want = (1.0 + 1f64.exp()).ln() - 1.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        let z = tensor(&[[1.0, 0.0], [0.0, 1.0]], &device);
        assert_eq!(value(&supervised_contrastive(z, &[1, 2], 0.1)), 0.0);
    }

    #[test]
    fn clean_weighted_ce_and_pseudo_labelled_contrast() {
        let device = Device::flex();
        // Two confident-correct voxels (p_y = 0.9), two mislabelled (p_y = 0.0125), one ignored.
        let rows =
            [peaked(0, 0.9), peaked(1, 0.9), peaked(4, 0.8875), peaked(4, 0.8875), [0.0; 10]];
        let labels = [1, 2, 3, 3, IGNORE];
        let feats = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, -1.0], [5.0, 5.0]];
        let weak = [[2.0, 0.0], [0.0, 3.0], [1.0, 0.0], [0.0, 1.0]];
        let run = |pairs: &[(u32, u32)]| {
            tcl_loss(
                tensor(&rows, &device),
                &labels,
                tensor(&feats, &device),
                tensor(&weak, &device),
                pairs,
                &TclConfig::default(),
            )
            .unwrap()
        };
        let t = run(&[]);
        // The mislabelled voxels get clean probability ≈ 0: CE = 2 · (−ln 0.9) / 4.
        let want = -2.0 * 0.9f64.ln() / 4.0;
        assert!((value(&t.ce) - want).abs() < 1e-5, "{} vs {want}", value(&t.ce));
        assert_eq!(value(&t.contrastive), 0.0);
        assert!((t.clean_fraction - 0.5).abs() < 1e-3);
        // Pairs: voxel 0 ↔ weak 0, voxel 2 ↔ weak 2, voxel 3 ↔ weak 3, the ignored one skipped.
        // Pseudo-labels: 0 keeps class 1; 2 and 3 take the prediction, class 5.
        let t = run(&[(0, 0), (2, 2), (3, 3), (4, 1)]);
        let s = std::f64::consts::FRAC_1_SQRT_2 as f32;
        let z = tensor(&[[1.0, 0.0], [s, s], [s, -s], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], &device);
        let con = value(&supervised_contrastive(z, &[0, 4, 4, 0, 4, 4], 0.1));
        assert!((value(&t.contrastive) - con).abs() < 1e-5 && con > 0.0);
        assert!((value(&t.total) - (value(&t.ce) + con)).abs() < 1e-5);
    }

    #[test]
    fn noisy_voxels_get_no_ce_gradient() {
        let device = Device::flex().autodiff();
        let rows = [peaked(0, 0.9), peaked(1, 0.9), peaked(4, 0.8875), peaked(4, 0.8875)];
        let z = tensor(&rows, &device).require_grad();
        let f = tensor(&[[1.0, 0.0]; 4], &device);
        let t =
            tcl_loss(z.clone(), &[1, 2, 3, 3], f.clone(), f, &[], &TclConfig::default()).unwrap();
        let g = z.grad(&t.total.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert!(g[20..].iter().all(|v| v.abs() < 1e-4), "{:?}", &g[20..]);
        // A clean voxel: (p − onehot) / 4 on its label column, (0.9 − 1) / 4.
        assert!((g[0] + 0.025).abs() < 1e-4, "{}", g[0]);
    }
}
