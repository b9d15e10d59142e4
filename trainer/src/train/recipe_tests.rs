//! Recipe tests: the switch rules and their errors, the terms each recipe reports, the total as
//! the weighted sum of its parts, hand-checked terms against independent computations, stable
//! tiny training runs per recipe, and DISC's bit-identical resume. Runs are tiny (MinkUNet14 at
//! width 0.125, 0.4 m voxels, one synthetic scan per batch). They build training plans and run
//! the loop, so they live in `train`, the layer above `method`.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor};
use protocol::run::*;

use lidar::batch::{Batch, Sample, VoxelBatch, make_batch};
use lidar::source::{Purpose, Source};
use lidar::{IGNORE, NUM_CLASSES};

use super::TrainPlan;
use super::checkpoint::Checkpoint;
use super::run::{TrainEvent, class_weights, train};
use crate::loss::wce::{ClassWeightTable, weighted_cross_entropy};
use crate::method::*;
use crate::model::Network;
use crate::model::network::tensor_bits;

pub(crate) fn spec(method: Method, steps: u64) -> RunSpec {
    let dune = matches!(method, Method::Dune | Method::DuneReleased);
    RunSpec {
        profile: Profile::Smoke,
        source: Domain::Synthetic(SyntheticDomain::Kitti),
        targets: vec![Domain::Synthetic(SyntheticDomain::Kitti)],
        method,
        components: Components {
            polarmix: dune,
            polarmix_variant: PolarMixVariant::Paper,
            npn: dune || method == Method::Npn,
            branch: if method == Method::Dune {
                protocol::run::Branch::Strong
            } else {
                protocol::run::Branch::None
            },
        },
        noise: Noise { kind: NoiseKind::Symmetric, ratio: 0.0, ignored: false, seed: 7 },
        optimizer: Optimizer {
            kind: OptimizerKind::Adam,
            lr: 1e-2,
            momentum: 0.0,
            weight_decay: 0.0,
            schedule: Schedule::Constant,
        },
        steps,
        batch: 1,
        checkpoint_every: 1000,
        eval_every: 0,
        model: Model { arch: Arch::MinkUNet14, width: 0.125, voxel_size: 0.4 },
        loss: LossWeights::paper(),
        data: DataSize { train_scans: 1, eval_scans: 1 },
        seed: 3,
    }
}

pub(crate) fn components(polarmix: bool, npn: bool, branch: protocol::run::Branch) -> Components {
    Components { polarmix, polarmix_variant: PolarMixVariant::Paper, npn, branch }
}

fn value(t: &Tensor<1>) -> f64 {
    f64::from(t.clone().into_scalar::<f32>())
}

const NONE: protocol::run::Branch = protocol::run::Branch::None;
const STRONG: protocol::run::Branch = protocol::run::Branch::Strong;
const WEAK: protocol::run::Branch = protocol::run::Branch::Weak;

#[test]
fn the_switch_rules_accept_and_reject_as_documented() {
    use Method::*;
    let ok = [
        (Dglss, components(false, false, NONE)),
        (Dglss, components(true, true, NONE)),
        (Npn, components(false, true, NONE)),
        (Npn, components(true, true, NONE)),
        (Tcl, components(true, false, NONE)),
        (Disc, components(false, false, NONE)),
        (Dune, components(true, true, STRONG)),
        (Dune, components(true, false, WEAK)),
        (Dune, components(false, true, NONE)),
        (Dune, components(false, false, NONE)),
        (DuneReleased, components(true, true, NONE)),
        (DuneReleased, components(true, true, WEAK)),
    ];
    for (m, c) in &ok {
        assert_eq!(check_components(*m, c), Ok(()), "{m:?} {c:?}");
    }
    let bad = [
        (Dglss, components(false, false, STRONG), vec!["components.branch"]),
        (Tcl, components(false, true, WEAK), vec!["components.npn", "components.branch"]),
        (Disc, components(true, true, NONE), vec!["components.npn"]),
        (Npn, components(true, false, NONE), vec!["components.npn"]),
        (Dune, components(false, true, STRONG), vec!["components.branch"]),
        (Dune, components(false, true, WEAK), vec!["components.branch"]),
        (
            DuneReleased,
            components(false, false, NONE),
            vec!["components.polarmix", "components.npn"],
        ),
    ];
    for (m, c, fields) in &bad {
        let got: Vec<&str> = component_problems(*m, c).iter().map(|p| p.field).collect();
        assert_eq!(&got, fields, "{m:?} {c:?}");
        let msg = check_components(*m, c).unwrap_err();
        assert!(fields.iter().all(|f| msg.contains(f)), "{msg}");
    }
    for variant in [PolarMixVariant::Released, PolarMixVariant::CleanPaste] {
        let c = Components { polarmix_variant: variant, ..components(false, false, NONE) };
        let problems = component_problems(Dglss, &c);
        let got: Vec<&str> = problems.iter().map(|p| p.field).collect();
        assert_eq!(got, ["components.polarmix_variant"]);
        assert!(problems[0].detail.contains(variant.name()), "{}", problems[0].detail);
        let on = Components { polarmix_variant: variant, ..components(true, false, NONE) };
        assert!(component_problems(Dglss, &on).is_empty(), "{variant:?} with polarmix");
    }
}

