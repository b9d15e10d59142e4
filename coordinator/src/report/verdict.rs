//! What a tested claim is, pure data and its table: [`Claim`]s of [`Comparison`]s "A > B"
//! with their [`Verdict`]s, as [`super::claims`] finds them and every view shows them. Apart
//! from the finding of them so that the report's data model can hold them.

use serde::Serialize;

use super::stats::{Welch, mean_std, welch};

/// A test's or a claim's outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The 95 % interval of the difference is above 0 (every comparison, for a claim).
    Holds,
    /// The interval is below 0 (some comparison, for a claim).
    DoesNotHold,
    /// The interval contains 0, or a row has fewer than two seeds.
    Inconclusive,
}

impl Verdict {
    /// How the report writes it.
    #[must_use]
    pub const fn text(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::DoesNotHold => "does not hold",
            Verdict::Inconclusive => "inconclusive",
        }
    }

    /// The claim's verdict from its comparisons'.
    pub(super) fn all(tests: &[Comparison]) -> Verdict {
        if tests.iter().any(|t| t.verdict == Verdict::DoesNotHold) {
            Verdict::DoesNotHold
        } else if !tests.is_empty() && tests.iter().all(|t| t.verdict == Verdict::Holds) {
            Verdict::Holds
        } else {
            Verdict::Inconclusive
        }
    }
}

/// One side of a comparison: a row's per-seed values.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Side {
    /// The row, as the report names it.
    pub name: String,
    /// Per-seed values, in %.
    pub values: Vec<f64>,
    /// Their mean.
    pub mean: Option<f64>,
    /// Their sample standard deviation.
    pub std: Option<f64>,
}

impl Side {
    pub(super) fn new(name: String, values: Vec<f64>) -> Side {
        let (mean, std) = mean_std(&values);
        Side { name, values, mean, std }
    }
}

/// "A > B", tested.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// The side expected to be larger.
    pub a: Side,
    /// The other.
    pub b: Side,
    /// Welch's test of a − b; `None` below two seeds on a side.
    pub welch: Option<Welch>,
    /// Its outcome.
    pub verdict: Verdict,
}

impl Comparison {
    pub(super) fn new(a: Side, b: Side) -> Comparison {
        let welch = welch(&a.values, &b.values);
        let verdict = match welch {
            Some(w) if w.ci95.0 > 0.0 => Verdict::Holds,
            Some(w) if w.ci95.1 < 0.0 => Verdict::DoesNotHold,
            _ => Verdict::Inconclusive,
        };
        Comparison { a, b, welch, verdict }
    }
}

/// One of the paper's findings, tested on this sweep.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Claim {
    /// The finding, as the paper states it.
    pub finding: &'static str,
    /// Where the paper shows it.
    pub source: &'static str,
    /// What is compared.
    pub metric: &'static str,
    /// The outcome.
    pub verdict: Verdict,
    /// The comparisons.
    pub tests: Vec<Comparison>,
    /// Where the sweep's rows differ in more than the recipe (model, steps, data...): the
    /// settings of the rows this claim was tested among (`model.width 0.5, ...`), else empty.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub setting: String,
}

impl Claim {
    /// `finding (source; metric)`, with the setting where there is one.
    #[must_use]
    pub fn title(&self) -> String {
        let mut out = format!("{} ({}; {})", self.finding, self.source, self.metric);
        if !self.setting.is_empty() {
            out += &format!(", among the rows with {}", self.setting);
        }
        out
    }
}

/// How the claims were tested, for every view.
pub const METHOD_NOTE: &str = "Each comparison is Welch's two-sample t-test on the per-seed \
    values (Welch–Satterthwaite degrees of freedom): it holds when the 95 % confidence interval \
    of the difference lies above 0, does not hold when it lies below 0, and is inconclusive \
    otherwise or with fewer than two seeds on a side. A claim holds when all its comparisons \
    hold and does not hold when any does not. Each comparison is at 95 % on its own (no \
    correction for the number of comparisons). These are the synthetic domains unless the \
    sweep's targets are real datasets.";

/// The claims as a table: one row per comparison, the claim and its verdict on its first row.
#[must_use]
pub fn grid(claims: &[Claim]) -> (Vec<String>, Vec<Vec<String>>) {
    let header =
        ["claim", "verdict", "expected", "A (expected larger)", "B", "A − B [95 % CI]", "p"]
            .map(String::from)
            .to_vec();
    let side = |s: &Side| match (s.mean, s.std) {
        (Some(m), Some(sd)) => format!("{m:.2} ± {sd:.2} (n {})", s.values.len()),
        (Some(m), None) => format!("{m:.2} (n {})", s.values.len()),
        _ => "–".to_string(),
    };
    let mut rows = Vec::new();
    for c in claims {
        for (i, t) in c.tests.iter().enumerate() {
            let (claim, verdict) = if i == 0 {
                (c.title(), c.verdict.text().to_string())
            } else {
                (String::new(), String::new())
            };
            let (diff, p) = match t.welch {
                Some(w) => (
                    format!("{:+.2} [{:+.2}, {:+.2}]", w.diff, w.ci95.0, w.ci95.1),
                    format!("{:.3}", w.p),
                ),
                None => match (t.a.mean, t.b.mean) {
                    (Some(a), Some(b)) => (format!("{:+.2} (no interval)", a - b), "–".into()),
                    _ => ("–".into(), "–".into()),
                },
            };
            rows.push(vec![
                claim,
                verdict,
                format!("{} > {}: {}", t.a.name, t.b.name, t.verdict.text()),
                side(&t.a),
                side(&t.b),
                diff,
                p,
            ]);
        }
    }
    (header, rows)
}
