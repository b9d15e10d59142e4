//! DGLSS's semantic correlation consistency, L_SCC, on the metric learner's features.
//!
//! Per item (each scan and each sparse copy of a weak batch, as the released `SCCloss` does):
//! class prototypes `P_c` = mean feature of the item's voxels labelled `c`, L2-normalised, and
//! the 10×10 correlation `C = P Pᵀ`. The loss is the mean of `|C_s[a, b] − C_s'[a, b]|` over all
//! item pairs `s < s'` and all entries whose classes `a` and `b` are present in both items,
//! pooled (one mean over every counted entry, not a mean of per-pair means). Ignore-labelled
//! voxels make no prototype. With no such entry the loss is 0.
//!
//! "Present" means the item has a voxel of that class; the released code tested `C ≠ 0`
//! instead, which differs only where two prototypes are exactly orthogonal.

use burn::tensor::{IndexingUpdateOp, Tensor};

use super::error::LossError;
use super::host::{check_rows, column, index, l2_normalise, matrix, zero};
use lidar::NUM_CLASSES;
use lidar::kernel_map::Coord;

/// L_SCC over `items` items.
///
/// # Shapes
/// - `metric`: `[N, D]` metric-learner features, rows in the order of `coords` and `labels`
/// - output: `[1]`
pub fn scc_loss(
    metric: Tensor<2>,
    coords: &[Coord],
    labels: &[u8],
    items: usize,
) -> Result<Tensor<1>, LossError> {
    check_rows("SCC features", &metric, coords.len(), None)?;
    if labels.len() != coords.len() {
        return Err(LossError::shape(
            "SCC labels",
            format!("{} labels for {} voxels", labels.len(), coords.len()),
        ));
    }
    let device = metric.device();
    let d = metric.dims()[1];
    let groups = items * NUM_CLASSES;
    let mut rows = Vec::new();
    let mut group = Vec::new();
    let mut counts = vec![0u32; groups];
    for (r, (c, &l)) in coords.iter().zip(labels).enumerate() {
        if c[0] < 0 || c[0] as usize >= items {
            return Err(LossError::shape(
                "SCC coordinates",
                format!("voxel {r} {c:?} is outside items 0..{items}"),
            ));
        }
        if let Some(col) = column(l) {
            let g = c[0] as usize * NUM_CLASSES + col;
            rows.push(r as u32);
            group.push(g as u32);
            counts[g] += 1;
        }
    }
    let (mask, entries) = shared_entries(&counts, items);
    if entries == 0 {
        return Ok(zero(&device));
    }
    let sums = Tensor::zeros([groups, d], &device).select_assign(
        0,
        index(&group, &device),
        metric.select(0, index(&rows, &device)),
        IndexingUpdateOp::Add,
    );
    let inv: Vec<f32> = counts.iter().map(|&n| 1.0 / n.max(1) as f32).collect();
    let protos = l2_normalise(sums * matrix(inv, groups, 1, &device));
    let p = protos.reshape([items, NUM_CLASSES, d]);
    let corr = p.clone().matmul(p.swap_dims(1, 2));
    let diff = (corr.clone().unsqueeze_dim::<4>(1) - corr.unsqueeze_dim::<4>(0)).abs();
    let k = NUM_CLASSES;
    let mask = Tensor::<1>::from_data(
        burn::tensor::TensorData::new(mask, [items * items * k * k]),
        &device,
    )
    .reshape([items, items, k, k]);
    Ok((diff * mask).sum() / entries as f64)
}

