//! Voxelisation (`shared/spec/method.md`, "Backbone"): points to integer voxel coordinates in a
//! bounded volume, with the point→voxel map for point-wise evaluation, a per-voxel training label
//! and point counts.
//!
//! Voxel coordinates are relative to the volume's lower corner, so they lie in `0..dims` on each
//! axis; points outside the volume are clamped to its boundary first. Voxels come out sorted by
//! (x, y, z), a deterministic order that does not depend on the order of the points.

use super::error::DataError;
use super::labels::{Dataset, IGNORE};

/// The largest number of voxels per axis: keeps coordinates packable in 16 bits with room for
/// kernel offsets (see `kernel_map`).
pub const MAX_DIM: i32 = 30_000;

/// An axis-aligned volume in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Volume {
    /// Lower corner (x, y, z).
    pub min: [f32; 3],
    /// Upper corner (x, y, z).
    pub max: [f32; 3],
}

impl Volume {
    /// SemanticKITTI: x, y ∈ [−50, 50], z ∈ [−4, 2].
    pub const SEMANTIC_KITTI: Volume = Volume { min: [-50.0, -50.0, -4.0], max: [50.0, 50.0, 2.0] };
    /// nuScenes: x, y ∈ [−50, 50], z ∈ [−5, 3].
    pub const NUSCENES: Volume = Volume { min: [-50.0, -50.0, -5.0], max: [50.0, 50.0, 3.0] };
    /// SemanticPOSS: x, y ∈ [−75, 75], z ∈ [−4, 4].
    pub const SEMANTIC_POSS: Volume = Volume { min: [-75.0, -75.0, -4.0], max: [75.0, 75.0, 4.0] };

    /// The volume the paper uses for a dataset.
    pub fn of(dataset: Dataset) -> Volume {
        match dataset {
            Dataset::SemanticKitti => Volume::SEMANTIC_KITTI,
            Dataset::NuScenes => Volume::NUSCENES,
            Dataset::SemanticPoss => Volume::SEMANTIC_POSS,
        }
    }
}

/// Voxel size and volume, validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelConfig {
    size: f32,
    volume: Volume,
    dims: [i32; 3],
}

impl VoxelConfig {
    /// The paper's voxel size, metres.
    pub const PAPER_VOXEL_SIZE: f32 = 0.2;

    /// A grid of `size`-metre voxels over `volume`; fails on a non-positive size, an empty volume
    /// or more than [`MAX_DIM`] voxels along an axis.
    pub fn new(size: f32, volume: Volume) -> Result<Self, DataError> {
        if !(size.is_finite() && size > 0.0) {
            return Err(DataError::invalid(
                "voxel size",
                format!("{size} m is not a positive length"),
            ));
        }
        let mut dims = [0i32; 3];
        for (axis, dim) in dims.iter_mut().enumerate() {
            let (lo, hi) = (volume.min[axis], volume.max[axis]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(DataError::invalid(
                    "voxel volume",
                    format!("axis {axis}: [{lo}, {hi}] is not a finite, non-empty interval"),
                ));
            }
            let n = (f64::from(hi - lo) / f64::from(size)).ceil();
            if n > f64::from(MAX_DIM) {
                return Err(DataError::invalid(
                    "voxel grid",
                    format!(
                        "axis {axis}: {n} voxels of {size} m over [{lo}, {hi}] exceeds {MAX_DIM}"
                    ),
                ));
            }
            *dim = (n as i32).max(1);
        }
        Ok(VoxelConfig { size, volume, dims })
    }

    /// The paper's 0.2 m grid over a dataset's volume.
    pub fn paper(dataset: Dataset) -> Self {
        Self::new(Self::PAPER_VOXEL_SIZE, Volume::of(dataset))
            .expect("invariant: the paper's volumes are valid 0.2 m grids")
    }

    /// Voxel edge length, metres.
    pub fn size(&self) -> f32 {
        self.size
    }

