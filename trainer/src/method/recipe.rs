//! Which loss terms each method computes, with which weights, resolved once from a run's spec;
//! and the rules on the ablation switches ([`component_problems`], [`check_components`]) that
//! both [`Objective::new`](super::Objective::new) and the sweep validator apply.
//!
//! Every recipe shares the DGLSS core on the weak batch (scans + sparse copies): L_wce,
//! α·L_SIFC, β·L_SCC, except that TCL's own classification loss replaces L_wce. What a recipe
//! adds is described by [`Recipe`]. Not here: the arithmetic (the `loss` modules) and which
//! voxels are aligned (`align`).
//!
//! **The switch rules** (an error names its field; "ignored" means accepted and without effect):
//!
//! | method          | `polarmix`         | `npn`               | `branch`                      |
//! |-----------------|--------------------|---------------------|-------------------------------|
//! | `dglss`         | free               | free                | must be `none`                |
//! | `npn`           | free               | must be `true`      | must be `none`                |
//! | `tcl`, `disc`   | free               | must be `false`     | must be `none`                |
//! | `dune`          | free               | free                | `strong`/`weak` need polarmix |
//! | `dune-released` | must be `true`     | must be `true`      | ignored (L_FC commented out)  |
//!
//! and, for every method, `polarmix_variant: released` (or `clean-paste`) needs `polarmix: true`.
//!
//! Why: `dglss` with the switches is the paper's ablation rows ("DGLSS + PolarMix", "DGLSS +
//! NPN"); `npn` *is* the NPN loss; TCL and DISC bring their own noise handling and take no NPN;
//! only DuNe has the feature consistency, which pairs the PolarMix view with the scan; the
//! released DuNe is one fixed loss whose config names a branch that its code never uses.

use protocol::run::{Components, LossWeights, Method, PolarMixVariant, RunSpec};

use super::MethodError;
use crate::loss::consistency::{Branch, FcConfig};
use crate::loss::disc::DiscConfig;
use crate::loss::npn::NpnConfig;
use crate::loss::tcl::TclConfig;

/// One broken switch rule: the spec field and what is wrong with it.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {detail}")]
pub struct ComponentProblem {
    /// The run-spec field ("components.branch", ...).
    pub field: &'static str,
    /// What is wrong, naming the method and the value.
    pub detail: String,
}

/// Every switch rule (see the module docs) that `components` breaks for `method`, in field
/// order: polarmix, polarmix_variant, npn, branch. Empty when the combination is valid.
pub fn component_problems(method: Method, c: &Components) -> Vec<ComponentProblem> {
    let mut out = Vec::new();
    let mut push = |field, detail: String| out.push(ComponentProblem { field, detail });
    let m = method.name();
    if method == Method::DuneReleased && !c.polarmix {
        push(
            "components.polarmix",
            format!("method `{m}` needs polarmix: true (its strong view is a PolarMix scan)"),
        );
    }
    if c.polarmix_variant != PolarMixVariant::Paper && !c.polarmix {
        push(
            "components.polarmix_variant",
            format!(
                "polarmix_variant: {} needs polarmix: true (it only changes the PolarMix view)",
                c.polarmix_variant.name()
            ),
        );
    }
    match method {
        Method::Npn if !c.npn => {
            push("components.npn", "method `npn` is the NPN loss; npn: false contradicts it".into())
        }
        Method::DuneReleased if !c.npn => push(
            "components.npn",
            format!(
                "method `{m}` is the released loss, which always has NPN; npn: false contradicts it"
            ),
        ),
        Method::Tcl | Method::Disc if c.npn => push(
            "components.npn",
            format!(
                "npn: true works with dglss, npn, dune and dune-released, not with `{m}` (it has \
                 its own noise handling)"
            ),
        ),
        _ => {}
    }
    let branch = c.branch.name();
    match method {
        Method::Dglss | Method::Npn | Method::Tcl | Method::Disc
            if c.branch != protocol::run::Branch::None =>
        {
            push(
                "components.branch",
                format!(
                    "branch `{branch}` is DuNe's feature consistency: it needs method dune or \
                     dune-released, not `{m}`"
                ),
            )
        }
        Method::Dune if c.branch != protocol::run::Branch::None && !c.polarmix => push(
            "components.branch",
            format!(
                "branch `{branch}` needs polarmix: true (L_FC pairs the PolarMix view with the \
                 scan); use branch: none without PolarMix"
            ),
        ),
        _ => {}
    }
    out
}

/// [`component_problems`] as one message (`field: detail; field: detail`), for validators.
pub fn check_components(method: Method, components: &Components) -> Result<(), String> {
    let problems = component_problems(method, components);
    if problems.is_empty() {
        return Ok(());
    }
    Err(problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))
}

/// The baseline term a recipe adds on two aligned views.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Baseline {
    /// TCL: class mixture over the representations, wrong labels as out-of-distribution,
    /// cross-supervision, mixup and contrastive terms on aligned voxels (it replaces `wce`).
    Tcl(TclConfig),
    /// DISC: EMA thresholds, clean / hard / correction sets.
    Disc(DiscConfig),
}

