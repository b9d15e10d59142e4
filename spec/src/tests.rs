//! Tests of the whole pipeline: the paper's sweep files (snapshots), precedence, order, keys,
//! run ids, and every class of validation problem with its exact message and position.

use std::collections::HashSet;

use protocol::run::{Branch, Domain, Method, RealDataset};

use super::schema::{Key, KeyType, Value, values_of};
use super::*;

const NOISE: &str = include_str!("../../sweeps/noise.yaml");
const METHODS: &str = include_str!("../../sweeps/methods.yaml");
const ABLATION: &str = include_str!("../../sweeps/ablation.yaml");
const SMOKE: &str = include_str!("../../sweeps/smoke.yaml");

/// Three lines every test file starts with, so test bodies start on line 4.
const HEAD: &str = "name: t\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\n";

fn ok(text: &str) -> Sweep {
    match parse(text) {
        Ok(sweep) => sweep,
        Err(diags) => panic!("unexpected problems:\n{}", lines(&diags).join("\n")),
    }
}

fn lines(diags: &[Diagnostic]) -> Vec<String> {
    diags.iter().map(ToString::to_string).collect()
}

/// The problems of `HEAD` + `body`, as printed.
fn problems(body: &str) -> Vec<String> {
    match parse(&format!("{HEAD}{body}")) {
        Ok(sweep) => panic!("expected problems, got a sweep of {} runs", sweep.len()),
        Err(diags) => lines(&diags),
    }
}

fn check(body: &str, expected: &[&str]) {
    assert_eq!(problems(body), expected, "for:\n{body}");
}

fn value(run: &Run, key: Key) -> String {
    key.def().show(values_of(&run.spec)[key as usize])
}

/// The stable text form of an expansion: one block per run with its id, label and the values
/// the paper's tables vary, then the full canonical text of the first run.
fn listing(sweep: &Sweep) -> String {
    let mut out = String::new();
    for run in sweep.runs() {
        out.push_str(&format!("#{} {} {:?}\n", run.index, run.id, run.label));
        let keys = [Key::Method, Key::NoiseRatio, Key::Polarmix, Key::Npn, Key::Branch];
        let cells: Vec<String> =
            keys.iter().map(|&k| format!("{}={}", k.name(), value(&run, k))).collect();
        out.push_str(&format!("   {} seed={}\n", cells.join(" "), run.spec.seed));
    }
    for d in sweep.notes() {
        out.push_str(&format!("{d}\n"));
    }
    if let Some(first) = sweep.runs().next() {
        out.push_str("--- canonical text of the first run\n");
        out.push_str(&canonical_text(&first.spec));
    }
    out
}

#[test]
fn snapshot_noise() {
    insta::assert_snapshot!("noise", listing(&ok(NOISE)));
}

#[test]
fn snapshot_methods() {
    insta::assert_snapshot!("methods", listing(&ok(METHODS)));
}

#[test]
fn snapshot_ablation() {
    insta::assert_snapshot!("ablation", listing(&ok(ABLATION)));
}

#[test]
fn snapshot_smoke() {
    insta::assert_snapshot!("smoke", listing(&ok(SMOKE)));
}