#[test]
fn objective_new_rejects_bad_combinations_and_weights_naming_the_field() {
    for (mutate, field) in [
        (
            Box::new(|s: &mut RunSpec| s.components.polarmix = false) as Box<dyn Fn(&mut RunSpec)>,
            "components.branch",
        ),
        (Box::new(|s: &mut RunSpec| s.method = Method::Tcl), "components.npn"),
        (
            Box::new(|s: &mut RunSpec| {
                s.method = Method::Npn;
                s.components.npn = false;
                s.components.branch = NONE;
            }),
            "components.npn",
        ),
        (Box::new(|s: &mut RunSpec| s.loss.fc = f64::NAN), "loss.fc"),
        (Box::new(|s: &mut RunSpec| s.loss.scc = -1.0), "loss.scc"),
        (Box::new(|s: &mut RunSpec| s.loss.fc_confidence = 1.5), "loss.fc_confidence"),
        (Box::new(|s: &mut RunSpec| s.loss.npn_confidence = 1.0), "loss.npn_confidence"),
    ] {
        let mut s = spec(Method::Dune, 1);
        mutate(&mut s);
        let plan = TrainPlan::new(&s).expect("the plan itself is fine");
        let e = Objective::new(&plan.spec, &plan.batch, &uniform_weights()).expect_err(field);
        assert!(matches!(&e, MethodError::Config { field: f, .. } if *f == field), "{field}: {e}");
        assert_eq!(e.failure_kind(), protocol::FailureKind::InvalidConfig);
    }
    // dune-released ignores the branch and the L_FC knobs.
    let mut s = spec(Method::DuneReleased, 1);
    s.components.branch = STRONG;
    s.loss.fc_confidence = 1.5;
    let plan = TrainPlan::new(&s).expect("plan");
    let o = Objective::new(&plan.spec, &plan.batch, &uniform_weights()).expect("valid");
    assert!(o.recipe().fc.is_none());
}

