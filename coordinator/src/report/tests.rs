//! Report tests: hand-computed means, deviations, AM/HM and paper deltas, the embedded paper
//! tables, and snapshots of the four layouts rendered from fixed stores (runs registered from
//! a sweep file in the test, scores with known confusion counts applied to a real store).

use protocol::run::{Branch, Method};
use protocol::{ConfusionMatrix, Id};

use super::model::{self, Collected, Report, mean_std};
use super::paper::{Paper, PaperTable, Recipe};
use super::table;
use super::{ReportError, charts, generate, load_sweep, render};
use crate::scheduler::{Action, Record, RunStatus, Snapshot, StoredMetric};
use crate::store::tests::TempDir;
use crate::store::{CurvePoint, Store};
use spec::{self, Run, Sweep};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

/// A confusion matrix whose classes `present` (1-based) each have 10 points predicted right,
/// and `off` points of class 1 predicted as class 2 (when 1 is present).
fn matrix(present: &[u8], off: u64) -> ConfusionMatrix {
    let mut counts = vec![0u64; 100];
    for &c in present {
        let c = usize::from(c) - 1;
        counts[c * 10 + c] = 10;
    }
    if present.contains(&1) {
        counts[1] = off;
    }
    ConfusionMatrix { classes: 10, counts }
}

/// A store in `dir` holding `sweep`'s runs, with the scores `score(run, target)` gives (`None`
/// leaves the score out and the run training); runs with every score are done.
fn fixture(
    dir: &TempDir,
    sweep: &Sweep,
    score: impl Fn(&Run, usize) -> Option<ConfusionMatrix>,
) -> Snapshot {
    let runs: Vec<Run> = sweep.runs().collect();
    let mut store = Store::open(dir.path()).expect("store opens");
    store.register(sweep.name(), &runs).expect("runs register");
    let mut actions = Vec::new();
    for run in &runs {
        let id = Id::from(run.id);
        let mut all = true;
        for t in 0..run.spec.targets.len() {
            match score(run, t) {
                Some(confusion) => actions.push(Action::Persist(Record::Metric(StoredMetric {
                    run: id,
                    target_index: t as u32,
                    checkpoint_kind: protocol::CheckpointKind::Final,
                    confusion,
                    scans: 4,
                }))),
                None => all = false,
            }
        }
        let status = if all { RunStatus::Done } else { RunStatus::Training };
        actions.push(Action::Persist(Record::RunState { run: id, status, note: None }));
    }
    store.apply(1, &actions).expect("scores apply");
    store.load().expect("store loads")
}

fn sweep(text: &str) -> Sweep {
    spec::parse(text).expect("test sweep parses")
}

fn report_of(sweep: &Sweep, snapshot: &Snapshot) -> (Collected, Report) {
    let collected = model::collect(sweep, snapshot);
    let report = table::build(&collected, &Paper::embedded());
    (collected, report)
}

const HEAD: &str = "profile: smoke\nsource: synthetic-kitti\n\
     targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]\n";

#[test]
fn mean_and_sample_std_are_hand_computed() {
    let (m, s) = mean_std(&[1.0, 2.0, 3.0, 4.0]);
    assert!(close(m.expect("mean"), 2.5));
    // Sample variance: (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3.
    assert!(close(s.expect("std"), (5.0f64 / 3.0).sqrt()));
    assert_eq!(mean_std(&[7.0]), (Some(7.0), None), "one seed: no std");
    assert_eq!(mean_std(&[]), (None, None));
}

#[test]
fn the_embedded_paper_tables_parse_and_rows_are_found_by_recipe() {
    let paper = Paper::embedded();
    assert_eq!(paper.classes.len(), 10);
    assert_eq!(paper.classes[0], "car");
    let dglss = Recipe::published(Method::Dglss, 0.05);
    let t1 = paper.find(PaperTable::Table1, &dglss).expect("Table I has 5% DGLSS");
    assert_eq!(t1.miou_on('N'), Some(36.42));
    let dune = Recipe::published(Method::Dune, 0.5);
    assert_eq!(dune.branch, Branch::Weak, "DuNe's branch is weak above 20% noise");
    let t2 = paper.find(PaperTable::Table2, &dune).expect("Table II has 50% DuNe");
    assert_eq!(t2.miou_on('K'), Some(52.37));
    // The same recipe is in Table III with per-class values; POSS's unscored classes are null.
    let t3 = paper.find(PaperTable::Table3, &dune).expect("Table III has 50% DuNe");
    assert_eq!(t3.iou_on('P', 0), Some(54.58));
    assert_eq!(t3.iou_on('P', 2), None);
    // Table IV: "10% Noise weak branch" is DuNe (PolarMix and NPN on) with the weak branch.
    let weak = Recipe { branch: Branch::Weak, ..Recipe::published(Method::Dune, 0.1) };
    let t4 = paper.find(PaperTable::Table4, &weak).expect("Table IV has the weak-branch row");
    assert_eq!(t4.name, "10% Noise weak branch");
    assert_eq!(t4.miou_on('P'), Some(48.53));
    // Not in Table I: DuNe; not anywhere: 30% noise.
    assert!(paper.find(PaperTable::Table1, &Recipe::published(Method::Dune, 0.1)).is_none());
    assert!(paper.find(PaperTable::Table2, &Recipe::published(Method::Dune, 0.3)).is_none());
}