    /// The volume.
    pub fn volume(&self) -> Volume {
        self.volume
    }

    /// Voxels per axis.
    pub fn dims(&self) -> [i32; 3] {
        self.dims
    }

    /// The voxel of a point: clamp to the volume, then `floor((p − min) / size)`, clamped to
    /// `0..dims` (a point on the upper face belongs to the last voxel). NaN goes to voxel 0.
    #[inline]
    pub fn voxel_of(&self, p: [f32; 3]) -> [i32; 3] {
        let mut c = [0i32; 3];
        for axis in 0..3 {
            let lo = self.volume.min[axis];
            let v = p[axis].clamp(lo, self.volume.max[axis]);
            // The quotient is ≥ 0 after the clamp, so truncation is the floor (and avoids a libm
            // call on CPUs without SSE4.1); NaN saturates to 0.
            let i = ((v - lo) / self.size) as i32;
            c[axis] = i.clamp(0, self.dims[axis] - 1);
        }
        c
    }

    /// Linear index of a voxel in x-major order; sorting by it sorts by (x, y, z).
    #[inline]
    fn linear(&self, c: [i32; 3]) -> u32 {
        ((c[0] as u32 * self.dims[1] as u32) + c[1] as u32) * self.dims[2] as u32 + c[2] as u32
    }

    /// The voxel of a linear index (inverse of `linear`).
    #[inline]
    fn unlinear(&self, k: u32) -> [i32; 3] {
        let (ny, nz) = (self.dims[1] as u32, self.dims[2] as u32);
        [(k / (ny * nz)) as i32, ((k / nz) % ny) as i32, (k % nz) as i32]
    }
}

/// The voxels of one point set.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Voxels {
    /// Integer voxel coordinates (x, y, z), sorted, unique.
    pub coords: Vec<[i32; 3]>,
    /// For each input point, the row of its voxel in `coords`.
    pub point_to_voxel: Vec<u32>,
    /// Per-voxel training label: the label of its points when they all agree, else [`IGNORE`].
    pub labels: Vec<u8>,
    /// Number of points in each voxel.
    pub counts: Vec<u32>,
}

impl Voxels {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// True when there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }
}

/// Voxelises `points` with their `labels` on the grid of `cfg`.
///
/// Sorting uses an LSD radix sort over the voxels' linear indices, linear in the number of
/// points; voxel order is (x, y, z) ascending whatever the point order.
pub fn voxelize(
    points: &[[f32; 3]],
    labels: &[u8],
    cfg: &VoxelConfig,
) -> Result<Voxels, DataError> {
    if points.len() != labels.len() {
        return Err(DataError::invalid(
            "voxelisation input",
            format!("{} points but {} labels", points.len(), labels.len()),
        ));
    }
    if points.len() > u32::MAX as usize {
        return Err(DataError::invalid(
            "voxelisation input",
            format!("{} points exceed 2^32", points.len()),
        ));
    }
    let dims = cfg.dims();
    let cells = u64::from(dims[0] as u32) * u64::from(dims[1] as u32) * u64::from(dims[2] as u32);
    // MAX_DIM³ does not fit u32: refuse grids whose linear index would overflow.
    if cells > u64::from(u32::MAX) {
        return Err(DataError::invalid(
            "voxel grid",
            format!("{dims:?} voxels ({cells}) exceed the 2^32 linear index"),
        ));
    }
    // One word per point: linear voxel index above, point index below, so the sort moves both
    // at once and the scan below reads memory in order.
    let mut words: Vec<u64> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| (u64::from(cfg.linear(cfg.voxel_of(p))) << 32) | i as u64)
        .collect();
    radix_sort_high(&mut words, 64 - (cells.max(1) - 1).leading_zeros());

    let mut out = Voxels { point_to_voxel: vec![0; points.len()], ..Voxels::default() };
    let mut prev: Option<u32> = None;
    for &w in &words {
        let (key, i) = ((w >> 32) as u32, w as u32);
        let label = labels[i as usize];
        if prev != Some(key) {
            prev = Some(key);
            out.coords.push(cfg.unlinear(key));
            out.labels.push(label);
            out.counts.push(0);
        }
        let row = out.coords.len() - 1;
        if out.labels[row] != label {
            out.labels[row] = IGNORE;
        }
        out.counts[row] += 1;
        out.point_to_voxel[i as usize] = row as u32;
    }
    Ok(out)
}