/// The sweep files against the paper's tables in data/paper_tables.json.
#[test]
fn sweep_files_follow_the_paper() {
    let tables: serde_json::Value =
        serde_json::from_str(include_str!("../../data/paper_tables.json")).unwrap();

    let noise = ok(NOISE);
    let ratios: Vec<f64> = noise.runs().map(|r| r.spec.noise.ratio).collect();
    let expected: Vec<f64> = tables["table1_baseline_noise"]["noise"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(ratios, expected);
    assert!(noise.runs().all(|r| r.spec.method == Method::Dglss
        && !r.spec.components.polarmix
        && !r.spec.components.npn));
    assert_eq!(noise.report().layout, Layout::Table1);

    let methods = ok(METHODS);
    let got: Vec<(f64, String)> =
        methods.runs().map(|r| (r.spec.noise.ratio, r.spec.method.name().to_owned())).collect();
    let expected: Vec<(f64, String)> = tables["table2_methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| (row["noise"].as_f64().unwrap(), row["method"].as_str().unwrap().to_owned()))
        .collect();
    assert_eq!(got, expected);
    for run in methods.runs() {
        let branch = match (run.spec.method, run.spec.noise.ratio <= 0.2) {
            (Method::Dune, true) => Branch::Strong,
            (Method::Dune, false) => Branch::Weak,
            _ => Branch::None,
        };
        assert_eq!(run.spec.components.branch, branch, "run {}", run.index);
    }

    let ablation = ok(ABLATION);
    let rows = tables["table4_ablation"].as_array().unwrap();
    assert_eq!(ablation.len(), rows.len() as u64 * ablation.seed_count());
    for (run, row) in ablation.runs().filter(|r| r.spec.seed == 0).zip(rows) {
        assert_eq!(run.label, row["row"].as_str().unwrap());
        assert_eq!(run.spec.noise.ratio, row["noise"].as_f64().unwrap(), "{}", run.label);
        if let Some(polarmix) = row.get("polarmix") {
            assert_eq!(run.spec.method, Method::Dglss);
            assert_eq!(run.spec.components.polarmix, polarmix.as_bool().unwrap(), "{}", run.label);
            assert_eq!(run.spec.components.npn, row["npn"].as_bool().unwrap(), "{}", run.label);
            assert_eq!(run.spec.components.branch, Branch::None);
        } else {
            assert_eq!(run.spec.method, Method::Dune, "{}", run.label);
            let branch = row.get("branch").and_then(|b| b.as_str()).unwrap_or("strong");
            assert_eq!(run.spec.components.branch.name(), branch, "{}", run.label);
        }
    }
    // Row 8 takes its branch from the override, not from the case.
    assert!(!ABLATION.lines().any(|l| l.contains("10% DuNe") && l.contains("branch")));

    for (file, text) in
        [("noise", NOISE), ("methods", METHODS), ("ablation", ABLATION), ("smoke", SMOKE)]
    {
        let sweep = ok(text);
        assert_eq!(sweep.name(), file);
        assert_eq!(sweep.profile(), if file == "smoke" { Profile::Smoke } else { Profile::Small });
        assert_eq!(sweep.source().name(), "synthetic-kitti");
        let targets: Vec<&str> = sweep.targets().iter().map(Domain::name).collect();
        assert_eq!(targets, ["synthetic-kitti", "synthetic-nuscenes", "synthetic-poss"]);
        assert!(sweep.notes().is_empty(), "{file}: {:?}", sweep.notes());
    }
    assert!((2..=4).contains(&ok(SMOKE).len()));
}

#[test]
fn precedence_defaults_base_overrides_axes() {
    let sweep = ok(&format!(
        "{HEAD}profile: smoke
base: {{steps: 300, batch: 3}}
axes:
  - cases:
      - {{label: plain}}
      - {{label: axis, steps: 700, loss.fc: 4}}
overrides:
  - when: {{method: dglss}}
    set: {{steps: 500, loss.fc: 3}}
  - when: {{method: dglss}}
    set: {{loss.fc: 3.5}}
  - when: {{loss.fc: 3.5}}
    set: {{loss.nl: 5}}
"
    ));
    let runs: Vec<Run> = sweep.runs().collect();
    let show = |run: &Run, key| value(run, key);
    // Profile default (smoke: width 0.25) < base (batch 3) < override (steps 500) < axis (700).
    assert_eq!(show(&runs[0], Key::ModelWidth), "0.25");
    assert_eq!(show(&runs[0], Key::Batch), "3");
    assert_eq!(show(&runs[0], Key::Steps), "500");
    assert_eq!(show(&runs[1], Key::Steps), "700");
    // Of two matching overrides the later wins; an axis value beats both.
    assert_eq!(show(&runs[0], Key::LossFc), "3.5");
    assert_eq!(show(&runs[1], Key::LossFc), "4");
    // `when` never sees what other overrides set: loss.fc is 2 (the default) for it.
    assert_eq!(show(&runs[0], Key::LossNl), "1");
    assert_eq!(lines(sweep.notes()), ["15:5: note: overrides[2]: this override matches no run"]);
}

#[test]
fn when_sees_axis_values_and_defaults_follow_the_final_method() {
    let sweep = ok(&format!(
        "{HEAD}axes:
  - product: {{method: [dglss, npn, dune], noise.ratio: [0.1, 0.5]}}
overrides:
  - when: {{method: [dune, dune-released], noise.ratio: {{gt: 0.2}}}}
    set: {{branch: weak}}
  - when: {{method: {{in: [dune]}}, noise.ratio: {{lt: 0.2, ge: 0.1}}}}
    set: {{branch: strong}}
  - when: {{method: {{ne: dune}}, noise.ratio: {{eq: 0.5}}}}
    set: {{steps: 9}}
"
    ));
    let got: Vec<String> = sweep
        .runs()
        .map(|r| {
            format!(
                "{} {} {} {} {} {}",
                value(&r, Key::Method),
                value(&r, Key::NoiseRatio),
                value(&r, Key::Branch),
                value(&r, Key::Polarmix),
                value(&r, Key::Npn),
                value(&r, Key::Steps)
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            "dglss 0.1 none false false 100",
            "dglss 0.5 none false false 9",
            "npn 0.1 none false true 100",
            "npn 0.5 none false true 9",
            "dune 0.1 strong true true 100",
            "dune 0.5 weak true true 100",
        ]
    );
}

/// Brute-force reference: nested loops in the documented order, seeds innermost.
#[test]
fn axes_combine_in_order_with_seeds_innermost() {
    let sweep = ok(&format!(
        "{HEAD}axes:
  - cases:
      - {{label: a, method: dglss}}
      - {{label: b, method: npn}}
      - {{method: tcl}}
  - product: {{steps: [1, 2], batch: [10, 20, 30]}}
  - zip: {{noise.ratio: [0.1, 0.2], noise.seed: [7, 8]}}
  - cases:
      - {{label: x}}
seeds: [5, 3]
"
    ));
    let mut expected = Vec::new();
    for (label, method) in [("a", "dglss"), ("b", "npn"), ("", "tcl")] {
        for steps in ["1", "2"] {
            for batch in ["10", "20", "30"] {
                for (ratio, noise_seed) in [("0.1", "7"), ("0.2", "8")] {
                    for seed in [5, 3] {
                        let label =
                            if label.is_empty() { "x".to_owned() } else { format!("{label}, x") };
                        expected.push(format!(
                            "{label}|{method}|{steps}|{batch}|{ratio}|{noise_seed}|{seed}"
                        ));
                    }
                }
            }
        }
    }
    let got: Vec<String> = sweep
        .runs()
        .map(|r| {
            let v = |k| value(&r, k);
            format!(
                "{}|{}|{}|{}|{}|{}|{}",
                r.label,
                v(Key::Method),
                v(Key::Steps),
                v(Key::Batch),
                v(Key::NoiseRatio),
                v(Key::NoiseSeed),
                r.spec.seed
            )
        })
        .collect();
    assert_eq!(got, expected);
    assert_eq!(sweep.grid_len(), 72);
    assert_eq!(sweep.runs().size_hint(), (72, Some(72)));
    // Random access agrees with iteration.
    for run in sweep.runs().step_by(7) {
        assert_eq!(sweep.point(run.index).as_ref(), Some(&run));
    }
    assert_eq!(sweep.point(72), None);
    let indices: Vec<u64> = sweep.runs().map(|r| r.index).collect();
    assert_eq!(indices, (0..72).collect::<Vec<_>>());
}

#[test]
fn seeds_as_a_count() {
    let sweep = ok(&format!("{HEAD}seeds: 3\n"));
    let seeds: Vec<u64> = sweep.runs().map(|r| r.spec.seed).collect();
    assert_eq!(seeds, [0, 1, 2]);
    let sweep = ok(HEAD);
    assert_eq!(sweep.runs().map(|r| r.spec.seed).collect::<Vec<_>>(), [0]);
}

#[test]
fn dotted_and_nested_keys_are_the_same_keys() {
    let nested = ok(&format!(
        "{HEAD}base:\n  noise: {{kind: asymmetric, seed: 4}}\n  optimizer: {{kind: adam, lr: 0.001}}\naxes:\n  - product: {{noise: {{ratio: [0.1, 0.2]}}}}\n"
    ));
    let dotted = ok(&format!(
        "{HEAD}base:\n  noise.kind: asymmetric\n  noise.seed: 4\n  optimizer.kind: adam\n  optimizer.lr: 0.001\naxes:\n  - product: {{noise.ratio: [0.1, 0.2]}}\n"
    ));
    let a: Vec<Run> = nested.runs().collect();
    let b: Vec<Run> = dotted.runs().collect();
    assert_eq!(a, b);
    assert_eq!(a[1].spec.noise.ratio, 0.2);
    assert_eq!(a[1].spec.optimizer.lr, 0.001);
    assert_eq!(value(&a[0], Key::NoiseKind), "asymmetric");
}

/// Pinned from this config (re-pinned when the small profile was sized, and when
/// `loss.npn_confidence`, `loss.class_weights` and `eval_every` joined the keys); a change here means
/// every stored run id changes.
#[test]
fn run_id_is_pinned() {
    let run = ok(ABLATION).runs().filter(|r| r.spec.seed == 0).last().unwrap();
    assert_eq!(run.label, "10% DuNe");
    assert_eq!(run.id.to_string(), "978408e0-c7f5-5a50-a475-8f79ef6486eb");
    assert_eq!(run.id, run_id(&run.spec));
}

#[test]
fn run_id_ignores_label_path_and_key_order() {
    let id = |text: &str| ok(text).runs().next().unwrap().id;
    let first = id(
        "name: a\nsource: {dataset: semantickitti, path: /data/k}\ntargets: [semantickitti, nuscenes]\nbase: {steps: 5, batch: 2}\naxes:\n  - cases: [{label: one, loss.fc: 3}]\n",
    );
    let second = id(
        "# another file\nname: b\nbase:\n  batch: 2\n  steps: 5\ntargets: [{dataset: semantickitti, path: /elsewhere}, {dataset: nuscenes}]\nsource: semantickitti\naxes:\n  - cases: [{loss: {fc: 3.0}, label: two}]\n",
    );
    assert_eq!(first, second);
    let spec =
        ok("name: a\nsource: {dataset: semantickitti, path: /data/k}\ntargets: [semantickitti]\n")
            .runs()
            .next()
            .unwrap()
            .spec;
    assert_eq!(
        spec.source,
        Domain::Real { dataset: RealDataset::SemanticKitti, path: Some("/data/k".to_owned()) }
    );
    // The profile and the domains are part of the identity.
    assert_ne!(
        first,
        id(
            "name: a\nsource: semantickitti\ntargets: [semantickitti]\nbase: {steps: 5, batch: 2, loss.fc: 3}\n"
        )
    );
    assert_eq!(
        first,
        id(
            "name: a\nsource: semantickitti\ntargets: [semantickitti, nuscenes]\nbase: {steps: 5, batch: 2, loss.fc: 3}\n"
        )
    );
    assert_ne!(
        first,
        id(
            "name: a\nprofile: paper\nsource: semantickitti\ntargets: [semantickitti, nuscenes]\nbase: {steps: 5, batch: 2, loss.fc: 3}\n"
        )
    );
}

/// Another valid value of the key, for the brute-force id test.
fn other_value(key: Key, current: Value) -> Value {
    match (key.def().ty, current) {
        (KeyType::Bool, Value::Bool(b)) => Value::Bool(!b),
        (KeyType::Enum(names), Value::Enum(i)) => {
            Value::Enum(((usize::from(i) + 1) % names.len()) as u8)
        }
        (KeyType::Float(..), Value::Float(x)) => Value::Float(if x == 0.0 { 0.5 } else { x / 2.0 }),
        (KeyType::UInt(..), Value::UInt(n)) => Value::UInt(if n > 1 { n - 1 } else { n + 1 }),
        other => panic!("mismatch {other:?}"),
    }
}

#[test]
fn run_id_changes_with_every_real_value() {
    let base = ok(ABLATION).runs().last().unwrap().spec;
    let mut ids = HashSet::new();
    ids.insert(run_id(&base));
    for key in Key::ALL {
        let mut values = values_of(&base);
        values[key as usize] = other_value(key, values[key as usize]);
        let spec =
            schema::to_run_spec(&values, base.profile, &base.source, &base.targets, base.seed);
        assert!(ids.insert(run_id(&spec)), "changing {} kept the id", key.name());
    }
    let mut spec = base.clone();
    spec.seed = 1;
    assert!(ids.insert(run_id(&spec)), "seed");
    spec.targets.pop();
    assert!(ids.insert(run_id(&spec)), "targets");
    spec.profile = Profile::Paper;
    assert!(ids.insert(run_id(&spec)), "profile");
}

#[test]
fn duplicate_runs_are_kept_once_and_noted() {
    let sweep = ok(&format!(
        "{HEAD}axes:\n  - cases:\n      - {{label: a, steps: 100}}\n      - {{label: b}}\n      - {{label: c, steps: 5}}\n"
    ));
    // Case b resolves to the small profile's default steps (100): the same run as case a.
    assert_eq!(sweep.grid_len(), 3);
    assert_eq!(sweep.len(), 2);
    assert_eq!(sweep.duplicates(), [Duplicate { index: 1, first: 0 }]);
    assert_eq!(sweep.runs().map(|r| r.index).collect::<Vec<_>>(), [0, 2]);
    assert_eq!(sweep.runs().size_hint(), (2, Some(2)));
    assert_eq!(sweep.points().count(), 3);
    assert_eq!(
        lines(sweep.notes()),
        ["7:9: note: run 1 (\"b\") is the same run as run 0 (\"a\"); it is left out"]
    );
}

#[test]
fn many_duplicates_are_summed_up() {
    let sweep = ok(&format!(
        "{HEAD}axes:\n  - product: {{steps: [1, 2]}}\n  - cases: [{{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}, {{}}]\n"
    ));
    assert_eq!(sweep.len(), 2);
    assert_eq!(sweep.duplicates().len(), 22);
    let notes = lines(sweep.notes());
    assert_eq!(notes.len(), 21);
    assert!(
        notes.iter().any(|n| n.ends_with("2 more runs repeat earlier ones and are left out")),
        "{notes:?}"
    );
}

#[test]
fn report_block() {
    let sweep =
        ok(&format!("{HEAD}report: {{layout: table2, columns: [method, label, noise.kind]}}\n"));
    assert_eq!(
        sweep.report(),
        &ReportSpec {
            layout: Layout::Table2,
            columns: vec![Column::Key(Key::Method), Column::Label, Column::Key(Key::NoiseKind)],
            checkpoint: protocol::CheckpointKind::Best,
        }
    );
    let sweep = ok(&format!("{HEAD}report: {{layout: table4}}\n"));
    let names: Vec<&str> = sweep.report().columns.iter().map(|c| c.name()).collect();
    assert_eq!(names, ["label", "polarmix", "npn", "branch"]);
    let sweep = ok(&format!("{HEAD}report: {{layout: table4, checkpoint: final}}\n"));
    assert_eq!(sweep.report().checkpoint, protocol::CheckpointKind::Final);
    let shown = problems("report: {layout: table4, checkpoint: last}\n").join("\n");
    assert!(shown.contains("unknown checkpoint `last`; expected one of: best, final"), "{shown}");
}

#[test]
fn protocol_spellings_are_serde_spellings() {
    fn same<T: serde::Serialize + Copy>(all: &[T], names: &[&str]) {
        assert_eq!(all.len(), names.len());
        for (value, name) in all.iter().zip(names) {
            assert_eq!(serde_json::to_value(value).unwrap(), serde_json::json!(name));
        }
    }
    use protocol::run::*;
    same(Profile::ALL, Profile::NAMES);
    same(SyntheticDomain::ALL, SyntheticDomain::NAMES);
    same(RealDataset::ALL, RealDataset::NAMES);
    same(Method::ALL, Method::NAMES);
    same(Branch::ALL, Branch::NAMES);
    same(PolarMixVariant::ALL, PolarMixVariant::NAMES);
    same(NoiseKind::ALL, NoiseKind::NAMES);
    same(OptimizerKind::ALL, OptimizerKind::NAMES);
    same(Schedule::ALL, Schedule::NAMES);
    same(Arch::ALL, Arch::NAMES);
}

// ---- validation: one test per class of problem, exact text and position ----

#[test]
fn yaml_syntax_error() {
    check(
        "base: {steps: 3\n",
        &["5:1: YAML syntax error: while parsing a flow mapping, did not find expected ',' or '}'"],
    );
}

#[test]
fn empty_file_and_not_a_mapping() {
    assert_eq!(lines(&parse("").unwrap_err()), ["1:1: the sweep file is empty"]);
    assert_eq!(
        lines(&parse("- 1\n").unwrap_err()),
        ["1:1: the file should be a mapping of keys, found a list"]
    );
}

#[test]
fn missing_and_unknown_top_level_keys() {
    assert_eq!(
        lines(&parse("nmae: x\ntargets: [synthetic-kitti]\n").unwrap_err()),
        [
            "1:1: nmae: unknown key `nmae` (did you mean `name`?); a sweep file has name, profile, source, targets, base, axes, overrides, seeds, report, train_on",
            "1:1: name: missing `name`",
            "1:1: source: missing `source`",
        ]
    );
}

#[test]
fn unknown_key_with_suggestion_and_out_of_range_together() {
    check(
        "base:\n  noise.ratoi: 0.1\n  noise: {ratio: 1.5}\n",
        &[
            "5:3: base.noise.ratoi: unknown key `noise.ratoi` (did you mean `noise.ratio`?)",
            "6:18: base.noise.ratio: must be a number in [0, 1), found 1.5",
        ],
    );
    check(
        "base: {optimizer: {lerning_rate: 1}}\n",
        &["4:20: base.optimizer.lerning_rate: unknown key `optimizer.lerning_rate`"],
    );
}

#[test]
fn wrong_types() {
    check(
        "base:\n  steps: many\n  polarmix: yes\n  noise.ratio: '0.1'\n  method: 3\n  steps: 2.5\n",
        &[
            "5:10: base.steps: expected an integer, found the string `many`",
            "6:13: base.polarmix: expected true or false, found the string `yes`",
            "7:16: base.noise.ratio: expected a number, found the string `0.1`",
            "8:11: base.method: expected one of: dglss, tcl, disc, npn, dune, dune-released; found the integer `3`",
            "9:3: base.steps: duplicate key `steps` (first at 5:3)",
        ],
    );
    check("base: {steps: 2.5}\n", &["4:15: base.steps: expected a whole number, found `2.5`"]);
    // Whole but too large (found by the malformed corpus): a range error, not "not whole".
    check(
        "base: {steps: 1e26}\n",
        &["4:15: base.steps: must be an integer >= 1, found 100000000000000000000000000"],
    );
    check(
        "base: {noise: 0.1}\n",
        &[
            "4:15: base.noise: `noise` is a group of keys (noise.kind, noise.ratio, noise.ignored, noise.seed); give it a mapping or use dotted keys, found the number `0.1`",
        ],
    );
    check("base: [steps]\n", &["4:7: base: this should be a mapping of keys, found a list"]);
    check(
        "base: {.inf: 1, 3: 4}\n",
        &[
            "4:8: base: keys are names, found the number `inf`",
            "4:17: base: keys are names, found the integer `3`",
        ],
    );
}

#[test]
fn out_of_range_values() {
    check(
        "base:
  noise.ratio: 1
  steps: 0
  batch: 0
  checkpoint_every: 0
  optimizer.lr: 0
  model.width: -1
  optimizer.momentum: 1.0
  loss.scc: -0.5
  data.train_scans: -1
  batch: 1e10
",
        &[
            "5:16: base.noise.ratio: must be a number in [0, 1), found 1",
            "6:10: base.steps: must be an integer >= 1, found 0",
            "7:10: base.batch: must be an integer in [1, 4294967295], found 0",
            "8:21: base.checkpoint_every: must be an integer >= 1, found 0",
            "9:17: base.optimizer.lr: must be a number > 0, found 0",
            "10:16: base.model.width: must be a number > 0, found -1",
            "11:23: base.optimizer.momentum: must be a number in [0, 1), found 1",
            "12:13: base.loss.scc: must be a number >= 0, found -0.5",
            "13:21: base.data.train_scans: must be an integer in [0, 4294967295], found -1",
            "14:3: base.batch: duplicate key `batch` (first at 7:3)",
        ],
    );
    check(
        "base: {optimizer.lr: .nan, batch: 1e10}\n",
        &[
            "4:22: base.optimizer.lr: must be a finite number, found `NaN`",
            "4:35: base.batch: must be an integer in [1, 4294967295], found 10000000000",
        ],
    );
}

#[test]
fn unknown_enum_values_list_the_valid_ones() {
    check(
        "base: {method: dunee, model.arch: resnet}\n",
        &[
            "4:16: base.method: unknown method `dunee`; expected one of: dglss, tcl, disc, npn, dune, dune-released (did you mean `dune`?)",
            "4:35: base.model.arch: unknown model.arch `resnet`; expected one of: minkunet14, minkunet18, minkunet34",
        ],
    );
    check(
        "profile: big\n",
        &["4:10: profile: unknown profile `big`; expected one of: smoke, small, paper"],
    );
    check(
        "train_on: gpus\n",
        &[
            "4:11: train_on: unknown train_on `gpus`; expected one of: any, gpu, cpu (did you mean `gpu`?)",
        ],
    );
}

#[test]
fn train_on_says_which_trainers_may_train_and_is_not_part_of_a_run() {
    let text = "name: t\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\n";
    let any = parse(text).expect("valid");
    assert_eq!(any.train_on(), crate::TrainOn::Any);
    let gpu = parse(&format!("{text}train_on: gpu\n")).expect("valid");
    assert_eq!(gpu.train_on(), crate::TrainOn::Gpu);
    let ids = |s: &crate::Sweep| s.runs().map(|r| r.id).collect::<Vec<_>>();
    assert_eq!(ids(&any), ids(&gpu), "where a run trains does not change what it is");
    assert!(crate::TrainOn::Gpu.admits(true) && !crate::TrainOn::Gpu.admits(false));
    assert!(crate::TrainOn::Cpu.admits(false) && !crate::TrainOn::Cpu.admits(true));
    assert!(crate::TrainOn::Any.admits(true) && crate::TrainOn::Any.admits(false));
}

#[test]
fn domains() {
    assert_eq!(
        lines(&parse("name: t\nsource: synthetic-kiti\ntargets: [semantickitti, {dataset: synthetic-poss}, {dataset: nuscenes, root: /x}, 3]\n").unwrap_err()),
        [
            "2:9: source: unknown domain `synthetic-kiti`; expected one of: synthetic-kitti, synthetic-nuscenes, synthetic-poss, semantickitti, nuscenes, semanticposs (did you mean `synthetic-kitti`?)",
            "3:36: targets[1].dataset: `synthetic-poss` is synthetic: write it as a plain name, it has no path",
            "3:73: targets[2].root: unknown key `root`; a real dataset has `dataset` and `path`",
            "3:84: targets[3]: a domain is a name (synthetic-kitti, synthetic-nuscenes, synthetic-poss, semantickitti, nuscenes, semanticposs) or {dataset: NAME, path: DIR}, found the integer `3`",
        ]
    );
}

#[test]
fn real_targets_the_source_cannot_reach() {
    assert_eq!(
        lines(&parse("name: t\nsource: synthetic-kitti\ntargets: [synthetic-kitti, {dataset: nuscenes, path: /n}, synthetic-kitti]\n").unwrap_err()),
        [
            "3:28: targets[1]: target `nuscenes` is a real dataset, which the synthetic source `synthetic-kitti` (at 2:9) cannot reach: use synthetic targets or change the source",
            "3:59: targets[2]: `synthetic-kitti` is listed twice (first at 3:11)",
        ]
    );
    assert_eq!(
        lines(&parse("name: t\nsource: semantickitti\ntargets: [synthetic-poss]\n").unwrap_err()),
        [
            "3:11: targets[0]: target `synthetic-poss` is a synthetic domain, which the real source `semantickitti` (at 2:9) cannot reach: use real targets or change the source"
        ]
    );
    assert_eq!(
        lines(&parse("name: t\nsource: semantickitti\ntargets: []\n").unwrap_err()),
        ["3:10: targets: `targets` is empty: name at least one domain to evaluate on"]
    );
}

#[test]
fn names_must_make_folder_names() {
    assert_eq!(
        lines(
            &parse("name: ../x\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\n")
                .unwrap_err()
        ),
        [
            "1:7: name: `../x` is not a valid sweep name: use letters, digits, `-`, `_` and `.` (it names the folder runs/<name>)"
        ]
    );
}

#[test]
fn duplicate_keys() {
    assert_eq!(
        lines(&parse(&format!("{HEAD}seeds: [1]\nseeds: [2]\nbase:\n  noise.ratio: 0.1\n  noise:\n    ratio: 0.2\n")).unwrap_err()),
        [
            "5:1: seeds: duplicate key `seeds` (first at 4:1)",
            "9:5: base.noise.ratio: `noise.ratio` is set twice (first at 7:3)",
        ]
    );
    check(
        "axes:\n  - cases:\n      - {label: a, label: b}\n",
        &["6:20: axes[0].cases[0].label: duplicate key `label` (first at 6:10)"],
    );
}

#[test]
fn seed_and_label_are_not_keys_of_base() {
    check(
        "base: {seed: 1, label: x}\n",
        &[
            "4:8: base.seed: `seed` is not a key: runs take their seeds from the top-level `seeds`",
            "4:17: base.label: `label` belongs to a case of a `cases` axis",
        ],
    );
}

#[test]
fn seeds_problems() {
    check("seeds: []\n", &["4:8: seeds: `seeds` is empty: give a list of seeds or a count"]);
    check("seeds: 0\n", &["4:8: seeds: a seed count must be >= 1, found 0"]);
    check(
        "seeds: [1, 2, 1, -3, x]\n",
        &[
            "4:15: seeds[2]: seed 1 is listed twice (first at 4:9)",
            "4:18: seeds[3]: a seed is an integer >= 0, found the integer `-3`",
            "4:22: seeds[4]: a seed is an integer >= 0, found the string `x`",
        ],
    );
    check(
        "seeds: two\n",
        &["4:8: seeds: `seeds` is a list of integers or a count, found the string `two`"],
    );
}

#[test]
fn empty_axes() {
    check(
        "axes: []\n",
        &["4:7: axes: `axes` is empty: leave it out for a single point, or add an axis"],
    );
    check(
        "axes:\n  - cases: []\n  - product: {}\n  - zip: {steps: []}\n  - {}\n",
        &[
            "5:12: axes[0].cases: empty axis: `cases` has no cases",
            "6:14: axes[1].product: empty axis: `product` names no keys",
            "7:18: axes[2].zip.steps: empty axis: `steps` has no values",
            "8:5: axes[3]: an axis has exactly one of `cases`, `product` or `zip`, found none",
        ],
    );
    check(
        "axes:\n  - prodcut: {steps: [1]}\n",
        &[
            "5:5: axes[0].prodcut: unknown axis kind `prodcut` (did you mean `product`?); an axis is `cases`, `product` or `zip`",
        ],
    );
    check(
        "axes:\n  - product: {steps: 3}\n",
        &[
            "5:22: axes[0].product.steps: `steps` in an axis should be a list, found the integer `3`",
        ],
    );
}

#[test]
fn zip_lists_of_unequal_length() {
    check(
        "axes:\n  - zip:\n      steps: [1, 2]\n      batch: [1, 2, 3]\n      noise.ratio: [0.1]\n",
        &[
            "7:14: axes[0].zip.batch: zip lists have unequal lengths: `steps` has 2 values, `batch` has 3",
            "8:20: axes[0].zip.noise.ratio: zip lists have unequal lengths: `steps` has 2 values, `noise.ratio` has 1",
        ],
    );
}

#[test]
fn a_key_belongs_to_one_axis() {
    check(
        "axes:\n  - product: {steps: [1, 2]}\n  - cases: [{batch: 3}, {steps: 4}]\n",
        &["6:33: axes[1]: `steps` is already set by axis 0 (at 5:23); a key belongs to one axis"],
    );
}

#[test]
fn override_problems() {
    check(
        "overrides:
  - when: {method: {lt: dune}, steps: {about: 3}, batch: {in: []}}
    set: {}
  - when: {}
    set: {branch: strong}
  - set: {branch: weak}
  - when: {method: dune}
    sett: {branch: weak}
",
        &[
            "5:21: overrides[0].when.method.lt: `lt` compares numbers, but `method` takes dglss | tcl | disc | npn | dune | dune-released; use eq, ne or in",
            "5:40: overrides[0].when.steps.about: unknown operator `about`; expected one of: eq, ne, lt, le, gt, ge, in",
            "5:63: overrides[0].when.batch.in: `in` needs at least one value",
            "6:10: overrides[0].set: `set` is empty: an override sets at least one key",
            "7:11: overrides[1].when: `when` is empty; put unconditional values in `base`",
            "9:5: overrides[2]: an override needs `when`",
            "11:5: overrides[3].sett: unknown key `sett` (did you mean `set`?); an override has `when` and `set`",
        ],
    );
    check(
        "overrides:\n  - when: {methd: dune}\n    set: {steps: 1}\n",
        &[
            "5:12: overrides[0].when.methd: unknown key `methd` (did you mean `method`?); `when` tests keys of the key table",
        ],
    );
}

#[test]
fn report_problems() {
    check(
        "report: {layout: table5, colums: [x]}\n",
        &[
            "4:18: report.layout: unknown layout `table5`; expected one of: table1, table2, table3, table4 (did you mean `table1`?)",
            "4:26: report.colums: unknown key `colums` (did you mean `columns`?); `report` has `layout`, `columns` and `checkpoint`",
        ],
    );
    check(
        "report: {columns: [methd, label, label]}\n",
        &[
            "4:20: report.columns[0]: unknown column `methd` (did you mean `method`?); a column is `label` or a key",
            "4:34: report.columns[2]: column `label` is listed twice",
        ],
    );
    check(
        "report: {columns: [label]}\n",
        &["4:9: report: `report` needs a `layout` (table1, table2, table3, table4)"],
    );
}

#[test]
fn impossible_combinations_name_the_run_and_the_value() {
    check(
        "axes:
  - cases:
      - {label: a, branch: strong}
      - {label: b, method: dune}
      - {label: c, method: tcl, npn: true}
      - {label: d, method: npn, npn: false}
      - {label: e, polarmix_variant: released}
      - {label: f, noise.ignored: true}
      - {label: g, method: dune-released, branch: weak, polarmix: false}
      - {label: h, polarmix_variant: clean-paste}
",
        &[
            "6:28: axes[0].cases[0].branch: run 0 (\"a\"): branch `strong` needs method dune or dune-released, not `dglss`",
            "7:28: axes[0].cases[1].method: run 1 (\"b\"): method `dune` needs a branch, strong or weak; none is set",
            "8:38: axes[0].cases[2].npn: run 2 (\"c\"): npn: true works with dglss, npn, dune and dune-released, not with `tcl`",
            "9:38: axes[0].cases[3].npn: run 3 (\"d\"): method `npn` is the NPN loss; npn: false contradicts it",
            "10:38: axes[0].cases[4].polarmix_variant: run 4 (\"e\"): polarmix_variant: released needs polarmix: true",
            "11:35: axes[0].cases[5].noise.ignored: run 5 (\"f\"): noise.ignored: true needs noise.ratio > 0 (there is no noise to apply)",
            "12:67: axes[0].cases[6].polarmix: run 6 (\"g\"): method `dune-released` needs polarmix: true (its strong view is a PolarMix scan)",
            "13:38: axes[0].cases[7].polarmix_variant: run 7 (\"h\"): polarmix_variant: clean-paste needs polarmix: true",
        ],
    );
}

#[test]
fn combination_problems_from_overrides_point_at_the_override() {
    check(
        "base: {method: dglss}\noverrides:\n  - when: {steps: {ge: 1}}\n    set: {branch: weak}\n",
        &[
            "7:19: overrides[0].set.branch: run 0: branch `weak` needs method dune or dune-released, not `dglss`",
        ],
    );
}

#[test]
fn identical_problems_are_grouped_with_a_count() {
    let diags = problems(
        "base: {method: dune}\naxes:\n  - product: {steps: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}\nseeds: 10\n",
    );
    assert_eq!(
        diags,
        [
            "4:16: base.method: run 0 and 99 other runs: method `dune` needs a branch, strong or weak; none is set"
        ]
    );
}

#[test]
fn too_many_runs() {
    let diags = problems(
        "axes:\n  - product: {steps: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}\n  - product: {batch: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}\nseeds: 10001\n",
    );
    assert_eq!(
        diags,
        [
            "4:1: axes: the sweep expands to 10 × 10 × 10001 runs (axes × seeds), more than the limit of 1000000"
        ]
    );
}

/// Whatever the text, parsing returns; every prefix of a real file is a likely half-written file.
#[test]
fn never_panics_on_truncated_or_mangled_files() {
    for text in [NOISE, METHODS, ABLATION, SMOKE] {
        for (i, _) in text.char_indices() {
            let _ = parse(&text[..i]);
            let mangled: String =
                text.chars().enumerate().map(|(j, c)| if j == i { '{' } else { c }).collect();
            let _ = parse(&mangled);
        }
    }
    for garbage in [
        "\0",
        "{{{{",
        "]]",
        ": : :",
        "- - -",
        "&a [*a]",
        "*x",
        "!!int x",
        "name: [",
        "\u{feff}name: x",
        "%YAML 9.9\n---\n",
    ] {
        let _ = parse(garbage);
    }
}

/// Found by the malformed corpus: bytes that are not UTF-8 were an I/O error without a position.
#[test]
fn bytes_that_are_not_utf8_are_a_problem_at_their_position() {
    let problems = |bytes: &[u8]| -> Vec<String> {
        parse_bytes(bytes).expect_err("not UTF-8").iter().map(ToString::to_string).collect()
    };
    assert_eq!(
        problems(b"name: ok\nprofile: sm\xc3\xa9\xe9\n"),
        ["2:13: the file is not UTF-8 text: byte 0xe9 cannot be read here; save it as UTF-8"]
    );
    // A UTF-16 file starts with its byte-order mark.
    assert_eq!(
        problems(b"\xff\xfen\x00"),
        ["1:1: the file is not UTF-8 text: byte 0xff cannot be read here; save it as UTF-8"]
    );
    // A sequence cut short by the end of the file.
    assert_eq!(
        problems(b"name: \xe2\x88"),
        ["1:7: the file is not UTF-8 text: byte 0xe2 cannot be read here; save it as UTF-8"]
    );
}
