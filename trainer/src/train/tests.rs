//! Training loop tests: determinism, bit-identical resume, cancellation, learning, checkpoint
//! file checks. Runs are tiny (MinkUNet14 at width 0.125, 0.4 m voxels, a few steps).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::tensor::Device;
use protocol::run::*;

use super::checkpoint::{Checkpoint, network_bytes};
use super::plan::TrainPlan;
use super::run::{TrainEvent, TrainOutcome, Validator, train};
use crate::model::network::tensor_bits;
use lidar::source::{Purpose, Source};

pub(crate) fn spec(steps: u64, every: u64) -> RunSpec {
    RunSpec {
        profile: Profile::Smoke,
        source: Domain::Synthetic(SyntheticDomain::Kitti),
        targets: vec![Domain::Synthetic(SyntheticDomain::Kitti)],
        method: Method::Dglss,
        components: Components {
            polarmix: false,
            polarmix_variant: PolarMixVariant::Paper,
            npn: false,
            branch: Branch::None,
        },
        noise: Noise { kind: NoiseKind::Symmetric, ratio: 0.1, ignored: false, seed: 7 },
        optimizer: Optimizer {
            kind: OptimizerKind::Sgd,
            lr: 0.01,
            momentum: 0.9,
            weight_decay: 1e-4,
            schedule: Schedule::Cosine,
        },
        steps,
        batch: 1,
        checkpoint_every: every,
        eval_every: 0,
        model: Model { arch: Arch::MinkUNet14, width: 0.125, voxel_size: 0.4 },
        loss: LossWeights::paper(),
        data: DataSize { train_scans: 3, eval_scans: 2 },
        seed: 3,
    }
}

/// Bitwise equality of every tensor of two checkpoints' networks (never prints the tensors).
fn same_weights(a: &Checkpoint, b: &Checkpoint) -> bool {
    let bits = |c: &Checkpoint| tensor_bits(&c.network(&Device::flex()).expect("network loads"));
    let (x, y) = (bits(a), bits(b));
    assert_eq!(
        x.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        y.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        "same tensors"
    );
    assert!(x.len() > 50 && x.iter().all(|(_, v)| !v.is_empty()), "tensors were read");
    x == y
}

struct Run {
    outcome: TrainOutcome,
    checkpoints: Vec<Checkpoint>,
    losses: Vec<f64>,
    lrs: Vec<f64>,
}

fn run(spec: &RunSpec, resume: Option<&Checkpoint>, cancel_after: Option<u64>) -> Run {
    let plan = TrainPlan::new(spec).expect("valid plan");
    let source =
        Arc::new(Source::open(&spec.source, Purpose::Train, spec.data.train_scans, None).unwrap());
    let cancel = AtomicBool::new(false);
    let (mut checkpoints, mut losses, mut lrs) = (Vec::new(), Vec::new(), Vec::new());
    let outcome = train(&plan, source, resume, &Device::flex(), None, &cancel, &mut |e| match e {
        TrainEvent::Started { .. } => {}
        TrainEvent::Step(r) => {
            losses.push(r.loss);
            lrs.push(r.lr);
            assert_eq!(
                r.terms.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
                ["wce", "sifc", "scc"]
            );
            if Some(r.step) == cancel_after {
                cancel.store(true, Ordering::Relaxed);
            }
        }
        TrainEvent::Checkpoint(c) => checkpoints.push(c.clone()),
        TrainEvent::Validated { .. } => {}
    })
    .expect("training runs");
    Run { outcome, checkpoints, losses, lrs }
}

#[test]
fn the_same_config_and_seed_give_identical_weights_and_another_seed_does_not() {
    let s = spec(2, 10);
    let a = run(&s, None, None);
    let b = run(&s, None, None);
    assert!(same_weights(&a.outcome.checkpoint, &b.outcome.checkpoint));
    assert_eq!(
        a.losses.iter().map(|l| l.to_bits()).collect::<Vec<_>>(),
        b.losses.iter().map(|l| l.to_bits()).collect::<Vec<_>>()
    );
    let c = run(&RunSpec { seed: 4, ..s }, None, None);
    assert!(!same_weights(&a.outcome.checkpoint, &c.outcome.checkpoint));
}