/// A resolved recipe: the DGLSS core plus what the method and its switches add.
///
/// **Invariant:** `npn`, `fc` and `baseline` use the strong (PolarMix) view exactly when
/// `strong` is true, and `strong` is `components.polarmix`, which is also what makes the loader
/// build the view (`train::plan`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    /// The method it came from.
    pub method: Method,
    /// α on L_SIFC.
    pub sifc: f64,
    /// β on L_SCC.
    pub scc: f64,
    /// L_wce on the weak batch: every recipe but TCL, whose classification loss replaces it.
    pub wce: bool,
    /// The PolarMix strong view is forwarded (shared weights, a second pass).
    pub strong: bool,
    /// Class-weighted CE on the strong view (when it is forwarded and nothing else supervises
    /// it: no NPN and no baseline).
    pub strong_ce: bool,
    /// L_NPN: on the strong branch when `strong`, else on the weak batch.
    pub npn: Option<NpnConfig>,
    /// λ and the config of L_FC (needs `strong`).
    pub fc: Option<(f64, FcConfig)>,
    /// TCL or DISC on (strong view or sparse copy, scan).
    pub baseline: Option<Baseline>,
}

/// Fails unless `v` is a finite weight `≥ 0`.
fn weight(field: &'static str, v: f64) -> Result<f64, MethodError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(MethodError::config(field, format!("{v}: need a finite weight ≥ 0")))
    }
}

impl Recipe {
    /// The recipe of `spec`: its method, switches and loss weights; invalid switch combinations
    /// are config errors naming the field.
    pub fn new(spec: &RunSpec) -> Result<Recipe, MethodError> {
        let c = &spec.components;
        if let Some(p) = component_problems(spec.method, c).into_iter().next() {
            return Err(MethodError::config(p.field, p.detail));
        }
        let w: &LossWeights = &spec.loss;
        let mut r = Recipe {
            method: spec.method,
            sifc: weight("loss.sifc", w.sifc)?,
            scc: weight("loss.scc", w.scc)?,
            wce: spec.method != Method::Tcl,
            strong: c.polarmix,
            strong_ce: false,
            npn: None,
            fc: None,
            baseline: None,
        };
        let paper_npn = || -> Result<NpnConfig, MethodError> {
            let t = w.npn_confidence;
            if !(t.is_finite() && (0.0..1.0).contains(&t)) {
                return Err(MethodError::config(
                    "loss.npn_confidence",
                    format!("{t}: need a probability in [0, 1)"),
                ));
            }
            Ok(NpnConfig {
                mu: weight("loss.nl", w.nl)?,
                nu: weight("loss.pll", w.pll)?,
                confidence: t,
                ..NpnConfig::paper()
            })
        };
        match spec.method {
            Method::Dglss | Method::Npn | Method::Dune => {
                if c.npn {
                    r.npn = Some(paper_npn()?);
                }
            }
            Method::Tcl => {
                // The code's warm-up: 20 of 200 epochs. The run seed seeds TCL's draws.
                let cfg = TclConfig {
                    warmup_steps: spec.steps / 10,
                    seed: spec.seed,
                    ..TclConfig::default()
                };
                r.baseline = Some(Baseline::Tcl(cfg));
            }
            Method::Disc => r.baseline = Some(Baseline::Disc(DiscConfig::default())),
            Method::DuneReleased => {
                r.npn = Some(NpnConfig { mu: weight("loss.nl", w.nl)?, ..NpnConfig::released() });
            }
        }
        if spec.method == Method::Dune {
            let branch = match c.branch {
                protocol::run::Branch::None => None,
                protocol::run::Branch::Strong => Some(Branch::Strong),
                protocol::run::Branch::Weak => Some(Branch::Weak),
            };
            if let Some(branch) = branch {
                let t = w.fc_confidence;
                if !(t.is_finite() && (0.0..1.0).contains(&t)) {
                    return Err(MethodError::config(
                        "loss.fc_confidence",
                        format!("{t}: need a probability in [0, 1)"),
                    ));
                }
                let cfg = FcConfig { threshold: t, ..FcConfig::new(branch) };
                r.fc = Some((weight("loss.fc", w.fc)?, cfg));
            }
        }
        r.strong_ce = r.strong && r.npn.is_none() && r.baseline.is_none();
        Ok(r)
    }

    /// The names of the terms this recipe reports, in the order of [`Terms::parts`](super::Terms).
    pub fn term_names(&self) -> Vec<&'static str> {
        let mut n = if self.wce { vec!["wce"] } else { Vec::new() };
        n.extend(["sifc", "scc"]);
        if self.strong_ce {
            n.push("wce_strong");
        }
        if self.npn.is_some() {
            n.extend(["nl", "ce", "pen"]);
        }
        if self.fc.is_some() {
            n.push("fc");
        }
        match self.baseline {
            Some(Baseline::Tcl(_)) => {
                n.extend(["tcl_cls", "tcl_mix", "tcl_align", "tcl_ent", "tcl_ne", "tcl_con"])
            }
            Some(Baseline::Disc(_)) => n.extend(["disc_clean", "disc_hard", "disc_correction"]),
            None => {}
        }
        n
    }
}
