//! The paper's findings as tests on a sweep's runs, pure: each claim the sweep has the runs for
//! becomes one or more comparisons "A > B" of per-seed AM (the mean of a run's mIoU over every
//! target, in %), each tested with Welch's t ([`super::stats::welch`]): it *holds* when the 95 %
//! confidence interval of mean(A) − mean(B) lies above 0, *does not hold* when it lies below 0,
//! and is *inconclusive* otherwise (including rows with fewer than two seeds). A claim holds when
//! every comparison does, does not hold when any does not, and is inconclusive otherwise. Each
//! comparison is at 95 % on its own: no correction for the number of comparisons is made, and the
//! report says so.

use std::collections::HashMap;

use evaluator::Confusion;
use protocol::run::{Branch, Method};
use protocol::{CheckpointKind, Id};

use super::model::{Collected, Group};
use super::paper::Recipe;
use super::verdict::{Claim, Comparison, Side, Verdict};
use crate::scheduler::Snapshot;

const AM: &str = "AM over all targets, % (per seed)";

/// Every claim this sweep has the runs for, in the paper's order. Rows are compared only with
/// rows of the same setting (every key outside the recipe): a sweep whose rows differ in, say,
/// the network gets the claims once per setting, each naming the keys that tell them apart.
#[must_use]
pub fn claims(c: &Collected, snapshot: &Snapshot) -> Vec<Claim> {
    let mut settings: Vec<&[(&'static str, String)]> = Vec::new();
    for g in &c.groups {
        if !settings.contains(&g.setting.as_slice()) {
            settings.push(&g.setting);
        }
    }
    let differing: Vec<usize> = match settings.first() {
        Some(first) => (0..first.len())
            .filter(|&k| settings.iter().any(|s| s.get(k) != first.get(k)))
            .collect(),
        None => Vec::new(),
    };
    let mut out = Vec::new();
    for setting in &settings {
        let within = Collected {
            groups: c.groups.iter().filter(|g| g.setting == *setting).cloned().collect(),
            ..c.clone()
        };
        let named: Vec<String> =
            differing.iter().map(|&k| format!("{} {}", setting[k].0, setting[k].1)).collect();
        for mut claim in claims_within(&within, snapshot) {
            claim.setting = named.join(", ");
            out.push(claim);
        }
    }
    out
}

/// The claims among rows of one setting.
fn claims_within(c: &Collected, snapshot: &Snapshot) -> Vec<Claim> {
    let mut out = Vec::new();
    let mut push = |finding, source, metric, tests: Vec<Comparison>| {
        if !tests.is_empty() {
            let verdict = Verdict::all(&tests);
            out.push(Claim { finding, source, metric, verdict, tests, setting: String::new() });
        }
    };
    let baseline = baseline_by_noise(c);
    push(
        "Noise lowers the DGLSS baseline monotonically",
        "Table I",
        AM,
        baseline.windows(2).map(|w| Comparison::new(side(c, w[0]), side(c, w[1]))).collect(),
    );
    let noises = noise_levels(c);
    let mut dune_tests = Vec::new();
    let mut tcl_tests = Vec::new();
    for &noise in &noises {
        let Some(dune) = published(c, Method::Dune, noise) else { continue };
        for method in [Method::Dglss, Method::Tcl, Method::Disc, Method::Npn] {
            if let Some(other) = published(c, method, noise) {
                dune_tests.push(Comparison::new(side(c, dune), side(c, other)));
            }
        }
    }
    for &noise in noises.iter().filter(|n| **n > 0.0) {
        if let (Some(base), Some(tcl)) =
            (published(c, Method::Dglss, noise), published(c, Method::Tcl, noise))
        {
            tcl_tests.push(Comparison::new(side(c, base), side(c, tcl)));
        }
    }
    push("DuNe is above every other method at each noise level", "Table II", AM, dune_tests);
    push("TCL is below the noisy DGLSS baseline", "Table II", AM, tcl_tests);
    push("Each component adds: PolarMix, NPN", "Table IV", AM, component_tests(c));
    push(
        "The strong branch is better at low noise (≤ 20 %), the weak one at high noise",
        "Table IV",
        AM,
        branch_tests(c),
    );
    let gaps = gap_values(c, snapshot);
    push(
        "The best-vs-final gap of the DGLSS baseline grows with noise",
        "Sec. IV (best checkpoints)",
        "AM of the best-validated checkpoint minus AM of the final one, points (per seed)",
        baseline
            .windows(2)
            .filter_map(|w| {
                let (low, high) = (gaps(w[0])?, gaps(w[1])?);
                Some(Comparison::new(
                    Side::new(format!("{} gap", name(c, w[1])), high),
                    Side::new(format!("{} gap", name(c, w[0])), low),
                ))
            })
            .collect(),
    );
    out
}

/// A row's name in the claims: its label, else its group values.
fn name(c: &Collected, g: &Group) -> String {
    if g.label.is_empty() {
        c.columns
            .iter()
            .zip(&g.values)
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    } else {
        g.label.clone()
    }
}

/// A row's per-seed AM over all targets (seeds missing a target are left out).
fn side(c: &Collected, g: &Group) -> Side {
    let values = g
        .runs
        .iter()
        .filter_map(|r| {
            let all: Option<Vec<f64>> =
                r.scores.iter().map(|s| s.as_ref().map(|s| s.miou)).collect();
            let all = all?;
            (!all.is_empty() && all.len() == c.targets.len())
                .then(|| 100.0 * all.iter().sum::<f64>() / all.len() as f64)
        })
        .collect();
    Side::new(name(c, g), values)
}

/// The row of `method` at `noise` in the paper's recipe (Table II's rows).
fn published(c: &Collected, method: Method, noise: f64) -> Option<&Group> {
    let r = Recipe::published(method, noise);
    c.groups.iter().find(|g| g.comparable && g.recipe.same(&r))
}

/// The plain DGLSS rows (no PolarMix, no NPN), by increasing symmetric noise.
fn baseline_by_noise(c: &Collected) -> Vec<&Group> {
    let mut rows: Vec<&Group> =
        noise_levels(c).into_iter().filter_map(|n| published(c, Method::Dglss, n)).collect();
    rows.dedup_by(|a, b| std::ptr::eq(*a, *b));
    rows
}

fn noise_levels(c: &Collected) -> Vec<f64> {
    let mut levels: Vec<f64> =
        c.groups.iter().filter(|g| g.comparable).map(|g| g.recipe.noise).collect();
    levels.sort_by(f64::total_cmp);
    levels.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    levels
}

/// Rows that differ from another row of the same method, noise and branch in PolarMix or NPN
/// alone: the one with the component against the one without.
fn component_tests(c: &Collected) -> Vec<Comparison> {
    let mut tests = Vec::new();
    for with in c.groups.iter().filter(|g| g.comparable) {
        for without in c.groups.iter().filter(|g| g.comparable) {
            let (w, o) = (&with.recipe, &without.recipe);
            let same_rest = w.method == o.method
                && (w.noise - o.noise).abs() < 1e-9
                && w.branch == o.branch
                && w.method != Method::Npn;
            let adds_polarmix = w.polarmix && !o.polarmix && w.npn == o.npn;
            let adds_npn = w.npn && !o.npn && w.polarmix == o.polarmix;
            if same_rest && (adds_polarmix || adds_npn) {
                tests.push(Comparison::new(side(c, with), side(c, without)));
            }
        }
    }
    tests
}

/// DuNe rows that differ in the branch alone: strong against weak at ≤ 20 % noise, weak
/// against strong above.
fn branch_tests(c: &Collected) -> Vec<Comparison> {
    let mut tests = Vec::new();
    for strong in c.groups.iter().filter(|g| g.comparable && g.recipe.branch == Branch::Strong) {
        let r = &strong.recipe;
        let weak = c.groups.iter().find(|g| {
            g.comparable
                && g.recipe.branch == Branch::Weak
                && g.recipe.method == r.method
                && (g.recipe.noise - r.noise).abs() < 1e-9
                && g.recipe.polarmix == r.polarmix
                && g.recipe.npn == r.npn
        });
        if let Some(weak) = weak {
            let (s, w) = (side(c, strong), side(c, weak));
            tests.push(if r.noise <= 0.2 + 1e-9 {
                Comparison::new(s, w)
            } else {
                Comparison::new(w, s)
            });
        }
    }
    tests
}

/// Per row, the per-seed gap AM(best) − AM(final) of its validated runs (a run whose final
/// checkpoint scored best has gap 0); `None` for a row none of whose runs was validated.
fn gap_values<'a>(
    c: &'a Collected,
    snapshot: &'a Snapshot,
) -> impl Fn(&Group) -> Option<Vec<f64>> + 'a {
    let mut scores: HashMap<(Id, CheckpointKind), Vec<Option<f64>>> = HashMap::new();
    for m in &snapshot.metrics {
        let Some(target) = c.targets.get(m.target_index as usize) else { continue };
        let Ok(confusion) = Confusion::from_wire(&m.confusion) else { continue };
        let entry =
            scores.entry((m.run, m.checkpoint_kind)).or_insert_with(|| vec![None; c.targets.len()]);
        entry[m.target_index as usize] = Some(confusion.score(target.rule).miou);
    }
    let am = move |run: Id, kind: CheckpointKind| -> Option<f64> {
        let all: Vec<f64> = scores.get(&(run, kind))?.iter().copied().collect::<Option<_>>()?;
        Some(100.0 * all.iter().sum::<f64>() / all.len() as f64)
    };
    let runs: HashMap<Id, &crate::scheduler::StoredRun> =
        snapshot.runs.iter().map(|r| (r.id, r)).collect();
    move |g: &Group| {
        let gaps: Vec<f64> = g
            .runs
            .iter()
            .filter_map(|r| {
                let stored = runs.get(&r.id)?;
                stored.best_checkpoint?;
                let last = am(r.id, CheckpointKind::Final)?;
                let best = if stored.distinct_best().is_some() {
                    am(r.id, CheckpointKind::Best)?
                } else {
                    last
                };
                Some(best - last)
            })
            .collect();
        (!gaps.is_empty()).then_some(gaps)
    }
}
