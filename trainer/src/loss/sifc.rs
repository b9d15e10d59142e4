//! DGLSS's sparsity-invariant feature consistency, L_SIFC, over the bottleneck (stride 16) of a
//! weak batch: scan `i` is item `i`, its sparse copy item `B + i`, with the same transform.
//!
//! For each scan (as the released `SIFCloss`):
//! - every voxel the scan shares with its copy (equal coordinates) gives `|f_scan − f_copy|`,
//!   with gradients into both;
//! - every other voxel `u` of the scan is pulled toward a target built from its `k = 3` nearest
//!   copy voxels `n`: weights `1 / (d(u, n) + 1e-7)`, a neighbour dropped when the cosine between
//!   `f_scan(u)` and the scan's own feature at `n`'s coordinate is below 0.707, the rest
//!   normalised to sum 1; the target `Σ w_n f_copy(n)` is detached. A voxel whose neighbours are
//!   all dropped has no target and no term.
//! - the scan's loss is the mean of `|·|` over all elements of both groups (rows × channels).
//!
//! L_SIFC is the mean of the scans' losses over the `B` scans. **No matches:** a scan with no
//! shared voxel and no kNN target (an empty copy, or an empty scan) contributes 0 and still
//! counts in the mean over `B` (the released code divides by `B` and would give NaN there). Copy
//! voxels that the scan lacks (not the case for a subset copy) are neither matched nor
//! neighbours: the cosine filter needs the scan's feature at the neighbour.
//!
//! Distances are in bottleneck voxel units; the released code measured them in stride-1 units,
//! 16 times larger, which the normalisation of the weights cancels.

use burn::tensor::Tensor;

use super::error::LossError;
use super::host::{check_rows, index, l2_normalise, matrix, zero};
use super::matching::{Knn, item_rows, k_nearest, match_rows, unmatched_rows, xyz};
use lidar::kernel_map::Coord;

/// The knobs of L_SIFC (DGLSS's released values by default).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SifcConfig {
    /// Neighbours of each unmatched voxel (3).
    pub knn: usize,
    /// Neighbours whose feature cosine is below this are dropped (0.707).
    pub affinity_threshold: f64,
}

impl Default for SifcConfig {
    fn default() -> Self {
        SifcConfig { knn: 3, affinity_threshold: 0.707 }
    }
}

/// Added to each neighbour distance before inverting it (as released).
const DISTANCE_EPS: f64 = 1e-7;

/// L_SIFC of a weak batch of `scans` scans plus their copies.
///
/// # Shapes
/// - `bottleneck`: `[N₁₆, C]`, rows in the order of `coords` (the level-4 coordinates)
/// - output: `[1]`
pub fn sifc_loss(
    bottleneck: Tensor<2>,
    coords: &[Coord],
    scans: usize,
    cfg: &SifcConfig,
) -> Result<Tensor<1>, LossError> {
    check_rows("SIFC bottleneck", &bottleneck, coords.len(), None)?;
    if let Some(c) = coords.iter().find(|c| c[0] < 0 || c[0] as usize >= 2 * scans) {
        return Err(LossError::shape(
            "SIFC coordinates",
            format!("voxel {c:?} is outside items 0..{} ({scans} scans and copies)", 2 * scans),
        ));
    }
    let device = bottleneck.device();
    let mut total = zero(&device);
    for i in 0..scans as i32 {
        total = total + scan_loss(&bottleneck, coords, i, i + scans as i32, cfg);
    }
    Ok(total / scans.max(1) as f64)
}

