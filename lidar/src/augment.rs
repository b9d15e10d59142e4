//! Training augmentations (`shared/spec/method.md`, "Augmentations"): the geometric transform
//! (yaw, flip, scale) and the DGLSS sparsity augmentation (drop whole beams), plus the [`View`]
//! type every augmentation returns: points, labels and where each point came from.
//!
//! All randomness comes from an explicit [`SplitMix64`] argument; the functions are otherwise
//! pure. PolarMix lives in [`super::polarmix`].

use std::f64::consts::TAU;

use super::error::DataError;
use super::rng::SplitMix64;

/// Which input scan an augmented point comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Source {
    /// The scan being augmented ("A").
    Own,
    /// The partner scan's points swapped in by a PolarMix scene swap ("B").
    Partner,
    /// A partner instance point pasted by PolarMix: copy 0 unrotated, 1 rotated by ω1, 2 by ω2.
    Pasted(u8),
}

/// Where one point of a [`View`] came from: its source scan and its index there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Origin {
    /// The source scan.
    pub source: Source,
    /// The point's index in that scan.
    pub index: u32,
}

/// An augmented point set. `points`, `labels` and `origin` have the same length, and each point's
/// label is the label of the input point named by its origin.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct View {
    /// Coordinates in metres.
    pub points: Vec<[f32; 3]>,
    /// Labels (noisy ones, for training).
    pub labels: Vec<u8>,
    /// Origin of each point.
    pub origin: Vec<Origin>,
}

impl View {
    /// The identity view of a scan's points and labels.
    pub fn of(points: &[[f32; 3]], labels: &[u8]) -> Result<Self, DataError> {
        check_lengths(points, labels)?;
        Ok(View {
            points: points.to_vec(),
            labels: labels.to_vec(),
            origin: (0..points.len() as u32)
                .map(|index| Origin { source: Source::Own, index })
                .collect(),
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the view has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Fails unless a point list and its label list have the same length.
pub(crate) fn check_lengths(points: &[[f32; 3]], labels: &[u8]) -> Result<(), DataError> {
    if points.len() != labels.len() {
        return Err(DataError::invalid(
            "augmentation input",
            format!("{} points but {} labels", points.len(), labels.len()),
        ));
    }
    Ok(())
}

/// One of the four flips of the geometric augmentation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Flip {
    /// No flip.
    None,
    /// x → −x.
    X,
    /// y → −y.
    Y,
    /// x → −x and y → −y.
    Both,
}

/// One draw of the geometric augmentation. Applied as rotate (yaw about z), then flip, then
/// scale; the same value is applied to a scan, its sparse copy and its PolarMix view, so their
/// voxels stay aligned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoTransform {
    /// Rotation about z in radians, in `[0, 2π)`.
    pub yaw: f64,
    /// The flip.
    pub flip: Flip,
    /// Uniform scale factor, in `[0.95, 1.05)`.
    pub scale: f64,
}

impl GeoTransform {
    /// The transform that changes nothing.
    pub const IDENTITY: GeoTransform = GeoTransform { yaw: 0.0, flip: Flip::None, scale: 1.0 };

    /// Draws yaw ~ U[0, 2π), a flip uniformly from the four, scale ~ U[0.95, 1.05).
    pub fn sample(rng: &mut SplitMix64) -> Self {
        let yaw = rng.range_f64(0.0, TAU);
        let flip = match rng.below(4) {
            0 => Flip::None,
            1 => Flip::X,
            2 => Flip::Y,
            _ => Flip::Both,
        };
        let scale = rng.range_f64(0.95, 1.05);
        GeoTransform { yaw, flip, scale }
    }

    /// The transform as a 3×3 matrix (row-major) acting on column vectors.
    pub fn matrix(&self) -> [[f32; 3]; 3] {
        let (s, c) = self.yaw.sin_cos();
        let (fx, fy) = match self.flip {
            Flip::None => (1.0, 1.0),
            Flip::X => (-1.0, 1.0),
            Flip::Y => (1.0, -1.0),
            Flip::Both => (-1.0, -1.0),
        };
        let k = self.scale;
        [
            [(k * fx * c) as f32, (-k * fx * s) as f32, 0.0],
            [(k * fy * s) as f32, (k * fy * c) as f32, 0.0],
            [0.0, 0.0, k as f32],
        ]
    }

    /// Applies the transform to every point in place.
    pub fn apply(&self, points: &mut [[f32; 3]]) {
        let m = self.matrix();
        for p in points {
            let [x, y, z] = *p;
            *p = [m[0][0] * x + m[0][1] * y, m[1][0] * x + m[1][1] * y, m[2][2] * z];
        }
    }
}

/// A spinning sensor's beams, evenly spaced in pitch over its vertical field of view, as the
/// DGLSS sparsity augmentation models them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamModel {
    /// Number of beams (range-view rows).
    pub rows: u32,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up_deg: f32,
    /// Lower edge of the vertical field of view, degrees.
    pub fov_down_deg: f32,
}

impl BeamModel {
    /// SemanticKITTI's HDL-64E as DGLSS projects it: 64 rows over [−23.6°, 3.2°].
    pub const SEMANTIC_KITTI: BeamModel =
        BeamModel { rows: 64, fov_up_deg: 3.2, fov_down_deg: -23.6 };