#[test]
fn each_recipe_names_its_terms() {
    use Method::*;
    let core = ["wce", "sifc", "scc"];
    let npn = ["nl", "ce", "pen"];
    let names = |m: Method, c: Components| {
        Recipe::new(&RunSpec { components: c, ..spec(m, 1) }).expect("valid").term_names()
    };
    let cat = |parts: &[&[&'static str]]| parts.concat();
    assert_eq!(names(Dglss, components(false, false, NONE)), core);
    assert_eq!(names(Dglss, components(true, false, NONE)), cat(&[&core, &["wce_strong"]]));
    assert_eq!(names(Dglss, components(false, true, NONE)), cat(&[&core, &npn]));
    assert_eq!(names(Npn, components(true, true, NONE)), cat(&[&core, &npn]));
    // TCL's classification loss replaces `wce`.
    let tcl = ["tcl_cls", "tcl_mix", "tcl_align", "tcl_ent", "tcl_ne", "tcl_con"];
    assert_eq!(names(Tcl, components(false, false, NONE)), cat(&[&core[1..], &tcl]));
    assert_eq!(names(Tcl, components(true, false, NONE)), cat(&[&core[1..], &tcl]));
    assert_eq!(
        names(Disc, components(true, false, NONE)),
        cat(&[&core, &["disc_clean", "disc_hard", "disc_correction"]])
    );
    assert_eq!(names(Dune, components(true, true, STRONG)), cat(&[&core, &npn, &["fc"]]));
    assert_eq!(names(Dune, components(true, false, WEAK)), cat(&[&core, &["wce_strong", "fc"]]));
    assert_eq!(names(Dune, components(false, true, NONE)), cat(&[&core, &npn]));
    assert_eq!(names(DuneReleased, components(true, true, WEAK)), cat(&[&core, &npn]));
    let r = Recipe::new(&spec(DuneReleased, 1)).unwrap();
    let cfg = r.npn.unwrap();
    assert_eq!((cfg.variant, cfg.mu, cfg.nu), (crate::loss::npn::NpnVariant::Released, 1.0, 0.5));
    let r = Recipe::new(&spec(Dune, 1)).unwrap();
    assert_eq!(r.npn.unwrap().variant, crate::loss::npn::NpnVariant::Paper);
    let (lambda, fc) = r.fc.unwrap();
    assert_eq!(
        (lambda, fc.threshold, fc.branch),
        (2.0, 0.7, crate::loss::consistency::Branch::Strong)
    );
}

/// Batch 0 of `spec` (its first `batch` scans, partners the next scans), a fresh network on
/// an autodiff device, and the objective.
fn setup(s: &RunSpec) -> (Batch, Network, Objective, Device) {
    let plan = TrainPlan::new(s).expect("plan");
    let source = Source::open(&s.source, Purpose::Train, s.data.train_scans, None).unwrap();
    let n = source.len();
    let samples = (0..s.batch as usize)
        .map(|i| Sample {
            index: i % n,
            scan: source.read(i % n).unwrap(),
            partner: plan.batch.polarmix.map(|_| ((i + 1) % n, source.read((i + 1) % n).unwrap())),
        })
        .collect();
    let batch = make_batch(&plan.batch, 0, samples).unwrap();
    let device = Device::flex().autodiff();
    let net = Network::init(&plan.model, &device).unwrap();
    let weights = class_weights(&plan, &source).unwrap();
    let objective = Objective::new(&plan.spec, &plan.batch, &weights).unwrap();
    (batch, net, objective, device)
}

/// Equal class weights, for the tests where they do not matter.
fn uniform_weights() -> ClassWeightTable {
    ClassWeightTable { origin: "uniform".into(), counts: None, weights: [1.0; NUM_CLASSES] }
}

/// The weights the module docs give each term of a recipe.
fn doc_weight(s: &RunSpec, name: &str) -> f64 {
    let released = s.method == Method::DuneReleased;
    match name {
        "sifc" => s.loss.sifc,
        "scc" => s.loss.scc,
        "nl" => s.loss.nl,
        "ce" if released => 0.5,
        "ce" => s.loss.pll,
        "fc" => s.loss.fc,
        _ => 1.0,
    }
}

#[test]
fn the_total_is_the_weighted_sum_of_the_parts_and_every_part_is_finite() {
    use Method::*;
    for (m, c) in [
        (Dglss, components(true, false, NONE)),
        (Npn, components(false, true, NONE)),
        (Tcl, components(true, false, NONE)),
        (Disc, components(false, false, NONE)),
        (Dune, components(true, true, WEAK)),
        (DuneReleased, components(true, true, NONE)),
    ] {
        let mut s = RunSpec { components: c, batch: 2, ..spec(m, 1) };
        s.data.train_scans = 3;
        // Odd weights, so a weight applied twice or not at all shows.
        s.loss = LossWeights {
            sifc: 1.5,
            scc: 3.0,
            fc: 4.0,
            nl: 0.7,
            pll: 1.3,
            fc_confidence: 0.0,
            npn_confidence: 0.7,
            class_weights: ClassWeights::Clean,
        };
        let (batch, net, mut o, device) = setup(&s);
        let t = o.losses(&net, &batch, &device).unwrap();
        let names: Vec<&str> = t.parts.iter().map(|(n, _)| *n).collect();
        assert_eq!(names, o.recipe().term_names(), "{m:?}");
        let mut want = 0.0;
        for (name, part) in &t.parts {
            let v = value(part);
            assert!(v.is_finite(), "{m:?} {name} = {v}");
            want += doc_weight(&s, name) * v;
        }
        let got = value(&t.total);
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{m:?}: {got} vs {want}");
        // The core terms are live on an untrained network (TCL has no `wce`, its `tcl_cls`).
        assert_eq!(names.contains(&"wce"), m != Tcl, "{m:?}");
        for name in ["wce", "sifc", "scc", "tcl_cls", "tcl_con"] {
            if let Some((_, part)) = t.parts.iter().find(|(n, _)| *n == name) {
                let v = value(part);
                assert!(v > 0.0, "{m:?} {name} = {v}");
            }
        }
        // With threshold 0 every aligned bottleneck pair is confident: L_FC is live.
        if m == Dune {
            assert!(value(&t.parts.iter().find(|(n, _)| *n == "fc").unwrap().1) > 0.0);
        }
        // The total backpropagates to the network (and the metric learner).
        let grads = t.total.backward();
        assert!(net.metric.fc2.weight.grad(&grads).is_some(), "{m:?}");
    }
}

/// Mean over labelled rows of `−log softmax(logits)[label − 1]`, on the host in f64.
fn mean_ce(logits: &Tensor<2>, labels: &[u8]) -> f64 {
    let p = log_softmax(logits.clone().detach(), 1).into_data().try_to_vec::<f32>().unwrap();
    let (mut sum, mut n) = (0.0, 0.0);
    for (i, &l) in labels.iter().enumerate() {
        if l != IGNORE {
            sum -= f64::from(p[i * NUM_CLASSES + usize::from(l) - 1]);
            n += 1.0;
        }
    }
    sum / n
}

#[test]
fn released_npn_is_the_ce_toward_the_given_label_on_the_strong_branch() {
    // The released variant's L_CE is plain CE toward the given label on the PolarMix view: an
    // independent forward pass of the same network on the same view gives the same value.
    let s = spec(Method::DuneReleased, 1);
    let (batch, net, mut o, device) = setup(&s);
    let t = o.losses(&net, &batch, &device).unwrap();
    let strong = batch.strong.as_ref().unwrap();
    let (out, _) = forward(&net, strong, &device).unwrap();
    let want = mean_ce(out.logits.feats(), &strong.labels);
    let got = value(&t.parts.iter().find(|(n, _)| *n == "ce").unwrap().1);
    assert!((got - want).abs() < 1e-4 * want, "{got} vs {want}");
}

#[test]
fn dglss_plus_polarmix_trains_the_strong_view_with_the_weighted_ce() {
    let s = RunSpec { components: components(true, false, NONE), ..spec(Method::Dglss, 1) };
    let (batch, net, mut o, device) = setup(&s);
    let t = o.losses(&net, &batch, &device).unwrap();
    let strong = batch.strong.as_ref().unwrap();
    let (out, _) = forward(&net, strong, &device).unwrap();
    let want =
        value(&weighted_cross_entropy(out.logits.into_feats(), &strong.labels, o.class_weights()));
    let got = value(&t.parts.iter().find(|(n, _)| *n == "wce_strong").unwrap().1);
    assert!((got - want).abs() < 1e-4 * want, "{got} vs {want}");
}

#[test]
fn tcl_runs_on_the_scans_and_their_sparse_copies_in_place_of_wce() {
    // An independent forward pass and an independent TCL call on the weak batch: the scans'
    // rows are the first view, the copies' rows the second, paired by coordinate, the batch
    // index the step.
    let s = RunSpec { steps: 40, ..spec(Method::Tcl, 1) };
    let (batch, net, mut o, device) = setup(&s);
    let Some(Baseline::Tcl(cfg)) = o.recipe().baseline else { panic!("a TCL recipe") };
    assert_eq!((cfg.warmup_steps, cfg.seed), (4, s.seed));
    let t = o.losses(&net, &batch, &device).unwrap();
    assert!(t.parts.iter().all(|(n, _)| *n != "wce"));
    let w = &batch.weak;
    let (out, _) = forward(&net, w, &device).unwrap();
    let (logits, features) = (out.logits.into_feats(), out.features.into_feats());
    let (n, len) = (w.voxel_offsets[1], w.coords.len() - w.voxel_offsets[1]);
    let pairs = align::aligned_pairs(&w.coords, 1, n, &w.coords, 1, &vec![true; w.coords.len()]);
    assert!(!pairs.is_empty());
    let views = crate::loss::tcl::TclViews {
        logits_a: logits.clone().narrow(0, 0, n),
        features_a: features.clone().narrow(0, 0, n),
        labels: &w.labels[..n],
        logits_b: logits.narrow(0, n, len),
        features_b: features.narrow(0, n, len),
        pairs: &pairs,
    };
    let want = crate::loss::tcl::tcl_loss(&views, batch.index, &cfg).unwrap();
    for (name, want) in
        [("tcl_cls", &want.cls), ("tcl_con", &want.contrastive), ("tcl_ne", &want.ne)]
    {
        let got = value(&t.parts.iter().find(|(n, _)| *n == name).unwrap().1);
        let want = value(want);
        assert!((got - want).abs() < 1e-4 * want.abs().max(1.0), "{name}: {got} vs {want}");
    }
}

#[test]
fn a_batch_without_the_views_a_recipe_needs_is_a_config_error() {
    let s = spec(Method::Dune, 1);
    let (mut batch, net, mut o, device) = setup(&s);
    batch.strong = None;
    let e = o.losses(&net, &batch, &device).unwrap_err();
    assert!(matches!(e, MethodError::Config { field: "components.polarmix", .. }), "{e}");
    let s = spec(Method::Dglss, 1);
    let (mut batch, net, mut o, device) = setup(&s);
    let scan = batch.weak.clone();
    // Drop the sparse copy: keep item 0 only.
    let end = scan.voxel_offsets[1];
    batch.weak = VoxelBatch {
        coords: scan.coords[..end].to_vec(),
        labels: scan.labels[..end].to_vec(),
        counts: scan.counts[..end].to_vec(),
        voxel_offsets: scan.voxel_offsets[..2].to_vec(),
        point_offsets: scan.point_offsets[..2].to_vec(),
        point_to_voxel: scan.point_to_voxel[..scan.point_offsets[1]].to_vec(),
        point_labels: scan.point_labels[..scan.point_offsets[1]].to_vec(),
        origins: scan.origins[..scan.point_offsets[1]].to_vec(),
        maps: None,
    };
    let e = o.losses(&net, &batch, &device).unwrap_err();
    assert!(e.to_string().contains("sparse copy"), "{e}");
}

/// A whole run through the training loop: per-step totals and term names, and the outcome.
struct Run {
    losses: Vec<f64>,
    names: Vec<Vec<String>>,
    wce: Vec<f64>,
    checkpoints: Vec<Checkpoint>,
    last: Checkpoint,
}

fn run(s: &RunSpec, resume: Option<&Checkpoint>) -> Run {
    let plan = TrainPlan::new(s).expect("plan");
    let source =
        Arc::new(Source::open(&s.source, Purpose::Train, s.data.train_scans, None).unwrap());
    let (mut losses, mut names, mut checkpoints) = (Vec::new(), Vec::new(), Vec::new());
    let mut wce = Vec::new();
    let outcome =
        train(&plan, source, resume, &Device::flex(), None, &AtomicBool::new(false), &mut |e| {
            match e {
                TrainEvent::Step(r) => {
                    for (n, v) in &r.terms {
                        assert!(v.is_finite(), "step {}: {n} = {v}", r.step);
                    }
                    losses.push(r.loss);
                    // The supervised CE: `wce`, or TCL's cross-supervision, which replaces it.
                    wce.extend(
                        r.terms.iter().find(|(n, _)| n == "wce" || n == "tcl_cls").map(|t| t.1),
                    );
                    names.push(r.terms.iter().map(|(n, _)| n.clone()).collect());
                }
                TrainEvent::Checkpoint(c) => checkpoints.push(c.clone()),
                TrainEvent::Validated { .. } => {}
                TrainEvent::Started { .. } => {}
            }
        })
        .unwrap_or_else(|e| panic!("{:?} trains: {e}", s.method));
    Run { losses, names, wce, checkpoints, last: outcome.checkpoint }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn every_recipe_trains_stably_on_a_tiny_scan() {
    use Method::*;
    const STEPS: u64 = 16;
    for (m, c) in [
        (Dglss, components(false, false, NONE)),
        (Npn, components(false, true, NONE)),
        (Tcl, components(true, false, NONE)),
        (Disc, components(false, false, NONE)),
        (Dune, components(true, true, STRONG)),
        (DuneReleased, components(true, true, NONE)),
    ] {
        let s = RunSpec { components: c, ..spec(m, STEPS) };
        let r = run(&s, None);
        assert_eq!(r.losses.len(), STEPS as usize);
        let want = Recipe::new(&s).unwrap().term_names();
        assert!(r.names.iter().all(|n| n == &want), "{m:?}: {:?}", r.names[0]);
        let (first, last) = (mean(&r.losses[..3]), mean(&r.losses[r.losses.len() - 3..]));
        assert!(last < 0.85 * first, "{m:?}: total {first:.3} → {last:.3}: {:?}", r.losses);
        // The class-weighted CE learns too, except under DISC: from a cold start its
        // thresholds are the low batch-mean confidence, so its correction set relabels voxels
        // toward the early majority prediction and works against L_wce (measured 2.68 → 2.53).
        let (first, last) = (mean(&r.wce[..3]), mean(&r.wce[r.wce.len() - 3..]));
        let factor = if m == Disc { 1.0 } else { 0.8 };
        assert!(last < factor * first, "{m:?}: wce {first:.3} → {last:.3}: {:?}", r.wce);
    }
}

#[test]
fn a_resumed_disc_run_equals_the_uninterrupted_one() {
    // DISC's thresholds travel in the checkpoint: without them the resumed steps would judge
    // every voxel by a fresh global threshold and the weights would differ.
    let mut s = RunSpec { components: components(true, false, NONE), ..spec(Method::Disc, 4) };
    s.checkpoint_every = 2;
    s.data.train_scans = 2;
    let whole = run(&s, None);
    assert_eq!(whole.checkpoints.iter().map(|c| c.step).collect::<Vec<_>>(), [2, 4]);
    let mid = Checkpoint::from_bytes(&whole.checkpoints[0].to_bytes()).expect("parses");
    let state = crate::loss::disc::DiscState::from_bytes(&mid.method).expect("DISC state");
    assert_eq!(state.step(), 2, "two updates before the checkpoint");
    assert!(!state.is_empty());
    let resumed = run(&s, Some(&mid));
    let bits = |v: &[f64]| v.iter().map(|l| l.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&resumed.losses), bits(&whole.losses[2..]));
    assert_eq!(resumed.last.method, whole.last.method, "same thresholds at the end");
    let weights = |c: &Checkpoint| tensor_bits(&c.network(&Device::flex()).expect("network loads"));
    let (a, b) = (weights(&resumed.last), weights(&whole.last));
    assert!(a.len() > 50 && a.iter().all(|(_, v)| !v.is_empty()));
    assert!(a == b, "weights differ after the resume");
    // The same checkpoint with its DISC state dropped resumes differently (the state matters)
    // or is refused; either way not silently equal.
    let blank = Checkpoint { method: crate::loss::disc::DiscState::new().to_bytes(), ..mid };
    let other = run(&s, Some(&blank));
    assert_ne!(bits(&other.losses), bits(&whole.losses[2..]), "the state made no difference");
}

#[test]
fn state_round_trips_and_foreign_state_is_refused() {
    let (_, _, mut o, _) = setup(&spec(Method::Dglss, 1));
    assert!(o.state().is_empty());
    assert!(o.load_state(&[]).is_ok());
    let e = o.load_state(&[1, 2, 3]).unwrap_err();
    assert!(matches!(e, MethodError::State(_)) && e.to_string().contains("dglss"), "{e}");
    let (batch, net, mut d, device) = setup(&spec(Method::Disc, 1));
    d.losses(&net, &batch, &device).unwrap();
    let bytes = d.state();
    let (_, _, mut fresh, _) = setup(&spec(Method::Disc, 1));
    assert_ne!(fresh.state(), bytes);
    fresh.load_state(&bytes).unwrap();
    assert_eq!(fresh.state(), bytes);
    let e = fresh.load_state(&bytes[..bytes.len() - 1]).unwrap_err();
    assert!(matches!(e, MethodError::State(_)), "{e}");
}