/// The `[items, items, 10, 10]` mask of counted entries (pairs `s < s'`, both classes present in
/// both items), row-major, and how many there are.
fn shared_entries(counts: &[u32], items: usize) -> (Vec<f32>, usize) {
    let k = NUM_CLASSES;
    let present = |t: usize, c: usize| counts[t * k + c] > 0;
    let mut mask = vec![0.0f32; items * items * k * k];
    let mut n = 0;
    for s in 0..items {
        for t in s + 1..items {
            for a in 0..k {
                for b in 0..k {
                    if present(s, a) && present(s, b) && present(t, a) && present(t, b) {
                        mask[((s * items + t) * k + a) * k + b] = 1.0;
                        n += 1;
                    }
                }
            }
        }
    }
    (mask, n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use lidar::IGNORE;

    use crate::loss::host::{rows as feats, scalar as value};

    /// Item 0: class 1 at [1, 0] twice, class 2 at [0, 2], an ignored voxel. Item 1: class 1 at
    /// [1, 1], class 2 at [0, 3], class 3 (absent from item 0) at [5, −5].
    fn two_items() -> (Vec<[f32; 2]>, Vec<Coord>, Vec<u8>) {
        let rows = vec![
            [1.0, 0.0],
            [1.0, 0.0],
            [0.0, 2.0],
            [50.0, 1.0],
            [1.0, 1.0],
            [0.0, 3.0],
            [5.0, -5.0],
        ];
        let coords = vec![
            [0, 0, 0, 0],
            [0, 0, 0, 1],
            [0, 0, 0, 2],
            [0, 0, 0, 3],
            [1, 0, 0, 0],
            [1, 0, 0, 1],
            [1, 0, 0, 2],
        ];
        (rows, coords, vec![1, 1, 2, IGNORE, 1, 2, 3])
    }

    #[test]
    fn hand_computed_two_items() {
        let device = Device::flex();
        let (rows, coords, labels) = two_items();
        let got = value(scc_loss(feats(&rows, &device), &coords, &labels, 2).unwrap());
        // C₀ on classes {1, 2} = I; C₁ = [[1, 1/√2], [1/√2, 1]]: four shared entries.
        let want = 2.0 / 2f64.sqrt() / 4.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn pools_entries_over_all_item_pairs() {
        let device = Device::flex();
        let (mut rows, mut coords, mut labels) = two_items();
        // Item 2 repeats item 0's classes 1 and 2: pairs (0, 2) add four zero entries and
        // (1, 2) four entries like (0, 1).
        rows.extend([[3.0, 0.0], [0.0, 1.0]]);
        coords.extend([[2, 0, 0, 0], [2, 0, 0, 1]]);
        labels.extend([1, 2]);
        let got = value(scc_loss(feats(&rows, &device), &coords, &labels, 3).unwrap());
        let want = 2.0 * 2.0 / 2f64.sqrt() / 12.0;
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn no_shared_class_gives_zero_and_unshared_voxels_get_no_gradient() {
        let device = Device::flex();
        let f = feats(&[[1.0, 0.0], [0.0, 1.0]], &device);
        let got = scc_loss(f, &[[0, 0, 0, 0], [1, 0, 0, 0]], &[1, 2], 2).unwrap();
        assert_eq!(value(got), 0.0);

        let device = Device::flex().autodiff();
        let (rows, coords, labels) = two_items();
        let f = feats(&rows, &device).require_grad();
        let loss = scc_loss(f.clone(), &coords, &labels, 2).unwrap();
        let g = f.grad(&loss.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // The ignored voxel (row 3) and class 3 (row 6, only in item 1) cannot matter.
        assert_eq!(&g[6..8], &[0.0, 0.0]);
        assert_eq!(&g[12..14], &[0.0, 0.0]);
        // Item 1's class-1 prototype does: its correlation with class 2 is off by 1/√2.
        assert!(g[8].abs() > 1e-3 || g[9].abs() > 1e-3, "{g:?}");
    }

    #[test]
    fn rejects_mismatched_inputs() {
        let device = Device::flex();
        let (rows, coords, labels) = two_items();
        assert!(scc_loss(feats(&rows, &device), &coords, &labels[..3], 2).is_err());
        assert!(scc_loss(feats(&rows, &device), &coords, &labels, 1).is_err());
        assert!(scc_loss(feats(&rows[..3], &device), &coords, &labels, 2).is_err());
    }
}