/// The loss of one scan (item `scan`) against its copy (item `copy`).
fn scan_loss(
    feats: &Tensor<2>,
    coords: &[Coord],
    scan: i32,
    copy: i32,
    cfg: &SifcConfig,
) -> Tensor<1> {
    let device = feats.device();
    let channels = feats.dims()[1];
    let pairs = match_rows(coords, scan, coords, copy);
    let unmatched = unmatched_rows(item_rows(coords, scan), &pairs);
    let mut sum = zero(&device);
    let mut rows = zero(&device);
    if !pairs.is_empty() {
        let (a, b): (Vec<u32>, Vec<u32>) = pairs.iter().copied().unzip();
        let fa = feats.clone().select(0, index(&a, &device));
        let fb = feats.clone().select(0, index(&b, &device));
        sum = sum + (fa - fb).abs().sum();
        rows = rows + pairs.len() as f64;
    }
    let queries: Vec<[i32; 3]> = unmatched.iter().map(|&r| xyz(&coords[r as usize])).collect();
    let candidates: Vec<[i32; 3]> = pairs.iter().map(|p| xyz(&coords[p.1 as usize])).collect();
    let knn = k_nearest(&queries, &candidates, cfg.knn);
    // No unmatched voxel (a copy that kept every voxel): nothing to add, and no empty tensors,
    // which burn's GPU backend cannot take (burn-cubecl 0.22.1's stride check underflows).
    if knn.per_query > 0 && !unmatched.is_empty() {
        let (s, n) = knn_term(feats, &unmatched, &pairs, &knn, cfg.affinity_threshold);
        sum = sum + s;
        rows = rows + n;
    }
    // Mean over elements; a scan with nothing to compare gives 0 / 1.
    sum / (rows * channels as f64).clamp_min(1.0)
}