    /// Checks rows ≥ 1 and a non-empty field of view.
    pub fn validate(&self) -> Result<(), DataError> {
        let ordered =
            self.fov_up_deg.partial_cmp(&self.fov_down_deg) == Some(std::cmp::Ordering::Greater);
        if self.rows == 0 || !ordered {
            return Err(DataError::invalid(
                "beam model",
                format!(
                    "{} rows over [{}°, {}°]: need at least one row and up > down",
                    self.rows, self.fov_down_deg, self.fov_up_deg
                ),
            ));
        }
        Ok(())
    }

    /// The row of a point: row 0 is the top beam. Points above or below the field of view fall in
    /// the first or last row, so every point belongs to some beam.
    #[inline]
    pub fn row(&self, p: [f32; 3]) -> u32 {
        let pitch = p[2].atan2(p[0].hypot(p[1])).to_degrees();
        let t = (self.fov_up_deg - pitch) / (self.fov_up_deg - self.fov_down_deg);
        // Truncation equals the floor once negatives are clamped to row 0; NaN saturates to 0.
        ((t * self.rows as f32).max(0.0) as u32).min(self.rows - 1)
    }
}

/// The DGLSS sparsity augmentation's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sparsity {
    /// The source sensor's beams.
    pub beams: BeamModel,
    /// Smallest fraction of rows kept (0.3 in DGLSS).
    pub min_fraction: f64,
    /// Largest fraction of rows kept (0.7 in DGLSS).
    pub max_fraction: f64,
}

impl Sparsity {
    /// DGLSS on SemanticKITTI: 64 rows, keep 30% to 70% of them (19..=44 rows).
    pub const SEMANTIC_KITTI: Sparsity =
        Sparsity { beams: BeamModel::SEMANTIC_KITTI, min_fraction: 0.3, max_fraction: 0.7 };

    /// The inclusive range of kept-row counts: `floor(min·rows)..=floor(max·rows)`, at least 1
    /// (19..=44 for 64 rows, as DGLSS states it).
    pub fn row_counts(&self) -> (u32, u32) {
        let r = f64::from(self.beams.rows);
        let lo = ((self.min_fraction * r).floor() as u32).max(1);
        let hi = ((self.max_fraction * r).floor() as u32).clamp(lo, self.beams.rows);
        (lo, hi)
    }

    /// Checks the beam model and `0 ≤ min ≤ max ≤ 1`.
    pub fn validate(&self) -> Result<(), DataError> {
        self.beams.validate()?;
        let ok = (0.0..=1.0).contains(&self.min_fraction)
            && (0.0..=1.0).contains(&self.max_fraction)
            && self.min_fraction <= self.max_fraction;
        if !ok {
            return Err(DataError::invalid(
                "sparsity fractions",
                format!(
                    "kept-row fractions [{}, {}] must satisfy 0 ≤ min ≤ max ≤ 1",
                    self.min_fraction, self.max_fraction
                ),
            ));
        }
        Ok(())
    }

