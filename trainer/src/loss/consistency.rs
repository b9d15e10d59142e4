//! DuNe's dual-view feature consistency, L_FC, between the strong (PolarMix) and the weak
//! (original scan) branch at the bottleneck (stride 16).
//!
//! Voxels are paired by coordinate: bottleneck voxel of strong item `i` against the bottleneck
//! voxel of weak item `i` (the scan itself, not its sparse copy) at the same (x, y, z)
//! ([`match_same_items`](super::matching::match_same_items)). A pair is kept when the chosen
//! branch is confident there; the loss is the mean over elements of `|f̂_s − f̂_w|` over the kept
//! pairs, with `f̂` the L2-normalised bottleneck features (0 when nothing is kept).
//!
//! **Confidence at the bottleneck:** the network predicts at stride 1 only, so a bottleneck
//! voxel's prediction is the mean of the softmax probabilities of its stride-1 voxels, and its
//! confidence the largest of those means ([`bottleneck_confidence`]). A voxel is confident when
//! that exceeds the threshold (0.7).
//!
//! **Branch choice** (the paper's "strong set" at 10% and 20% noise, "weak set" at 50%, because
//! the dense but corrupted strong set collapses at 50%), read here as: the chosen branch's
//! confidence alone decides which pairs are kept (not both views: at 50% noise the point is to
//! stop trusting the strong branch's confidence), and the chosen branch is the target the other
//! is pulled toward. With `detach_target` off (the default, as the released `l1_loss`, which
//! also filtered on one view only) the L1 term still sends gradients into both views and the
//! branch only chooses the set; with it on, the chosen branch's features are a fixed target.

use burn::tensor::Tensor;

use super::error::LossError;
use super::host::{check_pairs, check_rows, index, l2_normalise, probabilities, zero};
use super::matching::parent_rows;
use lidar::NUM_CLASSES;
use lidar::kernel_map::Coord;

/// Whose confident voxels (and features) L_FC uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Branch {
    /// The strong (PolarMix) branch: the paper's choice at 10% and 20% noise.
    Strong,
    /// The weak (original scan) branch: the paper's choice at 50% noise.
    Weak,
}

/// The knobs of L_FC.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FcConfig {
    /// A voxel is confident when its top pooled probability exceeds this (0.7).
    pub threshold: f64,
    /// Whose confidence keeps a pair, and whose features are the target.
    pub branch: Branch,
    /// Detach the chosen branch's features (a fixed target) instead of a symmetric L1.
    pub detach_target: bool,
}

impl FcConfig {
    /// The paper's threshold with the given branch, symmetric L1.
    pub fn new(branch: Branch) -> Self {
        FcConfig { threshold: 0.7, branch, detach_target: false }
    }
}

/// Per coarse voxel, the largest class probability of the mean of its children's probability
/// rows (`probs` row-major with `classes` columns, `parents[i]` the coarse row of fine row `i`).
/// A coarse voxel without children gets 0.
pub fn pooled_confidence(
    probs: &[f32],
    classes: usize,
    parents: &[u32],
    coarse: usize,
) -> Result<Vec<f32>, LossError> {
    if probs.len() != parents.len() * classes {
        return Err(LossError::shape(
            "pooled confidence",
            format!(
                "{} probabilities for {} voxels × {classes} classes",
                probs.len(),
                parents.len()
            ),
        ));
    }
    if let Some(p) = parents.iter().find(|&&p| p as usize >= coarse) {
        return Err(LossError::shape(
            "pooled confidence",
            format!("parent row {p} of {coarse} coarse voxels"),
        ));
    }
    let mut sums = vec![0.0f64; coarse * classes];
    let mut counts = vec![0u32; coarse];
    for (i, &p) in parents.iter().enumerate() {
        let p = p as usize;
        counts[p] += 1;
        for c in 0..classes {
            sums[p * classes + c] += f64::from(probs[i * classes + c]);
        }
    }
    Ok((0..coarse)
        .map(|p| {
            let row = &sums[p * classes..(p + 1) * classes];
            let top = row.iter().copied().fold(0.0f64, f64::max);
            (top / f64::from(counts[p].max(1))) as f32
        })
        .collect())
}

/// The confidence of each bottleneck voxel from stride-1 logits (see the module docs).
///
/// # Shapes
/// - `logits`: `[N, 10]`, rows in the order of `fine` (level 0); `coarse` is level `level`
pub fn bottleneck_confidence(
    logits: &Tensor<2>,
    fine: &[Coord],
    coarse: &[Coord],
    level: u32,
) -> Result<Vec<f32>, LossError> {
    check_rows("L_FC logits", logits, fine.len(), Some(NUM_CLASSES))?;
    let parents = parent_rows(fine, coarse, level)?;
    let probs = probabilities(logits, "L_FC probabilities")?;
    pooled_confidence(&probs, NUM_CLASSES, &parents, coarse.len())
}