/// The kNN part of one scan: (sum of `|f_u − target_u|` over kept voxels, number kept).
fn knn_term(
    feats: &Tensor<2>,
    unmatched: &[u32],
    pairs: &[(u32, u32)],
    knn: &Knn,
    threshold: f64,
) -> (Tensor<1>, Tensor<1>) {
    let device = feats.device();
    let (q, k, c) = (unmatched.len(), knn.per_query, feats.dims()[1]);
    let scan_rows: Vec<u32> = knn.neighbours.iter().map(|n| pairs[n.row as usize].0).collect();
    let copy_rows: Vec<u32> = knn.neighbours.iter().map(|n| pairs[n.row as usize].1).collect();
    let inv: Vec<f32> =
        knn.neighbours.iter().map(|n| (1.0 / (n.distance() + DISTANCE_EPS)) as f32).collect();

    let u = feats.clone().select(0, index(unmatched, &device));
    // The filter and the weights are constants: cosines of detached features.
    let un = l2_normalise(u.clone().detach()).reshape([q, 1, c]);
    let nn = l2_normalise(feats.clone().select(0, index(&scan_rows, &device)).detach());
    let cos = (un * nn.reshape([q, k, c])).sum_dim(2).reshape([q, k]);
    let w = matrix(inv, q, k, &device) * cos.greater_equal_elem(threshold).float();
    let wsum = w.clone().sum_dim(1);
    let w = w / wsum.clone().clamp_min(1e-12);
    let neighbours = feats.clone().select(0, index(&copy_rows, &device)).reshape([q, k, c]);
    let target = (w.reshape([q, k, 1]) * neighbours).sum_dim(1).reshape([q, c]).detach();
    let kept = wsum.greater_elem(0.0).float();
    let sum = ((u - target).abs() * kept.clone()).sum();
    (sum, kept.sum())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    use crate::loss::host::{rows as feats, scalar as value};

    /// One scan (item 0) of three voxels on the x axis and its copy (item 1) of two of them.
    fn batch() -> Vec<Coord> {
        vec![[0, 0, 0, 0], [0, 2, 0, 0], [0, 3, 0, 0], [1, 0, 0, 0], [1, 2, 0, 0]]
    }

    #[test]
    fn hand_computed_with_one_neighbour_dropped_by_the_cosine() {
        let device = Device::flex();
        // Scan voxel (0,0,0) has cosine 0.5547 to the unmatched voxel's [1, 1]: dropped.
        let f = feats(&[[1.0, -0.2], [0.0, 1.0], [1.0, 1.0], [0.5, 0.0], [0.1, 2.0]], &device);
        let got = value(sifc_loss(f, &batch(), 1, &SifcConfig::default()).unwrap());
        // Matched: |[1,-0.2]-[0.5,0]| = 0.7, |[0,1]-[0.1,2]| = 1.1. The unmatched (3,0,0) keeps
        // only (2,0,0): target [0.1, 2], |[1,1]-[0.1,2]| = 1.9. Six elements.
        let want = (0.7 + 1.1 + 1.9) / 6.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn hand_computed_inverse_distance_weighting() {
        let device = Device::flex();
        // Cosine of [1, 0] to [1, 1] is 0.70711 ≥ 0.707: both neighbours kept, at distances 1
        // and 3, weights 0.75 and 0.25: target 0.75·[0, 2] + 0.25·[0.5, 0] = [0.125, 1.5].
        let f = feats(&[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.0], [0.0, 2.0]], &device);
        let got = value(sifc_loss(f, &batch(), 1, &SifcConfig::default()).unwrap());
        let want = (0.5 + 1.0 + (0.875 + 0.5)) / 6.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // A threshold above the cosine drops both: no target, only the matched rows count.
        let f = feats(&[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.0], [0.0, 2.0]], &device);
        let cfg = SifcConfig { affinity_threshold: 0.71, ..SifcConfig::default() };
        let got = value(sifc_loss(f, &batch(), 1, &cfg).unwrap());
        assert!((got - 1.5 / 4.0).abs() < 1e-6, "{got}");
    }

    #[test]
    fn the_knn_target_carries_no_gradient() {
        let device = Device::flex().autodiff();
        let f = feats(&[[1.0, -0.2], [0.0, 1.0], [1.0, 1.0], [0.5, 0.0], [0.1, 2.0]], &device)
            .require_grad();
        let loss = sifc_loss(f.clone(), &batch(), 1, &SifcConfig::default()).unwrap();
        let g = f.grad(&loss.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let s = 1.0 / 6.0;
        // Copy voxel (2,0,0), row 4, is the kNN target: only its matched term reaches it,
        // −sign([0,1] − [0.1,2]) / 6. A live target would add −sign([0.9, −1]) / 6.
        let want = [[s, -s], [-s, -s], [s, -s], [-s, s], [s, s]];
        for (r, w) in want.iter().enumerate() {
            for c in 0..2 {
                assert!((f64::from(g[2 * r + c]) - w[c]).abs() < 1e-6, "row {r}: {g:?}");
            }
        }
    }

    #[test]
    fn averages_over_scans_and_an_empty_copy_counts_as_zero() {
        let device = Device::flex();
        // Scan 0 and its copy (item 2) as in `batch`, scan 1 (item 1) with an empty copy.
        let coords = vec![
            [0, 0, 0, 0],
            [0, 2, 0, 0],
            [0, 3, 0, 0],
            [1, 7, 7, 7],
            [2, 0, 0, 0],
            [2, 2, 0, 0],
        ];
        let f = feats(
            &[[1.0, -0.2], [0.0, 1.0], [1.0, 1.0], [9.0, 9.0], [0.5, 0.0], [0.1, 2.0]],
            &device,
        );
        let got = value(sifc_loss(f, &coords, 2, &SifcConfig::default()).unwrap());
        let want = (0.7 + 1.1 + 1.9) / 6.0 / 2.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn an_identical_copy_gives_zero_and_zero_rows_give_finite_gradients() {
        let device = Device::flex().autodiff();
        let coords = vec![[0, 0, 0, 0], [0, 4, 0, 0], [1, 0, 0, 0], [1, 4, 0, 0]];
        let f = feats(&[[1.0, 2.0], [0.0, 0.0], [1.0, 2.0], [0.0, 0.0]], &device);
        let loss = sifc_loss(f.clone(), &coords, 1, &SifcConfig::default()).unwrap();
        assert_eq!(value(loss), 0.0);
        // A copy missing the zero row: the unmatched zero row's cosines are 0, no target.
        let f = feats(&[[1.0, 2.0], [0.0, 0.0], [1.0, 2.0]], &device).require_grad();
        let loss = sifc_loss(f.clone(), &coords[..3], 1, &SifcConfig::default()).unwrap();
        let g = f.grad(&loss.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
    }

    #[test]
    fn rejects_rows_and_items_that_do_not_fit() {
        let device = Device::flex();
        let f = feats(&[[0.0, 0.0]; 4], &device);
        assert!(sifc_loss(f, &batch(), 1, &SifcConfig::default()).is_err());
        let f = feats(&[[0.0, 0.0]; 5], &device);
        let err = sifc_loss(f, &batch(), 0, &SifcConfig::default()).unwrap_err();
        assert!(err.to_string().contains("outside items"), "{err}");
    }
}
