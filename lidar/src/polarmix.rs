//! PolarMix (`shared/spec/method.md`, "Augmentations"): scene swap of an azimuth half-plane and
//! instance rotate-paste, in the paper's form and in the DGLSS-NL released code's form.
//!
//! Both scans are mixed in their sensor frames (azimuth is a sensor-frame notion); the caller then
//! applies scan A's geometric transform to the mixed view so it stays aligned with A's other views.

use std::f64::consts::{PI, TAU};

use super::augment::{Origin, Source, View, check_lengths};
use super::error::DataError;
use super::rng::SplitMix64;

/// Which PolarMix the strong view uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PolarMixVariant {
    /// As the paper describes it: instance classes 1..=6 (vehicles, pedestrians), a random
    /// half-plane swapped with probability 0.5, the mixed scan keeps every point.
    Paper,
    /// As the released code behaves: instance classes 0..=7 (the list applied to common labels
    /// also takes background and drivable-surface), the sector start is −π or +π with equal odds
    /// (the +π sector is empty, so a swap happens with probability 0.25, always of the half-plane
    /// (−π, 0)), and the mixed scan is resampled to A's point count.
    Released,
    /// A diagnostic, not a method: [`Paper`](Self::Paper), except that the caller picks the
    /// pasted points by the partner's clean labels (see [`polarmix_pasting`]); the pasted points
    /// keep the labels the run trains on.
    CleanPaste,
}

impl PolarMixVariant {
    /// Whether points of class `label` are rotate-pasted.
    pub fn is_instance(self, label: u8) -> bool {
        match self {
            PolarMixVariant::Paper | PolarMixVariant::CleanPaste => (1..=6).contains(&label),
            PolarMixVariant::Released => label <= 7,
        }
    }

    /// Whether the paste selects by the clean labels rather than the training labels.
    pub fn pastes_by_clean_label(self) -> bool {
        self == PolarMixVariant::CleanPaste
    }
}

/// The azimuth sector a scene swap replaces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sector {
    /// The half-plane of azimuths `a` with `(a − start) mod 2π < π` (paper: any orientation).
    Wrapped {
        /// Start azimuth in `[−π, π)`.
        start: f64,
    },
    /// The open interval `start < a < start + π` of azimuths `a ∈ (−π, π]`, without wrapping, as
    /// the released code tests it.
    Open {
        /// Start azimuth: −π or +π.
        start: f64,
    },
}

impl Sector {
    /// Whether a point lies in the sector (azimuth = atan2(y, x)).
    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        let a = f64::from(p[1]).atan2(f64::from(p[0]));
        match *self {
            Sector::Wrapped { start } => (a - start).rem_euclid(TAU) < PI,
            Sector::Open { start } => start < a && a < start + PI,
        }
    }
}

/// The random choices of one PolarMix call, returned for logging and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolarMixDraw {
    /// The swapped sector, or `None` when the swap coin said no.
    pub swap: Option<Sector>,
    /// The rotations of the second and third pasted copies, about z, radians.
    pub omegas: [f64; 2],
    /// Point count before the released variant's resampling.
    pub mixed_len: usize,
}

/// Mixes scan A (`a_points`, `a_labels`) with partner B.
///
/// Output order: A's points outside the swapped sector, B's points inside it, then B's
/// instance points three times (unrotated, rotated by ω1, by ω2 = ω1 + 2π/3, ω1 ~ U[0, 2π/3)). The
/// released variant then resamples to A's point count (without replacement when there are enough
/// points, keeping their order; otherwise every point plus draws with replacement).
pub fn polarmix(
    a_points: &[[f32; 3]],
    a_labels: &[u8],
    b_points: &[[f32; 3]],
    b_labels: &[u8],
    variant: PolarMixVariant,
    rng: &mut SplitMix64,
) -> Result<(View, PolarMixDraw), DataError> {
    polarmix_pasting(a_points, a_labels, b_points, b_labels, b_labels, variant, rng)
}

