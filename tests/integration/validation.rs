//! Validation during training, end to end: `sweep run` on a validated sweep scores the source's
//! validation split every `eval_every` steps, keeps the best checkpoint beside the final one,
//! evaluates both on every target, stores the validation curve, and the report says which
//! checkpoint its numbers are of and draws the curve.

use std::process::Command;

use coordinator::store::Store;
use integration::{sweep_binary, temp_dir};
use protocol::CheckpointKind;

/// One DuNe run at 50% noise on the smoke profile, validated every 5 of its 20 steps.
const SWEEP: &str = "name: validated
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti, synthetic-poss]
base: {method: dune, noise.ratio: 0.5, branch: weak, eval_every: 5}
seeds: [0]
report: {layout: table2}
";

#[test]
fn a_validated_run_keeps_and_reports_its_best_checkpoint() {
    let dir = temp_dir("validated").expect("temp dir");
    let file = dir.path().join("validated.yaml");
    std::fs::write(&file, SWEEP).expect("sweep file");
    let run_dir = dir.path().join("run");
    let output = Command::new(sweep_binary())
        .args(["run", file.to_str().expect("utf-8"), "--run-dir", run_dir.to_str().expect("utf-8")])
        .output()
        .expect("sweep runs");
    let log = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "sweep run failed:\n{log}");

    let store = Store::open(&run_dir).expect("store");
    let snapshot = store.load().expect("snapshot");
    let validation = store.validation().expect("validation rows");
    let steps: Vec<u64> = validation.iter().map(|(_, v)| v.step).collect();
    assert_eq!(steps, [5, 10, 15, 20], "every 5 steps and after the last");
    assert!(validation.iter().all(|(_, v)| (0.0..=1.0).contains(&v.miou)), "{validation:?}");

    let run = &snapshot.runs[0];
    let (fin, best) = (run.final_checkpoint.expect("final"), run.best_checkpoint.expect("best"));
    // The best checkpoint is the first of the highest validation scores.
    let top = validation.iter().map(|(_, v)| v.miou).fold(f64::MIN, f64::max);
    let first_top = validation.iter().find(|(_, v)| v.miou == top).expect("a best").1.step;
    assert_eq!(best.step, first_top, "{validation:?}");

    // The last validation scored the final network on the source's validation split, which is
    // also target 0: the evaluator's score of the final checkpoint there is the same number.
    let score = |kind: CheckpointKind, target: u32| {
        let m = snapshot
            .metrics
            .iter()
            .find(|m| m.checkpoint_kind == kind && m.target_index == target)
            .unwrap_or_else(|| panic!("no {} score on target {target}", kind.name()));
        let c = evaluator::Confusion::from_wire(&m.confusion).expect("matrix");
        c.score(evaluator::ScoringRule::AllClasses).miou
    };
    let last = validation.last().expect("scores").1.miou;
    assert!((score(CheckpointKind::Final, 0) - last).abs() < 1e-9, "{last} vs final K score");

    let bests = snapshot.metrics.iter().filter(|m| m.checkpoint_kind == CheckpointKind::Best);
    if best.hash == fin.hash {
        assert_eq!(bests.count(), 0, "the final checkpoint scored best: evaluated once");
    } else {
        assert_eq!(bests.count(), 2, "the best checkpoint is scored on both targets");
        let at_best = validation.iter().find(|(_, v)| v.step == best.step).expect("score").1;
        assert!((score(CheckpointKind::Best, 0) - at_best.miou).abs() < 1e-9);
    }

    // The report says which checkpoint it shows and draws the validation curve.
    let report = std::fs::read_to_string(run_dir.join("report").join("report.md")).expect("md");
    assert!(report.contains("report.checkpoint: best"), "{report}");
    let charts: Vec<String> = std::fs::read_dir(run_dir.join("report"))
        .expect("report folder")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .collect();
    assert!(
        charts.iter().any(|n| n.starts_with("val-1-") && n.ends_with(".png")),
        "no validation curve among {charts:?}"
    );
    assert!(log.contains("validated"), "the trainer logs each validation:\n{log}");
}
