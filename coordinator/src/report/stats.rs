//! The statistics of the claims section, pure: Welch's two-sample t-test with the
//! Welch–Satterthwaite degrees of freedom, its two-sided p-value and the 95 % confidence interval
//! of the difference of means, from Student's t distribution (the regularised incomplete beta
//! function by its continued fraction, and ln Γ by Lanczos' approximation).

/// Mean and sample standard deviation (n − 1 in the denominator; `None` below two values).
#[must_use]
pub fn mean_std(values: &[f64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.len() > 1)
        .then(|| (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt());
    (Some(mean), std)
}

/// Welch's test of two samples' means.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Welch {
    /// `mean(a) − mean(b)`.
    pub diff: f64,
    /// Standard error of the difference, `sqrt(s_a²/n_a + s_b²/n_b)`.
    pub se: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// `diff / se`.
    pub t: f64,
    /// Two-sided p-value of "the means are equal".
    pub p: f64,
    /// The 95 % confidence interval of the difference, `diff ± t_{0.975, df} · se`.
    pub ci95: (f64, f64),
}

/// Welch's test of `a` against `b`; `None` unless each has at least two values.
#[must_use]
pub fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let (ma, va) = mean_var(a);
    let (mb, vb) = mean_var(b);
    let (qa, qb) = (va / a.len() as f64, vb / b.len() as f64);
    let diff = ma - mb;
    let se = (qa + qb).sqrt();
    if se == 0.0 {
        // No spread at all: the difference is what it is, exactly.
        let p = if diff == 0.0 { 1.0 } else { 0.0 };
        let t = if diff == 0.0 { 0.0 } else { diff.signum() * f64::INFINITY };
        let df = (a.len() + b.len() - 2) as f64;
        return Some(Welch { diff, se, df, t, p, ci95: (diff, diff) });
    }
    let df =
        (qa + qb).powi(2) / (qa * qa / (a.len() as f64 - 1.0) + qb * qb / (b.len() as f64 - 1.0));
    let t = diff / se;
    let p = 2.0 * student_t_sf(t.abs(), df);
    let half = student_t_quantile(0.975, df) * se;
    Some(Welch { diff, se, df, t, p, ci95: (diff - half, diff + half) })
}

/// Mean and sample variance (n − 1).
fn mean_var(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    (mean, var)
}

/// P(T > t) for Student's t with `df` degrees of freedom, t ≥ 0.
#[must_use]
pub fn student_t_sf(t: f64, df: f64) -> f64 {
    if t.is_infinite() {
        return 0.0;
    }
    0.5 * incomplete_beta(df / 2.0, 0.5, df / (df + t * t))
}

/// The `q`-quantile (0.5 < q < 1) of Student's t with `df` degrees of freedom, by bisection on
/// the survival function (monotone, so bisection cannot miss).
#[must_use]
pub fn student_t_quantile(q: f64, df: f64) -> f64 {
    let target = 1.0 - q;
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    while student_t_sf(hi, df) > target {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_sf(mid, df) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The regularised incomplete beta function I_x(a, b).
fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    // The continued fraction converges fast for x < (a + 1) / (a + b + 2); use the symmetry
    // I_x(a, b) = 1 − I_{1−x}(b, a) otherwise.
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// The continued fraction of the incomplete beta function, by the modified Lentz method.
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    d = if d.abs() < TINY { TINY } else { d };
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = f64::from(m);
        let m2 = 2.0 * m;
        // Even step.
        let num = m * (b - m) * x / ((a + m2 - 1.0) * (a + m2));
        d = 1.0 + num * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + num / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        h *= d * c;
        // Odd step.
        let num = -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1.0));
        d = 1.0 + num * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + num / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let step = d * c;
        h *= step;
        if (step - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, nine coefficients: about 15 significant digits).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = G[0];
    for (i, g) in G.iter().enumerate().skip(1) {
        sum += g / (x + i as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    #[test]
    fn ln_gamma_matches_known_values() {
        // Γ(1) = Γ(2) = 1, Γ(5) = 24, Γ(1/2) = √π.
        assert!(ln_gamma(1.0).abs() < 1e-13);
        assert!(ln_gamma(2.0).abs() < 1e-13);
        assert!(close(ln_gamma(5.0), 24f64.ln(), 1e-13));
        assert!(close(ln_gamma(0.5), std::f64::consts::PI.sqrt().ln(), 1e-13));
    }

    #[test]
    fn student_t_matches_its_closed_forms_and_tables() {
        // df = 1 is Cauchy: P(T > t) = 1/2 − atan(t)/π; df = 2: 1/2 − t / (2 sqrt(2 + t²)).
        for t in [0.0, 0.3, 1.0, 2.5, 10.0] {
            let cauchy = 0.5 - f64::atan(t) / std::f64::consts::PI;
            assert!(close(student_t_sf(t, 1.0), cauchy, 1e-12), "df 1, t {t}");
            let two = 0.5 - t / (2.0 * (2.0 + t * t).sqrt());
            assert!(close(student_t_sf(t, 2.0), two, 1e-12), "df 2, t {t}");
        }
        // The two-sided 95 % critical values of printed t tables.
        for (df, want) in [(1.0, 12.706), (2.0, 4.303), (4.0, 2.776), (10.0, 2.228), (30.0, 2.042)]
        {
            assert!((student_t_quantile(0.975, df) - want).abs() < 5e-4, "df {df}");
        }
    }

    #[test]
    fn welch_matches_scipy() {
        // scipy 1.17.1: r = scipy.stats.ttest_ind(a, b, equal_var=False), r.statistic, r.pvalue,
        // r.df and r.confidence_interval(0.95), for two pairs of samples.
        let cases = [
            (
                &[1.0, 2.0, 3.0, 4.0, 5.0][..],
                &[2.0, 4.0, 6.0, 8.0, 10.0][..],
                (-1.897_366_596_101_027_5, 0.107_531_194_930_627_28, 5.882_352_941_176_471),
                (-6.887_741_643_736_975, 0.887_741_643_736_975),
            ),
            (
                &[40.1, 41.3, 39.8][..],
                &[38.0, 38.9, 37.2][..],
                (3.523_670_835_596_799, 0.024_559_904_097_001_935, 3.981_065_088_757_397),
                (0.498_369_575_816_069_55, 4.234_963_757_517_25),
            ),
        ];
        for (a, b, (t, p, df), (lo, hi)) in cases {
            let w = welch(a, b).expect("two samples");
            assert!(close(w.t, t, 1e-12), "t {} vs {t}", w.t);
            assert!(close(w.df, df, 1e-12), "df {} vs {df}", w.df);
            assert!(close(w.p, p, 1e-10), "p {} vs {p}", w.p);
            assert!(close(w.ci95.0, lo, 1e-9) && close(w.ci95.1, hi, 1e-9), "{:?}", w.ci95);
        }
    }

    #[test]
    fn too_few_values_or_no_spread() {
        assert!(welch(&[1.0], &[2.0, 3.0]).is_none());
        let same = welch(&[2.0, 2.0], &[1.0, 1.0]).unwrap();
        assert_eq!((same.p, same.ci95), (0.0, (1.0, 1.0)));
        let equal = welch(&[2.0, 2.0], &[2.0, 2.0]).unwrap();
        assert_eq!((equal.p, equal.t), (1.0, 0.0));
    }
}