#[test]
fn am_hm_are_per_seed_then_averaged_and_the_delta_is_ours_minus_published() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: hand\n{HEAD}base: {{method: dune, noise.ratio: 0.1, branch: strong}}\n\
         seeds: [0, 1]\nreport: {{layout: table2}}\n"
    ));
    // Seed 0: K 60%, N 30%, P 80% (car, bicycle, pedestrian, drivable of five scored classes).
    // Seed 1: K 50%, N 10%, P 20% (car only).
    let snapshot = fixture(&dir, &s, |run, t| {
        let present: &[u8] = match (run.spec.seed, t) {
            (0, 0) => &[1, 2, 3, 4, 5, 6],
            (0, 1) => &[1, 2, 3],
            (0, _) => &[1, 2, 3, 4, 5, 6, 7],
            (_, 0) => &[1, 2, 3, 4, 5],
            (_, 1) => &[1],
            (_, _) => &[1],
        };
        Some(matrix(present, 0))
    });
    let (_, report) = report_of(&s, &snapshot);
    assert_eq!(report.value_columns, ["K", "N", "P", "AM(K,N)", "HM(K,N)", "AM(all)", "HM(all)"]);
    let row = &report.rows[0];
    assert_eq!((row.runs, row.seeds.clone()), (2, vec![0, 1]));
    assert_eq!(row.paper_row.as_deref(), Some("dune 10% noise"));
    let [k, n, p, am, hm, am_all, hm_all] = &row.cells[..] else { panic!("seven cells") };
    assert!(close(k.mean.expect("K"), 55.0));
    assert!(close(k.std.expect("K std"), 50f64.sqrt()), "sample std of 60, 50");
    assert!(close(n.mean.expect("N"), 20.0));
    assert!(close(p.mean.expect("P"), 50.0));
    assert!(close(am.mean.expect("AM"), 37.5));
    // HM per seed: 2·60·30/90 = 40 and 2·50·10/60 = 16.67; their mean, not HM(55, 20) = 29.33.
    assert!(close(hm.mean.expect("HM"), (40.0 + 100.0 / 6.0) / 2.0));
    assert!(close(am_all.mean.expect("AM all"), ((60.0 + 30.0 + 80.0) / 3.0 + 80.0 / 3.0) / 2.0));
    let hm3 = |a: f64, b: f64, c: f64| 3.0 / (1.0 / a + 1.0 / b + 1.0 / c);
    assert!(close(
        hm_all.mean.expect("HM all"),
        (hm3(60.0, 30.0, 80.0) + hm3(50.0, 10.0, 20.0)) / 2.0
    ));
    // Published DuNe at 10%: K 56.86, N 42.28; AM(K,N) recomputed from them.
    assert_eq!(k.paper, Some(56.86));
    assert!(close(k.delta.expect("delta"), 55.0 - 56.86));
    assert!(close(am.paper.expect("paper AM"), (56.86 + 42.28) / 2.0));
    assert!(close(hm.paper.expect("paper HM"), 2.0 * 56.86 * 42.28 / (56.86 + 42.28)));
    assert!(report.provenance.starts_with("published: DGLSS-NL paper, real SemanticKITTI→{K,N,P}"));
    assert!(
        report.provenance.contains("ours: synthetic-kitti→{synthetic-kitti, synthetic-nuscenes")
    );
}

#[test]
fn a_clean_paste_row_is_a_diagnostic_beside_no_published_value_and_in_no_claim() {
    use super::claims::claims;
    let dir = TempDir::new("clean-paste");
    // DGLSS (Table II has no row of it) and DuNe at 50 %, DuNe with the paper's paste and, on
    // both branches, with the diagnostic's.
    let s = sweep(&format!(
        "name: diag\n{HEAD}base: {{noise.ratio: 0.5, polarmix: true}}\naxes:\n  - cases:\n\
         \x20     - {{method: dglss, polarmix: false}}\n\
         \x20     - {{method: dune, branch: weak}}\n\
         \x20     - {{method: dune, branch: weak, polarmix_variant: clean-paste}}\n\
         \x20     - {{method: dune, branch: strong, polarmix_variant: clean-paste}}\n\
         seeds: [0, 1]\nreport: {{layout: table2, columns: [method, branch, polarmix_variant]}}\n"
    ));
    let snapshot = fixture(&dir, &s, |_, _| Some(matrix(&[1, 2, 3], 0)));
    let (collected, report) = report_of(&s, &snapshot);
    let strings = |v: [&str; 3]| v.map(String::from).to_vec();
    let rows: Vec<(Vec<String>, Option<&str>)> =
        report.rows.iter().map(|r| (r.groups.clone(), r.paper_row.as_deref())).collect();
    assert_eq!(
        rows,
        [
            (strings(["dglss", "none", "paper"]), None),
            (strings(["dune", "weak", "paper"]), Some("dune 50% noise")),
            (strings(["dune", "weak", "clean-paste"]), None),
            (strings(["dune", "strong", "clean-paste"]), None),
        ]
    );
    assert!(report.rows[2].cells.iter().all(|c| c.paper.is_none() && c.delta.is_none()));
    assert!(report.notes.iter().any(|n| n.starts_with("Rows with polarmix_variant: clean-paste")));
    // The clean-paste setting has a branch pair, which would make a branch claim: left out.
    let found = claims(&collected, &snapshot);
    assert!(!found.is_empty());
    for claim in &found {
        for test in &claim.tests {
            for side in [&test.a, &test.b] {
                assert!(!side.name.contains("clean-paste"), "{}: {}", claim.source, side.name);
            }
        }
    }
}