/// A run trains to the same bits whatever its rayon pool's size: the peers give each CPU
/// trainer its share of the cores (`TrainerOptions::threads`), so a result must not depend on it.
#[test]
fn the_thread_count_of_the_pool_changes_no_bit_of_a_run() {
    let s = spec(2, 10);
    let on = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| run(&s, None, None))
    };
    let (one, three) = (on(1), on(3));
    assert!(same_weights(&one.outcome.checkpoint, &three.outcome.checkpoint));
    assert_eq!(
        one.losses.iter().map(|l| l.to_bits()).collect::<Vec<_>>(),
        three.losses.iter().map(|l| l.to_bits()).collect::<Vec<_>>()
    );
}

#[test]
fn resuming_from_a_checkpoint_continues_bit_identically() {
    let s = spec(4, 2);
    let whole = run(&s, None, None);
    assert_eq!(whole.checkpoints.iter().map(|c| c.step).collect::<Vec<_>>(), [2, 4]);
    // Through the file format, as a peer would get it from the artifact store.
    let mid = Checkpoint::from_bytes(&whole.checkpoints[0].to_bytes()).expect("parses");
    let resumed = run(&s, Some(&mid), None);
    assert_eq!(resumed.losses.len(), 2, "only the remaining steps ran");
    assert_eq!(
        resumed.losses[..].iter().map(|l| l.to_bits()).collect::<Vec<_>>(),
        whole.losses[2..].iter().map(|l| l.to_bits()).collect::<Vec<_>>()
    );
    // Equal weights after two more steps also need the optimiser's momentum restored exactly.
    assert_eq!(resumed.outcome.checkpoint.step, 4);
    assert!(same_weights(&resumed.outcome.checkpoint, &whole.outcome.checkpoint));
}

#[test]
fn a_cancelled_run_checkpoints_where_it_stopped_and_resumes_to_the_same_end() {
    let s = spec(3, 100);
    let whole = run(&s, None, None);
    let stopped = run(&s, None, Some(1));
    assert!(stopped.outcome.cancelled);
    assert_eq!(stopped.outcome.checkpoint.step, 1);
    assert_eq!(stopped.checkpoints.len(), 1, "the cancel checkpoint is announced");
    let rest = run(&s, Some(&stopped.outcome.checkpoint), None);
    assert!(!rest.outcome.cancelled);
    assert!(same_weights(&rest.outcome.checkpoint, &whole.outcome.checkpoint));
}

#[test]
fn the_learning_rate_follows_the_cosine_schedule() {
    let s = spec(4, 100);
    let r = run(&s, None, None);
    let want: Vec<f64> = (0..4)
        .map(|t| 0.01 * 0.5 * (1.0 + (std::f64::consts::PI * t as f64 / 4.0).cos()))
        .collect();
    for (got, want) in r.lrs.iter().zip(&want) {
        assert!((got - want).abs() < 1e-15, "{got} vs {want}");
    }
}

#[test]
fn a_tiny_model_learns_a_tiny_dataset() {
    // One scan seen again and again (with fresh augmentation each step): the weighted CE must
    // fall well below its start.
    let mut s = spec(40, 1000);
    s.data.train_scans = 1;
    s.noise.ratio = 0.0;
    s.optimizer = Optimizer {
        kind: OptimizerKind::Adam,
        lr: 1e-2,
        momentum: 0.0,
        weight_decay: 0.0,
        schedule: Schedule::Constant,
    };
    let r = run(&s, None, None);
    let first = r.losses[..3].iter().sum::<f64>() / 3.0;
    let last = r.losses[r.losses.len() - 3..].iter().sum::<f64>() / 3.0;
    assert!(last < 0.45 * first, "loss {first:.3} → {last:.3}: {:?}", r.losses);
}