/// L_FC over aligned bottleneck voxels `pairs` = (strong row, weak row).
///
/// # Shapes
/// - `strong`: `[N_s, C]`, `weak`: `[N_w, C]` bottleneck features; confidences one per row
/// - output: `[1]`
pub fn feature_consistency(
    strong: Tensor<2>,
    weak: Tensor<2>,
    pairs: &[(u32, u32)],
    strong_confidence: &[f32],
    weak_confidence: &[f32],
    cfg: &FcConfig,
) -> Result<Tensor<1>, LossError> {
    let (ns, nw) = (strong.dims()[0], weak.dims()[0]);
    check_rows("L_FC strong confidence", &strong, strong_confidence.len(), None)?;
    check_rows("L_FC weak confidence", &weak, weak_confidence.len(), None)?;
    check_rows("L_FC weak features", &weak, nw, Some(strong.dims()[1]))?;
    check_pairs("L_FC pairs", pairs, ns, nw)?;
    let device = strong.device();
    let chosen = |&(s, w): &(u32, u32)| match cfg.branch {
        Branch::Strong => strong_confidence[s as usize],
        Branch::Weak => weak_confidence[w as usize],
    };
    let kept: Vec<(u32, u32)> =
        pairs.iter().filter(|p| f64::from(chosen(p)) > cfg.threshold).copied().collect();
    if kept.is_empty() {
        return Ok(zero(&device));
    }
    let (s, w): (Vec<u32>, Vec<u32>) = kept.iter().copied().unzip();
    let mut fs = l2_normalise(strong.select(0, index(&s, &device)));
    let mut fw = l2_normalise(weak.select(0, index(&w, &device)));
    if cfg.detach_target {
        match cfg.branch {
            Branch::Strong => fs = fs.detach(),
            Branch::Weak => fw = fw.detach(),
        }
    }
    let elements = kept.len() * fs.dims()[1];
    Ok((fs - fw).abs().sum() / elements as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    use crate::loss::host::{rows as feats, scalar as value};

    #[test]
    fn pooled_confidence_by_hand() {
        let probs = [0.9, 0.1, 0.5, 0.5, 0.2, 0.8];
        let got = pooled_confidence(&probs, 2, &[0, 0, 2], 3).unwrap();
        // Coarse 0: mean [0.7, 0.3]; coarse 1: no children; coarse 2: [0.2, 0.8].
        let want = [0.7, 0.0, 0.8];
        assert!(got.iter().zip(want).all(|(g, w)| (f64::from(*g) - w).abs() < 1e-6), "{got:?}");
        assert!(pooled_confidence(&probs, 2, &[0, 0, 3], 3).is_err());
        assert!(pooled_confidence(&probs[..4], 2, &[0, 0, 2], 3).is_err());
    }

    #[test]
    fn bottleneck_confidence_pools_the_children_of_each_voxel() {
        let device = Device::flex();
        let fine = [[0, 0, 0, 0], [0, 15, 0, 3], [0, 16, 0, 0]];
        let coarse = [[0, 0, 0, 0], [0, 1, 0, 0]];
        let mut v = vec![0.0f32; 30];
        v[0] = 20.0; // fine 0: class 1 for sure
        v[10 + 1] = 20.0; // fine 1: class 2 for sure
        let logits = Tensor::<2>::from_data(TensorData::new(v, [3, 10]), &device);
        let got = bottleneck_confidence(&logits, &fine, &coarse, 4).unwrap();
        // Coarse 0 averages two certain, different rows: 0.5; coarse 1 is uniform: 0.1.
        assert!((got[0] - 0.5).abs() < 1e-6 && (got[1] - 0.1).abs() < 1e-6, "{got:?}");
    }

    #[test]
    fn the_branch_chooses_whose_confident_pairs_are_kept() {
        let device = Device::flex();
        let strong = [[3.0, 4.0], [0.0, 1.0]];
        let weak = [[1.0, 0.0], [1.0, 1.0]];
        let pairs = [(0, 0), (1, 1)];
        let (cs, cw) = ([0.9, 0.95], [0.5, 0.8]);
        // |[0.6, 0.8] − [1, 0]| = 1.2; |[0, 1] − [0.7071, 0.7071]| = 1.0.
        let pair2 = std::f64::consts::FRAC_1_SQRT_2 + (1.0 - std::f64::consts::FRAC_1_SQRT_2);
        for (branch, want) in [(Branch::Strong, (1.2 + pair2) / 4.0), (Branch::Weak, pair2 / 2.0)] {
            let got = feature_consistency(
                feats(&strong, &device),
                feats(&weak, &device),
                &pairs,
                &cs,
                &cw,
                &FcConfig::new(branch),
            )
            .unwrap();
            assert!((value(got) - want).abs() < 1e-6, "{branch:?}");
        }
        let cfg = FcConfig { threshold: 0.99, ..FcConfig::new(Branch::Strong) };
        let f = || (feats(&strong, &device), feats(&weak, &device));
        let (s, w) = f();
        assert_eq!(value(feature_consistency(s, w, &pairs, &cs, &cw, &cfg).unwrap()), 0.0);
        let (s, w) = f();
        assert!(feature_consistency(s, w, &[(2, 0)], &cs, &cw, &cfg).is_err());
    }

    #[test]
    fn a_detached_target_gets_no_gradient() {
        let device = Device::flex().autodiff();
        for (detach, strong_moves) in [(true, false), (false, true)] {
            let s = feats(&[[3.0, 4.0]], &device).require_grad();
            let w = feats(&[[1.0, 0.0]], &device).require_grad();
            let cfg = FcConfig { detach_target: detach, ..FcConfig::new(Branch::Strong) };
            let loss =
                feature_consistency(s.clone(), w.clone(), &[(0, 0)], &[0.9], &[0.9], &cfg).unwrap();
            let grads = loss.backward();
            let gs = s.grad(&grads).map(|g| g.into_data().try_to_vec::<f32>().unwrap());
            let gw = w.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
            let moved = gs.is_some_and(|g| g.iter().any(|v| v.abs() > 1e-6));
            assert_eq!(moved, strong_moves, "detach {detach}");
            // ∂/∂w of |0.6 − w₁/‖w‖| + |0.8 − w₂/‖w‖| at w = [1, 0]: [0, −1] / 2 elements.
            assert!(gw[0].abs() < 1e-6 && (gw[1] + 0.5).abs() < 1e-6, "{gw:?}");
        }
    }
}