#[test]
fn table1_snapshot() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: t1\n{HEAD}base: {{method: dglss}}\n\
         axes:\n  - product: {{noise.ratio: [0.0, 0.1, 0.3]}}\nseeds: 2\nreport: {{layout: table1}}\n"
    ));
    let snapshot = fixture(&dir, &s, |run, t| {
        let k = 3 + ((run.index as usize + 2 * t) % 6) as u8;
        Some(matrix(&(1..=k).collect::<Vec<_>>(), run.index))
    });
    let (collected, report) = report_of(&s, &snapshot);
    insta::assert_snapshot!("table1_text", render::text(&report));
    insta::assert_snapshot!("table1_csv", render::csv(&report));
    insta::assert_snapshot!("table1_json", render::json(&report));
    // Fig. 1 is drawn: three noise ratios, one series (dglss) per target.
    let fig = charts::noise_charts(&collected);
    assert_eq!(
        fig.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
        ["fig1-K", "fig1-N", "fig1-P"]
    );
    let charts::ChartKind::Line(l) = &fig[0].kind else { panic!("a line chart") };
    assert_eq!(l.series.len(), 1);
    assert_eq!(l.series[0].points.iter().map(|p| p.0).collect::<Vec<_>>(), [0.0, 10.0, 30.0]);
}

#[test]
fn table2_snapshot_with_a_missing_score() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: t2\n{HEAD}axes:\n  - product: {{noise.ratio: [0.1, 0.5], method: [npn, dune]}}\n\
         overrides:\n  - when: {{method: dune, noise.ratio: {{le: 0.2}}}}\n    set: {{branch: strong}}\n\
         \x20 - when: {{method: dune, noise.ratio: {{ge: 0.5}}}}\n    set: {{branch: weak}}\n\
         seeds: [0, 1]\nreport: {{layout: table2}}\n"
    ));
    let snapshot = fixture(&dir, &s, |run, t| {
        // The last run has not been evaluated on POSS yet.
        if run.index == 7 && t == 2 {
            return None;
        }
        let k = 2 + ((run.index as usize * 3 + t) % 8) as u8;
        Some(matrix(&(1..=k).collect::<Vec<_>>(), 5))
    });
    let (_, report) = report_of(&s, &snapshot);
    insta::assert_snapshot!("table2_text", render::text(&report));
    insta::assert_snapshot!("table2_markdown", render::markdown(&report));
    let last = report.rows.last().expect("rows");
    assert_eq!(last.cells[2].n, 1, "one of two seeds has a POSS score");
    assert!(report.notes.iter().any(|n| n.contains("1 of 24")), "{:?}", report.notes);
}

#[test]
fn table3_snapshot() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: t3\n{HEAD}axes:\n  - cases:\n      - {{method: dglss, noise.ratio: 0.1}}\n\
         \x20     - {{method: dune, noise.ratio: 0.1, branch: strong}}\n\
         report: {{layout: table3}}\n"
    ));
    let snapshot = fixture(&dir, &s, |run, t| {
        let present: Vec<u8> =
            (1..=10).filter(|c| !(c + run.index as u8 + t as u8).is_multiple_of(3)).collect();
        Some(matrix(&present, 3))
    });
    let (collected, report) = report_of(&s, &snapshot);
    insta::assert_snapshot!("table3_text", render::text(&report));
    insta::assert_snapshot!("table3_csv", render::csv(&report));
    // POSS rows: the unscored classes are n/a, not missing.
    let poss = &report.rows[2];
    assert_eq!(poss.groups.last().map(String::as_str), Some("P"));
    assert!(!poss.cells[2].scored && poss.cells[0].scored);
    let bars = charts::class_charts(&collected);
    let charts::ChartKind::Bar(b) = &bars[2].kind else { panic!("a bar chart") };
    assert_eq!(b.categories, ["car", "bicycle", "pedestrian", "drivable-surface", "terrain"]);
    assert_eq!(b.groups.len(), 2);
}