    /// Draws which rows to keep: a count uniform in [`Sparsity::row_counts`], then a uniformly
    /// random subset of that size. `mask[r]` is true for kept row `r`.
    pub fn sample_rows(&self, rng: &mut SplitMix64) -> Vec<bool> {
        let (lo, hi) = self.row_counts();
        let keep = rng.range_inclusive(u64::from(lo), u64::from(hi)) as usize;
        let mut rows: Vec<u32> = (0..self.beams.rows).collect();
        rng.shuffle(&mut rows);
        let mut mask = vec![false; self.beams.rows as usize];
        for &r in &rows[..keep] {
            mask[r as usize] = true;
        }
        mask
    }

    /// The sparse copy of a view: the points whose beam row is kept by `mask`, in their order.
    /// Rows are computed from the coordinates as given, so call it before the geometric transform
    /// (pitch is invariant to yaw, flip and uniform scale anyway).
    pub fn sparse_copy(&self, view: &View, mask: &[bool]) -> View {
        let mut out = View::default();
        for (i, &p) in view.points.iter().enumerate() {
            let row = self.beams.row(p) as usize;
            if mask.get(row).copied().unwrap_or(false) {
                out.points.push(p);
                out.labels.push(view.labels[i]);
                out.origin.push(view.origin[i]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point on beam `row` (pitch at the row's centre) at azimuth `az` and range `r`.
    fn on_row(b: &BeamModel, row: u32, az: f32, r: f32) -> [f32; 3] {
        let step = (b.fov_up_deg - b.fov_down_deg) / b.rows as f32;
        let pitch = (b.fov_up_deg - (row as f32 + 0.5) * step).to_radians();
        [r * pitch.cos() * az.cos(), r * pitch.cos() * az.sin(), r * pitch.sin()]
    }

    fn close(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
        a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn transform_draws_stay_in_range_and_cover_all_flips() {
        let mut rng = SplitMix64::new(1);
        let mut flips = [0u32; 4];
        for _ in 0..4000 {
            let t = GeoTransform::sample(&mut rng);
            assert!((0.0..TAU).contains(&t.yaw));
            assert!((0.95..1.05).contains(&t.scale));
            let k = match t.flip {
                Flip::None => 0,
                Flip::X => 1,
                Flip::Y => 2,
                Flip::Both => 3,
            };
            flips[k] += 1;
        }
        // Each flip has p = 1/4: 1000 ± 4.4σ (σ ≈ 27.4).
        assert!(flips.iter().all(|&f| (880..=1120).contains(&f)), "{flips:?}");
    }

    #[test]
    fn transform_matches_hand_computed_values() {
        let mut p = [[1.0f32, 0.0, 2.0], [0.0, 1.0, -1.0]];
        let t = GeoTransform { yaw: std::f64::consts::FRAC_PI_2, flip: Flip::X, scale: 2.0 };
        t.apply(&mut p);
        // (1,0) rotates to (0,1), flip x keeps it, scale 2 → (0,2); z doubles.
        assert!(close(p[0], [0.0, 2.0, 4.0], 1e-6), "{:?}", p[0]);
        // (0,1) rotates to (−1,0), flip x → (1,0), scale → (2,0).
        assert!(close(p[1], [2.0, 0.0, -2.0], 1e-6), "{:?}", p[1]);
        // Rotation and flip preserve distances up to the scale factor.
        let t = GeoTransform { yaw: 1.234, flip: Flip::Both, scale: 0.97 };
        let mut q = [[3.0f32, -4.0, 1.0]];
        t.apply(&mut q);
        let r = (q[0][0].powi(2) + q[0][1].powi(2)).sqrt();
        assert!((r - 5.0 * 0.97).abs() < 1e-5);
    }

    #[test]
    fn one_transform_keeps_a_scan_and_its_sparse_copy_aligned() {
        let mut rng = SplitMix64::new(9);
        let sp = Sparsity::SEMANTIC_KITTI;
        let pts: Vec<[f32; 3]> = (0..2000)
            .map(|i| on_row(&sp.beams, i % 64, i as f32 * 0.01, 5.0 + (i % 7) as f32))
            .collect();
        let labels: Vec<u8> = (0..2000).map(|i| (i % 10) as u8 + 1).collect();
        let full = View::of(&pts, &labels).expect("same lengths");
        let mask = sp.sample_rows(&mut rng);
        let mut sparse = sp.sparse_copy(&full, &mask);
        let mut full = full;
        let t = GeoTransform::sample(&mut rng);
        t.apply(&mut full.points);
        t.apply(&mut sparse.points);
        for (k, o) in sparse.origin.iter().enumerate() {
            assert_eq!(sparse.points[k], full.points[o.index as usize]);
            assert_eq!(sparse.labels[k], full.labels[o.index as usize]);
        }
    }

    #[test]
    fn rows_of_hand_placed_points() {
        let b = BeamModel::SEMANTIC_KITTI;
        for row in 0..64 {
            assert_eq!(b.row(on_row(&b, row, 0.3, 10.0)), row);
        }
        // Above and below the field of view clamp to the edge rows.
        assert_eq!(b.row([10.0, 0.0, 5.0]), 0);
        assert_eq!(b.row([1.0, 0.0, -5.0]), 63);
    }

    #[test]
    fn kept_rows_are_a_uniform_count_in_19_to_44_and_whole_beams() {
        let sp = Sparsity::SEMANTIC_KITTI;
        assert_eq!(sp.row_counts(), (19, 44));
        let mut rng = SplitMix64::new(2);
        let pts: Vec<[f32; 3]> =
            (0..6400).map(|i| on_row(&sp.beams, i % 64, (i / 64) as f32 * 0.06, 12.0)).collect();
        let labels: Vec<u8> = (0..6400).map(|i| (i % 10) as u8 + 1).collect();
        let view = View::of(&pts, &labels).expect("same lengths");
        let mut seen = [0u32; 65];
        let draws = 2600;
        for draw in 0..draws {
            let mask = sp.sample_rows(&mut rng);
            let kept = mask.iter().filter(|&&k| k).count();
            seen[kept] += 1;
            let frac = kept as f64 / 64.0;
            // 19/64 = 0.297: the lower bound is 30% rounded down to whole beams.
            assert!((19.0 / 64.0..=0.7).contains(&frac), "kept fraction {frac}");
            if draw >= 100 {
                continue;
            }
            let sparse = sp.sparse_copy(&view, &mask);
            // Every point of a kept row survives, no point of a dropped row does.
            assert_eq!(sparse.len(), kept * 100);
            for (k, o) in sparse.origin.iter().enumerate() {
                assert!(mask[(o.index % 64) as usize]);
                assert_eq!(sparse.labels[k], labels[o.index as usize]);
                assert_eq!(sparse.points[k], pts[o.index as usize]);
            }
        }
        // The count is uniform over the 26 values: 100 expected each; a 5σ band (σ ≈ 9.8).
        for (n, &c) in seen.iter().enumerate() {
            if (19..=44).contains(&n) {
                assert!((51..=149).contains(&c), "count {n} drawn {c} times");
            } else {
                assert_eq!(c, 0, "count {n} outside 19..=44");
            }
        }
    }

    #[test]
    fn bad_parameters_are_reported() {
        let mut sp = Sparsity::SEMANTIC_KITTI;
        sp.min_fraction = 0.8;
        let e = sp.validate().expect_err("min > max");
        assert!(e.to_string().contains("0.8"), "{e}");
        let b = BeamModel { rows: 0, ..BeamModel::SEMANTIC_KITTI };
        assert!(b.validate().is_err());
        let e = View::of(&[[0.0; 3]; 3], &[1, 2]).expect_err("lengths");
        assert!(e.to_string().contains("3 points but 2 labels"), "{e}");
    }
}