/// [`polarmix`], with B's instance points picked by `b_paste_by` (one label per B point) instead
/// of by `b_labels`; the pasted points still carry `b_labels`. The method pastes by the labels it
/// trains on (`b_paste_by = b_labels`); [`PolarMixVariant::CleanPaste`] passes the clean ones.
pub fn polarmix_pasting(
    a_points: &[[f32; 3]],
    a_labels: &[u8],
    b_points: &[[f32; 3]],
    b_labels: &[u8],
    b_paste_by: &[u8],
    variant: PolarMixVariant,
    rng: &mut SplitMix64,
) -> Result<(View, PolarMixDraw), DataError> {
    check_lengths(a_points, a_labels)?;
    check_lengths(b_points, b_labels)?;
    check_lengths(b_points, b_paste_by)?;
    // Draw everything up front, in a fixed order, so the draw does not depend on the data.
    let swap_coin = rng.chance(0.5);
    let swap = match variant {
        PolarMixVariant::Paper | PolarMixVariant::CleanPaste => {
            Sector::Wrapped { start: rng.range_f64(-PI, PI) }
        }
        PolarMixVariant::Released => Sector::Open { start: if rng.chance(0.5) { -PI } else { PI } },
    };
    let swap = swap_coin.then_some(swap);
    let w1 = rng.range_f64(0.0, TAU / 3.0);
    let omegas = [w1, w1 + TAU / 3.0];

    let mut out = View::default();
    let capacity = a_points.len() + 3 * b_points.len();
    out.points.reserve(capacity);
    out.labels.reserve(capacity);
    out.origin.reserve(capacity);
    let mut push = |p: [f32; 3], l: u8, source: Source, index: usize| {
        out.points.push(p);
        out.labels.push(l);
        out.origin.push(Origin { source, index: index as u32 });
    };
    for (i, (&p, &l)) in a_points.iter().zip(a_labels).enumerate() {
        if !swap.is_some_and(|s| s.contains(p)) {
            push(p, l, Source::Own, i);
        }
    }
    if let Some(s) = swap {
        for (i, (&p, &l)) in b_points.iter().zip(b_labels).enumerate() {
            if s.contains(p) {
                push(p, l, Source::Partner, i);
            }
        }
    }
    let instances: Vec<usize> =
        (0..b_points.len()).filter(|&i| variant.is_instance(b_paste_by[i])).collect();
    for (copy, angle) in [0.0, omegas[0], omegas[1]].into_iter().enumerate() {
        let (s, c) = angle.sin_cos();
        let (s, c) = (s as f32, c as f32);
        for &i in &instances {
            let [x, y, z] = b_points[i];
            let p = if copy == 0 { [x, y, z] } else { [c * x - s * y, s * x + c * y, z] };
            push(p, b_labels[i], Source::Pasted(copy as u8), i);
        }
    }
    let mixed_len = out.len();
    if variant == PolarMixVariant::Released && mixed_len != a_points.len() && mixed_len > 0 {
        out = resample(out, a_points.len(), rng);
    }
    Ok((out, PolarMixDraw { swap, omegas, mixed_len }))
}