#[test]
fn table4_snapshot() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: t4\n{HEAD}base: {{method: dune, noise: {{kind: symmetric}}}}\naxes:\n  - cases:\n\
         \x20     - {{label: \"10% DGLSS\", method: dglss, polarmix: false, npn: false, noise.ratio: 0.1}}\n\
         \x20     - {{label: \"10% DGLSS + NPN\", method: dglss, npn: true, noise.ratio: 0.1}}\n\
         \x20     - {{label: \"10% Noise weak branch\", noise.ratio: 0.1, branch: weak}}\n\
         \x20     - {{label: \"30% DuNe\", noise.ratio: 0.3, branch: weak}}\n\
         seeds: [0, 1, 2]\nreport: {{layout: table4, columns: [label, polarmix, npn, branch]}}\n"
    ));
    let snapshot = fixture(&dir, &s, |run, t| {
        let k = 1 + ((run.index as usize + 5 * t) % 10) as u8;
        Some(matrix(&(1..=k).collect::<Vec<_>>(), run.spec.seed))
    });
    let (_, report) = report_of(&s, &snapshot);
    insta::assert_snapshot!("table4_text", render::text(&report));
    insta::assert_snapshot!("table4_json", render::json(&report));
    let names: Vec<Option<&str>> = report.rows.iter().map(|r| r.paper_row.as_deref()).collect();
    assert_eq!(
        names,
        [Some("10% DGLSS"), Some("10% DGLSS + NPN"), Some("10% Noise weak branch"), None]
    );
}

#[test]
fn training_curves_become_a_loss_chart_and_an_lr_chart_per_run() {
    let dir = TempDir::new("report");
    let s = sweep(&format!("name: c\n{HEAD}base: {{method: dglss}}\nseeds: 2\n"));
    let snapshot = fixture(&dir, &s, |_, _| None);
    let runs: Vec<Run> = s.runs().collect();
    let run = Id::from(runs[1].id);
    let point = |step: u64, loss: f64| CurvePoint {
        run,
        step,
        lr: 0.01 / (step as f64),
        losses: vec![("wce".into(), loss), ("total".into(), loss * 2.0)],
    };
    let curves = [point(20, 1.0), point(10, 2.0), point(30, f64::NAN)];
    let collected = model::collect(&s, &snapshot);
    let out = charts::curve_charts(&collected, &curves, &[]);
    assert_eq!(
        out.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
        ["curves-1-noise-ratio-0-method-dglss-seed1", "lr-1-noise-ratio-0-method-dglss-seed1"]
    );
    // A row with validated runs gets one validation chart, a line per validated seed, in %, by
    // step, before the runs' own charts.
    let val = |run, step, miou| (run, protocol::ValidationScore { step, miou });
    let run0 = Id::from(runs[0].id);
    let scores = [val(run, 20, 0.25), val(run0, 10, 0.125), val(run, 10, 0.5)];
    let with = charts::curve_charts(&collected, &curves, &scores);
    assert_eq!(
        with.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
        [
            "val-1-noise-ratio-0-method-dglss",
            "curves-1-noise-ratio-0-method-dglss-seed1",
            "lr-1-noise-ratio-0-method-dglss-seed1"
        ]
    );
    let charts::ChartKind::Line(v) = &with[0].kind else { panic!("a line chart") };
    let names: Vec<&str> = v.series.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["seed 0", "seed 1"]);
    assert_eq!(v.series[0].points, [(10.0, 12.5)]);
    assert_eq!(v.series[1].points, [(10.0, 50.0), (20.0, 25.0)]);
    assert!(with[0].caption.contains("synthetic-kitti val"), "{}", with[0].caption);
    let charts::ChartKind::Line(loss) = &out[0].kind else { panic!("a line chart") };
    assert_eq!(loss.series[0].name, "wce");
    // Sorted by step; the NaN of step 30 is left out of the losses but not of the lr.
    assert_eq!(loss.series[0].points, [(10.0, 2.0), (20.0, 1.0)]);
    let charts::ChartKind::Line(lr) = &out[1].kind else { panic!("a line chart") };
    assert_eq!(lr.series[0].points.len(), 3);
}