/// Sorts words by their high 32 bits (stable, so equal keys keep their low-word order), by LSD
/// radix sort over the low `bits` bits of the high word in 11-bit digits: 3 passes cover the
/// 25-bit linear indices of the paper's grids.
pub(crate) fn radix_sort_high(words: &mut Vec<u64>, bits: u32) {
    const DIGIT: u32 = 11;
    const MASK: u64 = (1 << DIGIT) - 1;
    let n = words.len();
    let mut tmp = vec![0u64; n];
    let mut shift = 32;
    while shift < 32 + bits.clamp(1, 32) {
        let mut count = vec![0usize; 1 << DIGIT];
        for &w in words.iter() {
            count[((w >> shift) & MASK) as usize] += 1;
        }
        // Skip a pass where every word has the same digit: the order would not change.
        if !count.contains(&n) {
            let mut sum = 0;
            for c in &mut count {
                let here = *c;
                *c = sum;
                sum += here;
            }
            for &w in words.iter() {
                let d = ((w >> shift) & MASK) as usize;
                tmp[count[d]] = w;
                count[d] += 1;
            }
            std::mem::swap(words, &mut tmp);
        }
        shift += DIGIT;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use std::collections::BTreeMap;

    /// Brute-force reference: group points by voxel in a BTreeMap (sorted by coordinate).
    fn reference(points: &[[f32; 3]], labels: &[u8], cfg: &VoxelConfig) -> Voxels {
        let mut groups: BTreeMap<[i32; 3], Vec<usize>> = BTreeMap::new();
        for (i, &p) in points.iter().enumerate() {
            groups.entry(cfg.voxel_of(p)).or_default().push(i);
        }
        let mut out = Voxels { point_to_voxel: vec![0; points.len()], ..Voxels::default() };
        for (row, (c, members)) in groups.into_iter().enumerate() {
            out.coords.push(c);
            let first = labels[members[0]];
            let same = members.iter().all(|&i| labels[i] == first);
            out.labels.push(if same { first } else { IGNORE });
            out.counts.push(members.len() as u32);
            for i in members {
                out.point_to_voxel[i] = row as u32;
            }
        }
        out
    }

    #[test]
    fn matches_the_reference_on_random_clouds() {
        let mut rng = SplitMix64::new(10);
        for &(n, spread) in &[(0usize, 1.0), (1, 1.0), (500, 2.0), (5000, 60.0), (20_000, 10.0)] {
            for volume in [Volume::SEMANTIC_KITTI, Volume::NUSCENES, Volume::SEMANTIC_POSS] {
                let cfg = VoxelConfig::new(0.2, volume).expect("valid");
                let pts: Vec<[f32; 3]> = (0..n)
                    .map(|_| {
                        let mut p = [0f32; 3];
                        for v in &mut p {
                            *v = rng.range_f64(-spread, spread) as f32;
                        }
                        p
                    })
                    .collect();
                // Few labels so that mixed voxels are common.
                let labels: Vec<u8> = (0..n).map(|_| rng.below(3) as u8 + 4).collect();
                let got = voxelize(&pts, &labels, &cfg).expect("valid input");
                assert_eq!(got, reference(&pts, &labels, &cfg), "n={n} spread={spread}");
                assert_eq!(got.counts.iter().sum::<u32>() as usize, n);
            }
        }
    }

    #[test]
    fn hand_computed_voxels_labels_and_clamping() {
        let cfg = VoxelConfig::paper(Dataset::SemanticKitti);
        assert_eq!(cfg.dims(), [500, 500, 30]);
        let pts = [
            [0.05, 0.05, 0.05],     // voxel (250, 250, 20)
            [0.15, 0.1, 0.15],      // same voxel, same label
            [-0.01, 0.05, 0.05],    // (249, 250, 20)
            [-0.1, 0.1, 0.1],       // (249, 250, 20), other label → IGNORE
            [80.0, -90.0, 10.0],    // clamped to (499, 0, 29)
            [50.0, 50.0, 2.0],      // on the upper faces: last voxel (499, 499, 29)
            [f32::NAN, 0.05, 0.05], // NaN x goes to x = 0
        ];
        let labels = [1, 1, 2, 3, 7, 8, 9];
        let v = voxelize(&pts, &labels, &cfg).expect("valid");
        assert_eq!(
            v.coords,
            vec![[0, 250, 20], [249, 250, 20], [250, 250, 20], [499, 0, 29], [499, 499, 29]]
        );
        assert_eq!(v.labels, vec![9, IGNORE, 1, 7, 8]);
        assert_eq!(v.counts, vec![1, 2, 2, 1, 1]);
        assert_eq!(v.point_to_voxel, vec![2, 2, 1, 1, 3, 4, 0]);
    }

    #[test]
    fn order_of_points_does_not_change_the_voxels() {
        let mut rng = SplitMix64::new(3);
        let cfg = VoxelConfig::paper(Dataset::NuScenes);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| [rng.range_f64(-5.0, 5.0) as f32, rng.range_f64(-5.0, 5.0) as f32, 0.0])
            .collect();
        let labels = vec![1u8; 3000];
        let a = voxelize(&pts, &labels, &cfg).expect("valid");
        let rev: Vec<_> = pts.iter().rev().copied().collect();
        let b = voxelize(&rev, &labels, &cfg).expect("valid");
        assert_eq!(a.coords, b.coords);
        assert_eq!(a.counts, b.counts);
        for i in 0..3000 {
            assert_eq!(a.point_to_voxel[i], b.point_to_voxel[2999 - i]);
        }
    }

    #[test]
    fn bad_configs_and_inputs_are_errors() {
        let e = VoxelConfig::new(0.0, Volume::SEMANTIC_KITTI).expect_err("zero size");
        assert!(e.to_string().contains("voxel size"), "{e}");
        let e = VoxelConfig::new(0.001, Volume::SEMANTIC_KITTI).expect_err("too many voxels");
        assert!(e.to_string().contains("100000"), "{e}");
        let flat = Volume { min: [0.0, 0.0, 1.0], max: [1.0, 1.0, 1.0] };
        assert!(VoxelConfig::new(0.2, flat).is_err());
        let cfg = VoxelConfig::paper(Dataset::SemanticPoss);
        let e = voxelize(&[[0.0; 3]; 2], &[1], &cfg).expect_err("lengths");
        assert!(e.to_string().contains("2 points but 1 labels"), "{e}");
    }

    #[test]
    fn radix_sort_is_a_stable_sort_by_the_high_word() {
        let mut rng = SplitMix64::new(8);
        for &(n, bits) in &[(0usize, 1u32), (1, 5), (1000, 3), (10_000, 25), (5000, 32)] {
            let mask = if bits == 32 { u64::from(u32::MAX) } else { (1u64 << bits) - 1 };
            let mut words: Vec<u64> =
                (0..n as u64).map(|i| ((rng.next_u64() & mask) << 32) | i).collect();
            let mut want = words.clone();
            want.sort_by_key(|&w| w >> 32);
            radix_sort_high(&mut words, bits);
            assert_eq!(words, want, "n={n} bits={bits}");
        }
    }
}
