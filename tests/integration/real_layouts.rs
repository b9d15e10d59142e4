//! A sweep on real-layout data, end to end, as a user with the datasets on disk runs it:
//! `sweep data synth` writes small SemanticKITTI, nuScenes and SemanticPOSS trees, and
//! `sweep run --data-root` trains and evaluates a smoke run on them with its local peers, to a
//! report. Without the data it refuses at once, naming each dataset it cannot find. The trained
//! network then leaves the tool: `sweep checkpoint export` and `sweep predict` on each layout,
//! whose scores equal the evaluator peers'.

use std::path::Path;
use std::process::{Command, Output};

use integration::sweep_binary;

use crate::cluster::SERIAL;

fn sweep(args: &[&str], cwd: &Path) -> Output {
    Command::new(sweep_binary()).args(args).current_dir(cwd).output().expect("sweep runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn a_smoke_sweep_on_real_layouts_runs_to_a_report_with_local_peers() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    for (domain, dataset, split, count) in [
        ("synthetic-kitti", "semantickitti", "train", "8"),
        ("synthetic-kitti", "semantickitti", "val", "4"),
        ("synthetic-nuscenes", "nuscenes", "val", "4"),
        ("synthetic-poss", "semanticposs", "target", "4"),
    ] {
        let out = root.join(dataset);
        let args = ["data", "synth", "--domain", domain, "--split", split, "--count", count];
        let written = sweep(
            &[&args[..], &["--seed", "3", "--out", out.to_str().unwrap()]].concat(),
            dir.path(),
        );
        assert!(written.status.success(), "{domain} {split}: {}", text(&written.stderr));
    }
    std::fs::write(
        dir.path().join("real.yaml"),
        "name: real\nprofile: smoke\nsource: semantickitti\n\
         targets: [semantickitti, nuscenes, semanticposs]\n\
         base: {method: dglss, noise.ratio: 0.1}\nreport: {layout: table2}\n",
    )
    .unwrap();

    // Without --data-root the local peers could read nothing: refused before anything starts.
    let refused = sweep(&["run", "real.yaml", "--run-dir", "run"], dir.path());
    let err = text(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    for dataset in ["semantickitti", "nuscenes", "semanticposs"] {
        assert!(
            err.contains(&format!(
                "{dataset}: the sweep file gives no path and `sweep run` has no --data-root"
            )),
            "{err}"
        );
    }
    assert!(!dir.path().join("run").exists(), "nothing was started");

    let done = sweep(
        &["run", "real.yaml", "--run-dir", "run", "--data-root", root.to_str().unwrap()],
        dir.path(),
    );
    assert!(done.status.success(), "{}\n{}", text(&done.stdout), text(&done.stderr));
    let report = text(&done.stdout);
    assert!(
        report.contains("ours: semantickitti→{semantickitti, nuscenes, semanticposs}"),
        "{report}"
    );
    assert!(report.lines().any(|l| l.starts_with("0.1") && l.contains("dglss")), "{report}");
    let status = sweep(&["status", "run", "--format", "json"], dir.path());
    let v: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status JSON");
    assert_eq!(v["by_status"]["done"], 1, "{v}");
    // Every target was scored from the files on disk.
    let mut store = coordinator::store::Store::open(&dir.path().join("run")).unwrap();
    let snapshot = store.load().unwrap();
    assert_eq!(snapshot.metrics.len(), 3, "one score per target");

    the_model_leaves_the_tool(dir.path(), &root, &snapshot);

    // Provenance: the training attempt recorded this build's code, and the report says so.
    let this_build = coordinator::provenance::code();
    assert_eq!(v["trained_by"]["current"], this_build.as_str());
    assert_eq!(v["trained_by"]["by_code"][&this_build], 1, "{v}");
    assert_eq!(v["trained_by"]["stale"], 0);
    assert!(
        report.contains(&format!("Trained by: 1 run(s) by {this_build}, this build.")),
        "{report}"
    );
    // A run trained by other code is stale: status counts it and `sweep run` says so.
    let training = snapshot
        .attempts
        .iter()
        .find(|a| a.target_index.is_none() && a.outcome.is_some())
        .expect("a finished training attempt");
    store
        .record_attempt_software(training.attempt, "sweep 0.0.9 (git 0123456789ab) cpu@elsewhere")
        .unwrap();
    drop(store);
    let status = sweep(&["status", "run", "--format", "json"], dir.path());
    let v: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status JSON");
    assert_eq!(v["trained_by"]["stale"], 1, "{v}");
    let again = sweep(
        &["run", "real.yaml", "--run-dir", "run", "--data-root", root.to_str().unwrap()],
        dir.path(),
    );
    assert!(again.status.success(), "{}", text(&again.stderr));
    let err = text(&again.stderr);
    assert!(
        err.contains("note: 1 finished run(s) here were trained by other code than this build"),
        "{err}"
    );
    assert!(
        text(&again.stdout).contains("1 run(s) by sweep 0.0.9 (git 0123456789ab), stale"),
        "{}",
        text(&again.stdout)
    );

    // `--rerun stale` trains it again with this build; the old scores go to the history.
    let data_root = ["--data-root", root.to_str().unwrap()];
    let rerun = sweep(
        &[&["run", "real.yaml", "--run-dir", "run", "--rerun", "stale"][..], &data_root].concat(),
        dir.path(),
    );
    assert!(rerun.status.success(), "{}", text(&rerun.stderr));
    let err = text(&rerun.stderr);
    assert!(
        err.contains(
            "rerun: 1 run(s) stale to train again; 3 old result(s) kept in the store's history"
        ),
        "{err}"
    );
    let status = sweep(&["status", "run", "--format", "json"], dir.path());
    let v: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status JSON");
    assert_eq!(v["trained_by"]["stale"], 0, "{v}");
    assert_eq!(v["by_status"]["done"], 1, "{v}");
    assert_eq!(v["history"]["results"], 3, "{v}");
    let store = coordinator::store::Store::open(&dir.path().join("run")).unwrap();
    let history = store.history().unwrap();
    assert!(history.iter().all(|h| h.reason == "stale"
        && h.software.as_deref() == Some("sweep 0.0.9 (git 0123456789ab) cpu@elsewhere")
        && h.final_step == Some(20)));
    // The same scores came back (training is deterministic), now by this build.
    let mut old: Vec<_> = history.iter().map(|h| h.score.clone().unwrap()).collect();
    let mut new = store.load().unwrap().metrics;
    let key = |m: &coordinator::scheduler::StoredMetric| (m.target_index, m.checkpoint_kind.name());
    old.sort_by_key(key);
    new.sort_by_key(key);
    assert_eq!(old, new);
    drop(store);

    // --only names runs to train again whatever their state; a name that matches none is refused.
    let refused = sweep(
        &[&["run", "real.yaml", "--run-dir", "run", "--only", "nosuch"][..], &data_root].concat(),
        dir.path(),
    );
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        text(&refused.stderr).contains("--only `nosuch`: no run has that label"),
        "{}",
        text(&refused.stderr)
    );
    let id = snapshot.runs[0].id.to_string();
    let only = sweep(
        &[&["run", "real.yaml", "--run-dir", "run", "--only", &id[..8]][..], &data_root].concat(),
        dir.path(),
    );
    assert!(only.status.success(), "{}", text(&only.stderr));
    let exported = sweep(&["export", "run", "--out", "export"], dir.path());
    assert!(exported.status.success(), "{}", text(&exported.stderr));
    let csv = std::fs::read_to_string(dir.path().join("export/history.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 6, "{csv}");
    assert!(lines[0].starts_with("run,label,seed,archived_at,reason,status,software"), "{csv}");
    assert_eq!(lines.iter().filter(|l| l.contains(",stale,done,")).count(), 3, "{csv}");
    assert_eq!(lines.iter().filter(|l| l.contains(",only,done,")).count(), 3, "{csv}");
    // TensorBoard shows the run once, as the store has it now.
    let tb = dir.path().join("run/tensorboard");
    let files: Vec<_> = walk(&tb);
    assert_eq!(files.len(), 1, "{files:?}");
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}

/// `sweep checkpoint export` of the run, then `sweep predict` with the exported file on each
/// layout: the prediction files are where each devkit looks, and their scores are the ones the
/// sweep's evaluator peers stored for the same scans, to the last bit.
fn the_model_leaves_the_tool(dir: &Path, root: &Path, snapshot: &coordinator::scheduler::Snapshot) {
    let run_id = snapshot.runs[0].id.to_string();
    let exported = sweep(
        &["checkpoint", "export", &run_id[..8], "--run-dir", "run", "--out", "model.safetensors"],
        dir,
    );
    assert!(exported.status.success(), "{}", text(&exported.stderr));
    let said = text(&exported.stderr);
    assert!(said.contains("(final checkpoint, step 20)") && said.contains("162 tensors"), "{said}");
    let bytes = std::fs::read(dir.join("model.safetensors")).unwrap();
    let (_, info) = trainer::export::from_safetensors(&bytes, &Default::default())
        .expect("the export reads back");
    assert_eq!(info.step, 20);

    use evaluator::{Confusion, ScoringRule};
    let rules =
        [lidar::Dataset::SemanticKitti, lidar::Dataset::NuScenes, lidar::Dataset::SemanticPoss];
    let stored: Vec<f64> = (0..3u32)
        .map(|t| {
            let m = snapshot.metrics.iter().find(|m| m.target_index == t).expect("scored");
            let rule = ScoringRule::of(rules[t as usize]);
            Confusion::from_wire(&m.confusion).unwrap().score(rule).miou
        })
        .collect();
    for (t, (dataset, split, file)) in [
        ("semantickitti", "val", "sequences/08/predictions/000000.label"),
        ("nuscenes", "val", "lidarseg/val/"),
        ("semanticposs", "target", "sequences/03/predictions/000000.label"),
    ]
    .into_iter()
    .enumerate()
    {
        let out = format!("pred-{dataset}");
        let path = root.join(dataset);
        let predicted = sweep(
            &[
                "predict",
                "--checkpoint",
                "model.safetensors",
                "--dataset",
                dataset,
                "--path",
                path.to_str().unwrap(),
                "--out",
                &out,
            ],
            dir,
        );
        assert!(predicted.status.success(), "{dataset}: {}", text(&predicted.stderr));
        let scores: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(&out).join("predict.json")).unwrap())
                .unwrap();
        assert_eq!(scores["split"], split);
        assert_eq!(scores["scans"], 4, "{dataset}");
        assert_eq!(scores["miou"].as_f64(), Some(stored[t]), "{dataset}: the evaluator's score");
        assert!(dir.join(&out).join(file).exists(), "{dataset}: {file}");
    }
    unlabelled_test_split_is_predicted(dir, root);

    // nuScenes files are named by the ground truth's sample_data token, one u8 per point.
    let nu = std::fs::read_dir(dir.join("pred-nuscenes/lidarseg/val")).unwrap();
    let names: Vec<String> = nu.map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names.len(), 4, "{names:?}");
    for name in &names {
        let token = name.strip_suffix("_lidarseg.bin").expect("lidarseg name");
        let truth = std::fs::read_dir(root.join("nuscenes/lidarseg"))
            .unwrap()
            .flat_map(|v| std::fs::read_dir(v.unwrap().path()).unwrap())
            .map(|e| e.unwrap().path())
            .find(|p| p.file_name().unwrap().to_str().unwrap() == name)
            .unwrap_or_else(|| panic!("{token}: no ground-truth file of that name"));
        let (ours, theirs) = (
            std::fs::read(dir.join("pred-nuscenes/lidarseg/val").join(name)),
            std::fs::read(&truth),
        );
        assert_eq!(ours.unwrap().len(), theirs.unwrap().len(), "{name}: one byte per point");
    }

    // A run that has not been trained has nothing to export: a store with the sweep registered
    // and nothing run.
    let sweep_file = dir.join("real.yaml");
    let untrained = spec::load(&sweep_file).unwrap();
    let runs: Vec<spec::Run> = untrained.runs().collect();
    let mut store = coordinator::store::Store::open(&dir.join("untrained")).unwrap();
    store.register(untrained.name(), &runs).unwrap();
    let yaml = std::fs::read_to_string(&sweep_file).unwrap();
    let file =
        coordinator::store::SweepFile { path: "real.yaml".into(), text: yaml, sets: Vec::new() };
    store.record_sweep_file(untrained.name(), &file).unwrap();
    drop(store);
    let short = &run_id[..8];

    // Bad input names what is wrong, with status 2, and writes nothing.
    let no_checkpoint =
        format!("run {short} (seed 0) has no final checkpoint in untrained (status: pending)");
    for (args, says) in [
        (
            vec!["checkpoint", "export", short, "--run-dir", "untrained", "--out", "x.st"],
            no_checkpoint.as_str(),
        ),
        (
            vec!["checkpoint", "export", "no such run", "--run-dir", "run", "--out", "x.st"],
            "`no such run`: no run has that label",
        ),
        (
            vec![
                "predict",
                "--checkpoint",
                "real.yaml",
                "--dataset",
                "synthetic-kitti",
                "--out",
                "p",
            ],
            "neither a checkpoint (no DGNLCKPT magic) nor a SafeTensors file",
        ),
        (
            vec![
                "predict",
                "--checkpoint",
                "model.safetensors",
                "--dataset",
                "semantickitti",
                "--out",
                "p",
            ],
            "--dataset semantickitti needs --path DIR",
        ),
        (
            vec![
                "predict",
                "--checkpoint",
                "model.safetensors",
                "--dataset",
                "kitti",
                "--out",
                "p",
            ],
            "--dataset kitti: unknown; one of synthetic-kitti",
        ),
    ] {
        let refused = sweep(&args, dir);
        assert_eq!(refused.status.code(), Some(2), "{args:?}: {}", text(&refused.stderr));
        assert!(text(&refused.stderr).contains(says), "{args:?}: {}", text(&refused.stderr));
    }
    assert!(!dir.join("x.st").exists() && !dir.join("p").exists());
}