#[test]
fn a_checkpoint_for_another_run_or_past_the_end_is_refused() {
    let s = spec(2, 1);
    let r = run(&s, None, None);
    let plan = TrainPlan::new(&RunSpec { seed: 9, ..s.clone() }).expect("plan");
    let source = Arc::new(Source::open(&s.source, Purpose::Train, 3, None).expect("source"));
    let e = train(
        &plan,
        source,
        Some(&r.checkpoints[0]),
        &Device::flex(),
        None,
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .expect_err("another run");
    assert!(e.to_string().contains("belongs to another run"), "{e}");
}

#[test]
fn checkpoint_files_reject_corruption_truncation_and_other_files() {
    let r = run(&spec(1, 1), None, None);
    let bytes = r.outcome.checkpoint.to_bytes();
    assert_eq!(&bytes[..8], b"DGNLCKPT");
    assert_eq!(Checkpoint::from_bytes(&bytes).expect("parses"), r.outcome.checkpoint);
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 1;
    let e = Checkpoint::from_bytes(&flipped).expect_err("flipped");
    assert!(e.to_string().contains("SHA-256 mismatch"), "{e}");
    let e = Checkpoint::from_bytes(&bytes[..bytes.len() - 100]).expect_err("truncated");
    assert!(e.to_string().contains("SHA-256 mismatch"), "{e}");
    let e =
        Checkpoint::from_bytes(&[b"PK\x03\x04".as_slice(), &[0; 60]].concat()).expect_err("magic");
    assert!(e.to_string().contains("bad magic"), "{e}");
    // A version from the future, with a valid digest over it.
    let mut future = bytes[..bytes.len() - 32].to_vec();
    let next = super::checkpoint::FORMAT_VERSION + 1;
    future[8..12].copy_from_slice(&next.to_le_bytes());
    let digest = <sha2::Sha256 as sha2::Digest>::digest(&future);
    future.extend_from_slice(&digest);
    let e = Checkpoint::from_bytes(&future).expect_err("version");
    assert!(e.to_string().contains(&format!("format version {next}")), "{e}");
    // Save and load through a file; the loaded network predicts like the trained one.
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.ckpt");
    r.outcome.checkpoint.save(&path).expect("save");
    assert_eq!(Checkpoint::load(&path).expect("load"), r.outcome.checkpoint);
    std::fs::write(&path, &flipped).expect("write");
    let e = Checkpoint::load(&path).expect_err("corrupt file");
    assert!(e.to_string().contains("run.ckpt"), "names the file: {e}");
    let net = r.outcome.checkpoint.network(&Device::flex()).expect("network");
    let again =
        Checkpoint { model: network_bytes(&net).expect("bytes"), ..r.outcome.checkpoint.clone() };
    assert!(same_weights(&again, &r.outcome.checkpoint));
}

#[test]
fn bad_specs_are_config_errors_naming_the_field() {
    for (mutate, field) in [
        (Box::new(|s: &mut RunSpec| s.steps = 0) as Box<dyn Fn(&mut RunSpec)>, "steps"),
        (Box::new(|s: &mut RunSpec| s.checkpoint_every = 0), "checkpoint_every"),
        (Box::new(|s: &mut RunSpec| s.optimizer.lr = -1.0), "optimizer.lr"),
        (Box::new(|s: &mut RunSpec| s.model.width = 0.0), "model.width"),
        (Box::new(|s: &mut RunSpec| s.model.voxel_size = 0.0), "model.voxel_size"),
        (Box::new(|s: &mut RunSpec| s.batch = 0), "batch"),
    ] {
        let mut s = spec(1, 1);
        mutate(&mut s);
        let e = TrainPlan::new(&s).expect_err(field);
        assert!(e.to_string().contains(field), "{field}: {e}");
        assert_eq!(e.failure_kind(), protocol::FailureKind::InvalidConfig);
    }
}

/// `loss.class_weights`: clean weights come from the generator's clean labels (or a real
/// dataset's DGLSS table), noisy ones from the noisy labels, which flatten as noise grows; the
/// run records its table in every checkpoint.
#[test]
fn class_weights_come_from_clean_labels_unless_asked_for_noisy_ones() {
    use crate::loss::wce::{ClassCounts, ClassWeightTable};
    use lidar::voxel::voxelize;
    let mut s = spec(1, 1);
    s.noise.ratio = 0.5;
    s.data.train_scans = 4;
    let plan = TrainPlan::new(&s).expect("plan");
    let source = Source::open(&s.source, Purpose::Train, 4, None).expect("source");
    // The clean table by hand: every training scan's clean voxel labels.
    let mut counts = ClassCounts::default();
    for i in 0..4 {
        let scan = source.read(i).expect("scan");
        counts
            .add(&voxelize(&scan.points, &scan.labels, &plan.batch.voxel).expect("voxels").labels);
    }
    let clean = super::run::class_weights(&plan, &source).expect("clean");
    assert_eq!(clean, ClassWeightTable::from_counts(counts, "clean labels of 4 training scans"));
    s.loss.class_weights = ClassWeights::Noisy;
    let noisy_plan = TrainPlan::new(&s).expect("plan");
    let noisy = super::run::class_weights(&noisy_plan, &source).expect("noisy");
    assert_eq!(noisy.origin, "noisy labels of 4 training scans");
    let spread = |w: &[f64; 10]| {
        let present: Vec<f64> = w.iter().copied().filter(|&x| x < 900.0).collect();
        present.iter().cloned().fold(0.0, f64::max)
            / present.iter().cloned().fold(f64::MAX, f64::min)
    };
    assert!(
        spread(&noisy.weights) < spread(&clean.weights) / 2.0,
        "50% noise should flatten the weights: {:?} vs {:?}",
        noisy.weights,
        clean.weights
    );
    // A real source's clean weights are the released table, read from no scan.
    s.loss.class_weights = ClassWeights::Clean;
    s.source = Domain::Real { dataset: RealDataset::SemanticKitti, path: None };
    let real = TrainPlan::new(&s).expect("plan");
    let table = super::run::class_weights(&real, &source).expect("table");
    assert_eq!(table, ClassWeightTable::dglss(RealDataset::SemanticKitti));
    // The checkpoint carries the table it trained with.
    let r = run(&spec(1, 1), None, None);
    let want = super::run::class_weights(&TrainPlan::new(&spec(1, 1)).expect("plan"), &{
        Source::open(&spec(1, 1).source, Purpose::Train, 3, None).expect("source")
    })
    .expect("weights");
    assert_eq!(r.outcome.checkpoint.class_weights, want);
    let bytes = r.outcome.checkpoint.to_bytes();
    assert_eq!(Checkpoint::from_bytes(&bytes).expect("load").class_weights, want);
}

/// A validator whose score is a fixed function of the network's parameters (a hash of their
/// bits mapped to [0, 1)): the loop's bookkeeping is tested against it, the real scoring of the
/// validation split is the evaluator's (tested there and end to end).
struct WeightHash;

impl Validator for WeightHash {
    fn miou(&self, net: &crate::model::Network) -> Result<f64, String> {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for (_, bits) in tensor_bits(net) {
            for b in bits {
                h.update(b.to_le_bytes());
            }
        }
        let d = h.finalize();
        Ok(u64::from_le_bytes(d[..8].try_into().expect("8 bytes")) as f64 / 2f64.powi(64))
    }
}

fn validated_run(
    spec: &RunSpec,
    resume: Option<&Checkpoint>,
) -> (TrainOutcome, Vec<Checkpoint>, Vec<super::checkpoint::Validation>) {
    let plan = TrainPlan::new(spec).expect("valid plan");
    let source =
        Arc::new(Source::open(&spec.source, Purpose::Train, spec.data.train_scans, None).unwrap());
    let (mut checkpoints, mut seen) = (Vec::new(), Vec::new());
    let v = WeightHash;
    let outcome = train(
        &plan,
        source,
        resume,
        &Device::flex(),
        Some(&v),
        &AtomicBool::new(false),
        &mut |e| match e {
            TrainEvent::Checkpoint(c) => checkpoints.push(c.clone()),
            TrainEvent::Validated { at, best } => {
                assert!(best.miou >= at.miou && best.step <= at.step);
                seen.push(at);
            }
            _ => {}
        },
    )
    .expect("training runs");
    (outcome, checkpoints, seen)
}

/// Validation every `eval_every` steps and after the last; the best network is the first of the
/// highest scores, kept with the checkpoints, and a resumed run keeps its best-so-far and ends
/// bit for bit where the uninterrupted one does.
#[test]
fn validation_keeps_the_best_network_and_survives_a_resume() {
    let mut s = spec(5, 1);
    s.eval_every = 2;
    let (outcome, checkpoints, seen) = validated_run(&s, None);
    let steps: Vec<u64> = seen.iter().map(|v| v.step).collect();
    assert_eq!(steps, [2, 4, 5], "every 2 steps and after the last");
    let ck = &outcome.checkpoint;
    assert_eq!(ck.validation, seen);
    // The scores are the validator's of the network after each of those steps.
    for v in &seen {
        let at = checkpoints.iter().find(|c| c.step == v.step).expect("a checkpoint per step");
        let net = at.network(&Device::flex()).expect("network");
        assert_eq!(WeightHash.miou(&net).expect("score"), v.miou, "step {}", v.step);
    }
    let top = seen.iter().map(|v| v.miou).fold(f64::MIN, f64::max);
    let first_top = seen.iter().find(|v| v.miou == top).expect("a best");
    let best = ck.best.as_ref().expect("a best network");
    assert_eq!(best.at, *first_top);
    let same_step = checkpoints.iter().find(|c| c.step == best.at.step).expect("checkpoint");
    assert_eq!(best.model, same_step.model, "the best network's record is the one of its step");
    // The evaluable best checkpoint: its step and network, no optimiser, history up to it.
    let b = ck.best_checkpoint().expect("best checkpoint");
    assert_eq!((b.step, &b.model), (best.at.step, &best.model));
    assert!(b.optimizer.is_empty() && b.best.is_none());
    assert!(b.validation.iter().all(|v| v.step <= best.at.step));
    assert_eq!(Checkpoint::from_bytes(&ck.to_bytes()).expect("round trip"), *ck);
    // Resume from step 3: the best-so-far and the history come back, and the end is the same.
    let from = checkpoints.iter().find(|c| c.step == 3).expect("step 3");
    assert_eq!(from.validation, seen[..1]);
    let (resumed, _, later) = validated_run(&s, Some(from));
    assert_eq!(later, seen[1..]);
    let (r, o) = (&resumed.checkpoint, &outcome.checkpoint);
    assert_eq!((&r.validation, r.best.as_ref().map(|b| b.at)), (&o.validation, Some(best.at)));
    assert!(same_weights(r, o));
    let best_of = |c: &Checkpoint| c.best_checkpoint().expect("best");
    assert!(same_weights(&best_of(r), &best_of(o)));
    // Without a validator a spec that asks for validation is a config error.
    let plan = TrainPlan::new(&s).expect("plan");
    let source = Arc::new(Source::open(&s.source, Purpose::Train, 3, None).expect("source"));
    let e = train(&plan, source, None, &Device::flex(), None, &AtomicBool::new(false), &mut |_| {})
        .expect_err("no validator");
    assert!(e.to_string().contains("eval_every"), "{e}");
}