#[test]
fn generate_writes_every_file_and_load_sweep_names_what_is_missing() {
    let dir = TempDir::new("report");
    let text = format!("name: g\n{HEAD}base: {{method: dune, noise.ratio: 0.1, branch: strong}}\n");
    let s = sweep(&text);
    let err = load_sweep(dir.path(), None).expect_err("no store yet");
    assert!(matches!(err, ReportError::NoStore(_)), "{err}");
    fixture(&dir, &s, |_, t| Some(matrix(&[1, 2, 3][..=t], 1)));
    let err = load_sweep(dir.path(), None).expect_err("no recorded sweep file");
    assert!(err.to_string().contains("sweep.db") && err.to_string().contains("--sweep"), "{err}");
    let mut store = Store::open(dir.path()).expect("store");
    let recorded = crate::store::SweepFile {
        path: "sweeps/g.yaml".into(),
        text: text.clone(),
        sets: Vec::new(),
    };
    store.record_sweep_file("g", &recorded).expect("recorded");
    drop(store);
    let loaded = load_sweep(dir.path(), None).expect("the recorded file loads");
    assert_eq!(loaded.name(), "g");
    // The recorded `--set`s are applied again.
    let with_sets = crate::store::SweepFile { sets: vec!["seeds=2".into()], ..recorded.clone() };
    Store::open(dir.path()).expect("store").record_sweep_file("g", &with_sets).expect("recorded");
    assert_eq!(load_sweep(dir.path(), None).expect("loads").seed_count(), 2);
    Store::open(dir.path()).expect("store").record_sweep_file("g", &recorded).expect("recorded");
    let other = dir.path().join("other.yaml");
    std::fs::write(&other, format!("name: other\n{HEAD}")).expect("write");
    let err = load_sweep(dir.path(), Some(&other)).expect_err("another sweep");
    assert!(err.to_string().contains("`g`") && err.to_string().contains("`other`"), "{err}");

    let out = dir.path().join("report");
    let generated =
        generate(dir.path(), &loaded, &out, super::Options::default()).expect("report written");
    let names: Vec<String> = generated
        .files
        .iter()
        .map(|p| p.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string())
        .collect();
    for want in
        ["report.md", "report.csv", "report.json", "report.html", "classes-K.svg", "classes-P.png"]
    {
        assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("json"))
            .expect("valid");
    assert_eq!(json["rows"][0]["cells"][0]["paper"], 56.86);
    let html = std::fs::read_to_string(out.join("report.html")).expect("html");
    assert!(html.contains("real SemanticKITTI"), "the page carries the provenance");
    let png = std::fs::read(out.join("classes-K.png")).expect("png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

/// A report written again into the same folder removes the files the earlier one wrote and this
/// one does not (listed in `report.files`), and nothing else: not a user's own PNG there, not a
/// listed name outside the folder.
#[test]
fn a_new_report_removes_only_the_stale_files_of_the_earlier_one() {
    let dir = TempDir::new("report");
    let s = sweep(&format!("name: m\n{HEAD}base: {{method: dglss}}\n"));
    fixture(&dir, &s, |_, _| Some(matrix(&[1], 0)));
    let out = dir.path().join("report");
    std::fs::create_dir_all(&out).expect("out");
    let outside = dir.path().join("escape.png");
    for f in [out.join("val-gone-K.png"), out.join("mine.png"), outside.clone()] {
        std::fs::write(f, b"x").expect("write");
    }
    let listed = "report.md\nval-gone-K.png\n../escape.png\n/etc/hostname\n";
    std::fs::write(out.join(super::MANIFEST), listed).expect("manifest");
    let generated = generate(dir.path(), &s, &out, super::Options::default()).expect("report");
    assert!(!out.join("val-gone-K.png").exists(), "the stale chart is removed");
    assert!(out.join("mine.png").exists() && outside.exists(), "files it never wrote stay");
    assert!(out.join("report.md").exists(), "a file written again stays");
    let manifest = std::fs::read_to_string(out.join(super::MANIFEST)).expect("manifest");
    let names: Vec<&str> = manifest.lines().collect();
    assert_eq!(names.len(), generated.files.len());
    for f in &generated.files {
        let name = f.file_name().and_then(|n| n.to_str()).expect("a name");
        assert!(names.contains(&name), "{name} listed in {names:?}");
    }
}

#[test]
fn figures_name_what_is_missing_instead_of_failing() {
    let dir = TempDir::new("report");
    let s = sweep(&format!(
        "name: f\n{HEAD}base: {{method: dglss}}\naxes:\n  - product: {{steps: [1, 2]}}\n"
    ));
    let snapshot = fixture(&dir, &s, |_, _| None);
    let runs: Vec<Run> = s.runs().collect();
    // The first row's run is trained, but its checkpoint file is not in the artifact store.
    let ckpt = protocol::CheckpointRef { hash: protocol::Sha256([3; 32]), step: 1, size: 9 };
    let mut store = Store::open(dir.path()).expect("store");
    let run = Id::from(runs[0].id);
    let trained = Record::Trained { run, checkpoint: ckpt, best: None, validation: Vec::new() };
    store.apply(2, &[Action::Persist(trained)]).expect("trained");
    let snapshot = Snapshot { runs: store.load().expect("load").runs, ..snapshot };
    let collected = model::collect(&s, &snapshot);
    let (figures, notes) = super::figures::draw(dir.path(), &s, &collected, &snapshot);
    assert!(figures.is_empty());
    assert_eq!(notes.len(), 2, "{notes:?}");
    assert!(notes[0].contains(&format!("artifacts/{}", ckpt.hash.hex())), "{notes:?}");
    assert!(notes[1].contains("no trained run"), "{notes:?}");
}

/// `report.checkpoint`: `best` (the default) reports a run's best-validated checkpoint where it
/// has one other than its final, `final` the final one; the notes say which.
#[test]
fn the_report_shows_the_checkpoint_it_is_asked_for() {
    use protocol::{CheckpointKind, CheckpointRef, Sha256};
    let dir = TempDir::new("report");
    let body = "base: {method: dglss}\nseeds: 2\n";
    let s = sweep(&format!("name: b\n{HEAD}{body}"));
    // Final checkpoints: mIoU 100 on K (one class, all right).
    fixture(&dir, &s, |_, _| Some(matrix(&[1], 0)));
    let runs: Vec<Run> = s.runs().collect();
    let (r0, r1) = (Id::from(runs[0].id), Id::from(runs[1].id));
    let ck = |b: u8, step| CheckpointRef { hash: Sha256([b; 32]), step, size: 1 };
    // Seed 0 has a best checkpoint at step 10 scoring 50 on K (class 1: 10 right, 10 wrong);
    // seed 1's best is its final one.
    let mut store = Store::open(dir.path()).expect("store");
    let best_score = |t: u32| {
        Action::Persist(Record::Metric(StoredMetric {
            run: r0,
            target_index: t,
            checkpoint_kind: CheckpointKind::Best,
            confusion: matrix(&[1], 10),
            scans: 4,
        }))
    };
    let trained = |run, f: CheckpointRef, b: CheckpointRef| {
        Action::Persist(Record::Trained { run, checkpoint: f, best: Some(b), validation: vec![] })
    };
    let mut actions = vec![trained(r0, ck(1, 20), ck(2, 10)), trained(r1, ck(3, 20), ck(3, 20))];
    actions.extend((0..3).map(best_score));
    store.apply(2, &actions).expect("applies");
    let snapshot = store.load().expect("loads");
    let k = |c: &Collected, r: usize| c.groups[0].runs[r].scores[0].as_ref().expect("score").miou;
    let (best, report) = report_of(&s, &snapshot);
    assert_eq!(best.groups[0].runs[0].checkpoint, CheckpointKind::Best);
    assert_eq!(best.groups[0].runs[1].checkpoint, CheckpointKind::Final);
    // mIoU over the ten classes: the final checkpoints' 0.1, seed 0's best 0.05.
    assert!((k(&best, 0) - 0.05).abs() < 1e-12 && (k(&best, 1) - 0.1).abs() < 1e-12);
    assert!(report.notes.iter().any(|n| n.contains("best checkpoint") && n.contains("1 of 2")));
    let s = sweep(&format!("name: b\n{HEAD}report: {{layout: table1, checkpoint: final}}\n{body}"));
    let (last, report) = report_of(&s, &snapshot);
    assert!(last.groups[0].runs.iter().all(|r| r.checkpoint == CheckpointKind::Final));
    assert!((k(&last, 0) - 0.1).abs() < 1e-12 && (k(&last, 1) - 0.1).abs() < 1e-12);
    assert!(report.notes.iter().any(|n| n.contains("final checkpoint (report.checkpoint: final)")));
}

#[test]
fn export_tables_hold_every_score_curve_and_validation_point_by_the_reports_rules() {
    let dir = TempDir::new("export");
    let text = format!(
        "name: e\n{HEAD}base: {{method: dglss}}\naxes:\n  - cases:\n      \
         - {{label: \"10%, \\\"quoted\\\"\", noise.ratio: 0.1}}\n      - {{label: b, noise.ratio: 0.5}}\n"
    );
    let s = sweep(&text);
    let runs: Vec<Run> = s.runs().collect();
    // Run a: every target scored; run b: none (still training).
    let snapshot =
        fixture(&dir, &s, |run, t| (run.label != "b").then(|| matrix(&[1, 2, 3][..=t], 5)));
    let a = Id::from(runs[0].id);
    let point = |step, lr, total: f64| CurvePoint {
        run: a,
        step,
        lr,
        losses: vec![("wce".into(), total / 2.0), ("total".into(), total)],
    };
    let curves = vec![point(10, 0.01, 2.0), point(20, 0.005, 1.0)];
    let validation = vec![(a, protocol::ValidationScore { step: 20, miou: 0.25 })];
    let tables = super::export::tables(&s, &snapshot, &curves, &validation, &[]);

    assert_eq!(tables.runs.len(), 2);
    assert_eq!((tables.runs[0].status, tables.runs[1].status), ("done", "training"));
    assert_eq!(tables.runs[1].noise_ratio, "0.5");
    assert_eq!(tables.scores.len(), 3, "one per target of run a");
    // Target 0 holds class 1 only: 10 right and 5 of class 1 called class 2, so IoU(1) = 10/15
    // and IoU(2) = 0 over a class present in the predictions: mIoU (2/3 + 0) / 2 on KITTI's rule.
    let k = &tables.scores[0];
    assert_eq!((k.target.as_str(), k.checkpoint), ("synthetic-kitti", "final"));
    assert!(close(k.iou[0].unwrap(), 10.0 / 15.0), "{:?}", k.iou);
    let direct = evaluator::Confusion::from_wire(&matrix(&[1], 5))
        .unwrap()
        .score(super::model::rule_of(&runs[0].spec.targets[0]));
    assert!(close(k.miou, direct.miou));
    // SemanticPOSS's rule scores fewer classes: some IoUs are empty there.
    assert!(tables.scores[2].iou.iter().any(Option::is_none));
    assert_eq!(tables.curves.len(), 2 * 3, "lr and two loss terms at two steps");
    assert_eq!(tables.validation.len(), 1);

    let csv = tables.csv("scores");
    let header = csv.lines().next().unwrap();
    assert!(header.starts_with("run,label,seed,target,checkpoint,miou,points,iou_"), "{header}");
    assert_eq!(header.split(',').count(), 7 + lidar::CLASS_NAMES.len());
    assert!(csv.contains("\"10%, \"\"quoted\"\"\""), "the label is quoted: {csv}");
    assert_eq!(tables.csv("runs").lines().count(), 3);
    let curves_csv = tables.csv("curves");
    assert!(curves_csv.lines().any(|l| l.ends_with(",10,lr,0.01")), "{curves_csv}");

    for name in super::export::Tables::NAMES {
        for line in tables.jsonl(name).lines() {
            let v: serde_json::Value = serde_json::from_str(line).expect("each line is JSON");
            assert!(v.is_object(), "{name}: {line}");
        }
    }
    let first: serde_json::Value =
        serde_json::from_str(tables.jsonl("scores").lines().next().unwrap()).unwrap();
    assert!(close(first["iou"][lidar::CLASS_NAMES[0]].as_f64().unwrap(), 10.0 / 15.0), "{first}");
}

/// One target, three seeds: DGLSS at 0, 10 and 50 % noise, DuNe and TCL at 10 %.
const CLAIMS_SWEEP: &str = "name: claims
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {method: dglss, noise.ratio: 0.0}
      - {method: dglss, noise.ratio: 0.1}
      - {method: dglss, noise.ratio: 0.5}
      - {method: dune, noise.ratio: 0.1, polarmix: true, npn: true, branch: strong}
      - {method: tcl, noise.ratio: 0.1}
seeds: [0, 1, 2]
";

#[test]
fn the_papers_claims_are_tested_with_welchs_t_and_each_verdict_is_reached() {
    use super::claims::claims;
    use super::verdict::Verdict;
    let dir = TempDir::new("claims");
    let s = sweep(CLAIMS_SWEEP);
    // Classes 1..=k right and the rest absent: mIoU k/10 under the all-classes rule, so the
    // per-seed AM over the one target is 10·k %.
    let k = |run: &Run| -> usize {
        let seed = run.spec.seed as usize;
        let pick = |v: [usize; 3]| v[seed];
        match (run.spec.method, (run.spec.noise.ratio * 10.0).round() as u32) {
            (Method::Dglss, 0) => pick([8, 9, 8]),
            (Method::Dglss, 1) => pick([7, 8, 7]),
            (Method::Dglss, _) => pick([2, 2, 3]),
            (Method::Dune, _) => pick([9, 9, 10]),
            _ => pick([9, 10, 10]),
        }
    };
    let classes: Vec<u8> = (1..=10).collect();
    let snapshot = fixture(&dir, &s, |run, _| Some(matrix(&classes[..k(run)], 0)));
    let collected = model::collect(&s, &snapshot);
    let found = claims(&collected, &snapshot);
    let verdicts: Vec<(&str, Verdict, usize)> =
        found.iter().map(|c| (c.source, c.verdict, c.tests.len())).collect();
    assert_eq!(
        verdicts,
        [
            // 0 % vs 10 %: +10 ± 13.1 (inconclusive); 10 % vs 50 %: +50 (holds).
            ("Table I", Verdict::Inconclusive, 2),
            // DuNe vs DGLSS: +20, interval [+6.9, +33.1] (holds); vs TCL: −3.3 (inconclusive).
            ("Table II", Verdict::Inconclusive, 2),
            // DGLSS 10 % vs TCL 10 %: −23.3, interval [−36.4, −10.2]: does not hold.
            ("Table II", Verdict::DoesNotHold, 1),
        ]
    );
    let noise = &found[0].tests;
    assert_eq!(noise[0].a.values, [80.0, 90.0, 80.0]);
    assert_eq!(noise[0].b.values, [70.0, 80.0, 70.0]);
    assert_eq!(noise[1].verdict, Verdict::Holds);
    let dune = &found[1].tests[0];
    assert_eq!(dune.verdict, Verdict::Holds);
    // By hand: variances 100/3 each, se = sqrt(2 · 100/9) = 4.714, df = 4, t_{0.975,4} = 2.776.
    let w = dune.welch.expect("three seeds a side");
    assert!(close(w.diff, 20.0) && (w.se - (200.0f64 / 9.0).sqrt()).abs() < 1e-12);
    assert!((w.df - 4.0).abs() < 1e-12);
    assert!((w.ci95.0 - (20.0 - 2.776_445 * w.se)).abs() < 1e-4, "{:?}", w.ci95);
    assert_eq!(found[2].tests[0].verdict, Verdict::DoesNotHold);

    // One seed: no interval, so nothing can hold or fail.
    let one = sweep(&CLAIMS_SWEEP.replace("seeds: [0, 1, 2]", "seeds: [0]"));
    let dir1 = TempDir::new("claims-one");
    let snapshot1 = fixture(&dir1, &one, |run, _| Some(matrix(&classes[..k(run)], 0)));
    let found1 = claims(&model::collect(&one, &snapshot1), &snapshot1);
    assert!(
        found1.iter().all(
            |c| c.verdict == Verdict::Inconclusive && c.tests.iter().all(|t| t.welch.is_none())
        )
    );

    // The views show it: a text section, Markdown table and JSON.
    let mut report = table::build(&collected, &Paper::embedded());
    report.claims = found;
    let text = render::text(&report);
    assert!(text.contains("Claims of the paper, tested on these runs"), "{text}");
    assert!(text.contains("does not hold"), "{text}");
    assert!(
        render::markdown(&report).contains("| TCL is below the noisy DGLSS baseline"),
        "{}",
        render::markdown(&report)
    );
    let json: serde_json::Value = serde_json::from_str(&render::json(&report)).unwrap();
    assert_eq!(json["claims"][2]["verdict"], "does_not_hold");
}

#[test]
fn claims_compare_rows_only_within_one_setting_and_name_what_tells_the_settings_apart() {
    use super::claims::claims;
    let dir = TempDir::new("claims-settings");
    // Two networks, each at 0 and 50 % noise, and a DuNe row of the narrow one only.
    let s = sweep(
        "name: settings
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {method: dglss, noise.ratio: 0.0, model.width: 0.25}
      - {method: dglss, noise.ratio: 0.5, model.width: 0.25}
      - {method: dglss, noise.ratio: 0.0, model.width: 0.5}
      - {method: dglss, noise.ratio: 0.5, model.width: 0.5}
      - {method: dune, noise.ratio: 0.5, polarmix: true, npn: true, branch: weak, model.width: 0.25}
seeds: [0, 1]
",
    );
    let classes: Vec<u8> = (1..=10).collect();
    // Classes right: 2 + the row's position + the seed.
    let k = |run: &Run| {
        let wide = usize::from(run.spec.model.width > 0.3);
        let row = match run.spec.method {
            Method::Dune => 4,
            _ => 2 * wide + usize::from(run.spec.noise.ratio > 0.0),
        };
        2 + row + run.spec.seed as usize
    };
    let snapshot = fixture(&dir, &s, |run, _| Some(matrix(&classes[..k(run)], 0)));
    let found = claims(&model::collect(&s, &snapshot), &snapshot);
    let seen: Vec<String> = found
        .iter()
        .map(|c| {
            let pairs: Vec<String> =
                c.tests.iter().map(|t| format!("{} > {}", t.a.name, t.b.name)).collect();
            format!("{} [{}]: {}", c.source, c.setting, pairs.join("; "))
        })
        .collect();
    assert_eq!(
        seen,
        [
            "Table I [model.width 0.25]: noise.ratio 0, method dglss > noise.ratio 0.5, method dglss",
            "Table II [model.width 0.25]: noise.ratio 0.5, method dune > noise.ratio 0.5, method dglss",
            "Table I [model.width 0.5]: noise.ratio 0, method dglss > noise.ratio 0.5, method dglss",
        ]
    );
    // Each side holds its own setting's runs: the wide 0 % row is row 2 (AM 10·(4 + seed) %).
    assert_eq!(found[2].tests[0].a.values, [40.0, 50.0]);
    assert!(found[2].title().ends_with(", among the rows with model.width 0.5"));
}

#[test]
fn a_label_rows_share_is_told_apart_by_their_other_columns_in_chart_names() {
    let dir = TempDir::new("row-names");
    let s = sweep(
        "name: rows
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {label: net, noise.ratio: 0.0}
      - {label: net, noise.ratio: 0.5}
      - {label: alone, noise.ratio: 0.2}
report: {layout: table2, columns: [label, noise.ratio]}
",
    );
    let snapshot = fixture(&dir, &s, |_, _| None);
    let c = model::collect(&s, &snapshot);
    let names: Vec<String> = c.groups.iter().map(|g| charts::row_name(&c, g)).collect();
    assert_eq!(names, ["net, noise.ratio=0", "net, noise.ratio=0.5", "alone"]);
}