/// SemanticKITTI's `test` split publishes no labels: `sweep data check` checks its points files
/// alone and `sweep predict` writes the benchmark server's files and scores nothing. Each test
/// sequence (11–21) here holds the val split's scan 08/000000 without a labels folder, so its
/// prediction must be the val prediction of the same scan, byte for byte.
fn unlabelled_test_split_is_predicted(dir: &Path, root: &Path) {
    let kitti = root.join("semantickitti");
    let test_root = dir.join("kitti-test");
    let points = std::fs::read(kitti.join("sequences/08/velodyne/000000.bin")).unwrap();
    for seq in 11..=21 {
        let velodyne = test_root.join(format!("sequences/{seq}/velodyne"));
        std::fs::create_dir_all(&velodyne).unwrap();
        std::fs::write(velodyne.join("000000.bin"), &points).unwrap();
    }
    let test_root = test_root.to_str().unwrap();

    let check = sweep(
        &["data", "check", "--dataset", "semantic-kitti", "--root", test_root, "--split", "test"],
        dir,
    );
    assert!(check.status.success(), "{}", text(&check.stderr));
    let said = text(&check.stdout);
    let n = points.len() / 16;
    assert!(
        said.contains(&format!("11 scans, {} points", 11 * n)) && said.contains("0 problems"),
        "{said}"
    );

    let predicted = sweep(
        &[
            "predict",
            "--checkpoint",
            "model.safetensors",
            "--dataset",
            "semantickitti",
            "--path",
            test_root,
            "--split",
            "test",
            "--out",
            "pred-test",
        ],
        dir,
    );
    assert!(predicted.status.success(), "{}", text(&predicted.stderr));
    assert!(text(&predicted.stderr).contains("has no labels, so nothing is scored"));
    let scores: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("pred-test/predict.json")).unwrap())
            .unwrap();
    assert_eq!(
        (&scores["labelled"], &scores["miou"], &scores["scored_points"], &scores["points"]),
        (
            &serde_json::json!(false),
            &serde_json::Value::Null,
            &serde_json::json!(0),
            &serde_json::json!(11 * n)
        ),
    );
    let val = std::fs::read(dir.join("pred-semantickitti/sequences/08/predictions/000000.label"));
    let val = val.unwrap();
    assert_eq!(val.len(), 4 * n, "one u32 per point");
    for seq in 11..=21 {
        let ours = dir.join(format!("pred-test/sequences/{seq}/predictions/000000.label"));
        let ours = std::fs::read(ours).unwrap();
        assert!(ours == val, "sequence {seq}: the test split's prediction of the val scan differs");
    }
}