/// Resamples a view to `n` points: a uniformly random subset kept in order when it has at least
/// `n` points, else every point followed by `n − len` draws with replacement.
fn resample(view: View, n: usize, rng: &mut SplitMix64) -> View {
    let m = view.len();
    let pick: Vec<usize> = if m >= n {
        // Partial Fisher–Yates: the first n of a shuffled 0..m, then sorted to keep the order.
        let mut idx: Vec<usize> = (0..m).collect();
        for i in 0..n {
            let j = i + rng.below((m - i) as u64) as usize;
            idx.swap(i, j);
        }
        idx.truncate(n);
        idx.sort_unstable();
        idx
    } else {
        (0..m).chain((m..n).map(|_| rng.below(m as u64) as usize)).collect()
    };
    View {
        points: pick.iter().map(|&i| view.points[i]).collect(),
        labels: pick.iter().map(|&i| view.labels[i]).collect(),
        origin: pick.iter().map(|&i| view.origin[i]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random scan: points on a disc of radius 1..40 m, labels 0..=10.
    fn scan(rng: &mut SplitMix64, n: usize) -> (Vec<[f32; 3]>, Vec<u8>) {
        let pts = (0..n)
            .map(|_| {
                let a = rng.range_f64(-PI, PI);
                let r = rng.range_f64(1.0, 40.0);
                [(r * a.cos()) as f32, (r * a.sin()) as f32, rng.range_f64(-2.0, 1.0) as f32]
            })
            .collect();
        let labels = (0..n).map(|_| rng.below(11) as u8).collect();
        (pts, labels)
    }

    /// Checks every property of one output against its inputs; returns whether a swap removed or
    /// added points.
    fn check(
        a: &(Vec<[f32; 3]>, Vec<u8>),
        b: &(Vec<[f32; 3]>, Vec<u8>),
        variant: PolarMixVariant,
        view: &View,
        draw: &PolarMixDraw,
    ) {
        assert_eq!(view.points.len(), view.labels.len());
        assert_eq!(view.points.len(), view.origin.len());
        let in_sector = |p: [f32; 3]| draw.swap.is_some_and(|s| s.contains(p));
        let n_inst = b.1.iter().filter(|&&l| variant.is_instance(l)).count();
        let want_mixed = a.0.iter().filter(|&&p| !in_sector(p)).count()
            + b.0.iter().filter(|&&p| in_sector(p)).count()
            + 3 * n_inst;
        assert_eq!(draw.mixed_len, want_mixed);
        match variant {
            PolarMixVariant::Paper | PolarMixVariant::CleanPaste => {
                assert_eq!(view.len(), want_mixed)
            }
            PolarMixVariant::Released => assert_eq!(view.len(), a.0.len()),
        }
        assert!((0.0..TAU / 3.0).contains(&draw.omegas[0]));
        assert!((draw.omegas[1] - draw.omegas[0] - TAU / 3.0).abs() < 1e-12);
        for (k, o) in view.origin.iter().enumerate() {
            let i = o.index as usize;
            let (p, l) = (view.points[k], view.labels[k]);
            match o.source {
                Source::Own => {
                    assert!(!in_sector(p), "A point {i} inside the swapped sector");
                    assert_eq!((p, l), (a.0[i], a.1[i]));
                }
                Source::Partner => {
                    assert!(in_sector(p), "B point {i} outside the swapped sector");
                    assert_eq!((p, l), (b.0[i], b.1[i]));
                }
                Source::Pasted(copy) => {
                    assert!(variant.is_instance(l), "pasted class {l}");
                    assert_eq!(l, b.1[i]);
                    let q = b.0[i];
                    assert_eq!(p[2], q[2]);
                    if copy == 0 {
                        assert_eq!(p, q);
                    } else {
                        // Rotation about z: same radius, azimuth advanced by ω.
                        let w = draw.omegas[usize::from(copy) - 1];
                        let r = |v: [f32; 3]| f64::from(v[0].hypot(v[1]));
                        assert!((r(p) - r(q)).abs() < 1e-4);
                        let ap = f64::from(p[1]).atan2(f64::from(p[0]));
                        let aq = f64::from(q[1]).atan2(f64::from(q[0]));
                        let d = (ap - aq - w).rem_euclid(TAU);
                        assert!(d.min(TAU - d) < 1e-4, "copy {copy} turned by {}", ap - aq);
                    }
                }
            }
        }
    }

    fn swap_rate(variant: PolarMixVariant, p: f64) {
        let mut rng = SplitMix64::new(17);
        let a = scan(&mut rng, 300);
        let b = scan(&mut rng, 300);
        let n = 3000u32;
        let mut swapped = 0u32;
        for t in 0..n {
            let (view, draw) =
                polarmix(&a.0, &a.1, &b.0, &b.1, variant, &mut rng).expect("valid input");
            if t < 300 {
                check(&a, &b, variant, &view, &draw);
            }
            // A swap is effective when B's scene points come in (a half plane of 300 uniform
            // points is never empty in practice: probability 2^-300).
            let before_resample_has_b =
                draw.swap.is_some_and(|s| b.0.iter().any(|&q| s.contains(q)));
            if before_resample_has_b {
                swapped += 1;
            }
        }
        let sigma = (f64::from(n) * p * (1.0 - p)).sqrt();
        let dev = (f64::from(swapped) - f64::from(n) * p).abs();
        assert!(dev < 4.0 * sigma, "{variant:?}: {swapped}/{n} swaps, expected p = {p}");
    }

    #[test]
    fn paper_swaps_half_the_time_and_keeps_every_property() {
        swap_rate(PolarMixVariant::Paper, 0.5);
    }

    #[test]
    fn released_swaps_a_quarter_of_the_time_and_keeps_every_property() {
        swap_rate(PolarMixVariant::Released, 0.25);
    }

    #[test]
    fn paper_sector_start_is_uniform_over_orientations() {
        // Every orientation of the half plane occurs: the start azimuth is uniform on [−π, π).
        let mut rng = SplitMix64::new(4);
        let mut bins = [0u32; 8];
        let mut swaps = 0u32;
        for _ in 0..8000 {
            let (_, draw) = polarmix(&[], &[], &[], &[], PolarMixVariant::Paper, &mut rng)
                .expect("empty is valid");
            if let Some(Sector::Wrapped { start }) = draw.swap {
                assert!((-PI..PI).contains(&start));
                bins[((start + PI) / TAU * 8.0) as usize] += 1;
                swaps += 1;
            }
        }
        let e = f64::from(swaps) / 8.0;
        let chi2: f64 = bins.iter().map(|&c| (f64::from(c) - e).powi(2) / e).sum();
        // 7 degrees of freedom at p = 0.001.
        assert!(chi2 < 24.322, "{bins:?}");
    }

    #[test]
    fn strong_view_grows_by_three_copies_of_the_instances() {
        // Hand-built: A has 2 points, B has one car, one pedestrian and one road point.
        let a = (vec![[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], vec![7, 9]);
        let b = (vec![[0.0, 2.0, 0.5], [0.0, -2.0, 0.5], [3.0, 3.0, 0.0]], vec![1, 6, 7]);
        let mut rng = SplitMix64::new(0);
        for _ in 0..50 {
            let (view, draw) =
                polarmix(&a.0, &a.1, &b.0, &b.1, PolarMixVariant::Paper, &mut rng).expect("valid");
            check(&a, &b, PolarMixVariant::Paper, &view, &draw);
            let pasted =
                view.origin.iter().filter(|o| matches!(o.source, Source::Pasted(_))).count();
            assert_eq!(pasted, 6, "two instance points, three copies each");
            if draw.swap.is_none() {
                assert_eq!(view.len(), 2 + 6);
            }
        }
    }

    #[test]
    fn released_resamples_to_the_original_count_both_ways() {
        let mut rng = SplitMix64::new(5);
        // B full of instances: the mix grows, then shrinks back to |A| without repeats.
        let a = scan(&mut rng, 100);
        let b = (a.0.clone(), vec![1u8; 100]);
        let (view, draw) =
            polarmix(&a.0, &a.1, &b.0, &b.1, PolarMixVariant::Released, &mut rng).expect("valid");
        assert!(draw.mixed_len > 100);
        assert_eq!(view.len(), 100);
        let mut seen: Vec<_> = view.origin.clone();
        seen.sort_by_key(|o| (format!("{:?}", o.source), o.index));
        seen.dedup();
        assert_eq!(seen.len(), 100, "resampling down repeats points");
        // B of background only but all in the swapped half: A may shrink, then is padded.
        let mut rng = SplitMix64::new(6);
        let a = scan(&mut rng, 100);
        let b = (vec![[-1.0, -1.0, 0.0]; 5], vec![9u8; 5]);
        for _ in 0..20 {
            let (view, draw) =
                polarmix(&a.0, &a.1, &b.0, &b.1, PolarMixVariant::Released, &mut rng)
                    .expect("valid");
            check(&a, &b, PolarMixVariant::Released, &view, &draw);
        }
    }

    #[test]
    fn clean_paste_picks_by_the_clean_label_and_keeps_the_training_label() {
        let mut rng = SplitMix64::new(9);
        let a = scan(&mut rng, 200);
        let (b_points, clean) = scan(&mut rng, 200);
        // "Noisy" labels: every class moved one on, so the two selections differ.
        let noisy: Vec<u8> = clean.iter().map(|&l| if l == 0 { 0 } else { l % 10 + 1 }).collect();
        let variant = PolarMixVariant::CleanPaste;
        let (view, draw) = polarmix_pasting(
            &a.0,
            &a.1,
            &b_points,
            &noisy,
            &clean,
            variant,
            &mut SplitMix64::new(3),
        )
        .expect("valid");
        let (paper, paper_draw) = polarmix(
            &a.0,
            &a.1,
            &b_points,
            &noisy,
            PolarMixVariant::Paper,
            &mut SplitMix64::new(3),
        )
        .expect("valid");
        assert_eq!(
            (draw.swap, draw.omegas),
            (paper_draw.swap, paper_draw.omegas),
            "the same draws as the paper's PolarMix"
        );
        let is_pasted = |o: &Origin| matches!(o.source, Source::Pasted(_));
        let kept = view.origin.iter().take_while(|o| !is_pasted(o)).count();
        let paper_kept = paper.origin.iter().take_while(|o| !is_pasted(o)).count();
        assert_eq!(view.points[..kept], paper.points[..paper_kept], "the same swap");
        let want: Vec<usize> =
            (0..clean.len()).filter(|&i| variant.is_instance(clean[i])).collect();
        let pasted: Vec<(usize, u8)> = view.origin[kept..]
            .iter()
            .zip(&view.labels[kept..])
            .map(|(o, &l)| {
                assert!(is_pasted(o));
                (o.index as usize, l)
            })
            .collect();
        assert_eq!(pasted.len(), 3 * want.len());
        for (copy, chunk) in pasted.chunks(want.len()).enumerate() {
            let got: Vec<usize> = chunk.iter().map(|&(i, _)| i).collect();
            assert_eq!(got, want, "copy {copy} pastes the clean instances");
            assert!(chunk.iter().all(|&(i, l)| l == noisy[i]), "copy {copy} keeps the noisy label");
        }
        assert!(
            pasted.iter().any(|&(_, l)| !variant.is_instance(l)),
            "some pasted point carries a non-instance training label"
        );
        let e = polarmix_pasting(&a.0, &a.1, &b_points, &noisy, &clean[1..], variant, &mut rng)
            .expect_err("one paste label short");
        assert!(e.to_string().contains("200 points but 199 labels"), "{e}");
    }

    #[test]
    fn mismatched_lengths_are_an_error() {
        let mut rng = SplitMix64::new(0);
        let e = polarmix(&[[0.0; 3]], &[], &[], &[], PolarMixVariant::Paper, &mut rng)
            .expect_err("1 point, 0 labels");
        assert!(e.to_string().contains("1 points but 0 labels"), "{e}");
    }
}
