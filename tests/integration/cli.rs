//! The `sweep validate` and `sweep expand` commands as a user runs them: a real process, real
//! files, exit codes and the exact text printed.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use integration::{sweep_binary, temp_dir, workspace_path};
use protocol::run::RunSpec;
use spec::run_id;

fn sweeps(name: &str) -> String {
    path_str(&workspace_path!("sweeps").join(name)).to_owned()
}

fn run(args: &[&str]) -> Output {
    Command::new(sweep_binary()).args(args).output().expect("the sweep binary runs")
}

fn stdout(output: &Output) -> String {
    String::from_utf8(output.stdout.clone()).expect("utf-8 stdout")
}

fn stderr(output: &Output) -> String {
    String::from_utf8(output.stderr.clone()).expect("utf-8 stderr")
}

/// A file in a fresh folder of the system's temp dir, named after the test; the folder goes
/// when the returned guard is dropped.
fn temp_file(test: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = temp_dir(&format!("cli-{test}")).expect("temp dir");
    let path = dir.path().join("sweep.yaml");
    std::fs::write(&path, text).expect("write temp file");
    (dir, path)
}

fn path_str(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

#[test]
fn validate_a_good_file_prints_one_summary_line() {
    for (file, summary) in [
        (
            "ablation.yaml",
            "ok: sweep `ablation`, 24 runs (1 axis × 3 seeds), profile small, source synthetic-kitti, 3 targets",
        ),
        (
            "methods.yaml",
            "ok: sweep `methods`, 12 runs (1 axis × 1 seed), profile small, source synthetic-kitti, 3 targets",
        ),
        (
            "noise.yaml",
            "ok: sweep `noise`, 6 runs (1 axis × 1 seed), profile small, source synthetic-kitti, 3 targets",
        ),
        (
            "smoke.yaml",
            "ok: sweep `smoke`, 3 runs (1 axis × 1 seed), profile smoke, source synthetic-kitti, 3 targets",
        ),
    ] {
        let path = sweeps(file);
        let output = run(&["validate", &path]);
        assert!(output.status.success(), "{file}: {}", stderr(&output));
        assert_eq!(stdout(&output), format!("{path}: {summary}\n"));
        assert_eq!(stderr(&output), "");
    }
}

#[test]
fn validate_a_bad_file_prints_every_problem_with_its_position() {
    let (_dir, path) = temp_file(
        "bad",
        "name: bad\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\nbase:\n  noise.ratoi: 0.1\n  noise: {ratio: 1.5}\n",
    );
    let file = path_str(&path);
    let output = run(&["validate", file]);
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(
        stdout(&output),
        format!(
            "{file}:5:3: base.noise.ratoi: unknown key `noise.ratoi` (did you mean `noise.ratio`?)\n\
             {file}:6:18: base.noise.ratio: must be a number in [0, 1), found 1.5\n\
             {file}: 2 problems\n"
        )
    );
}

#[test]
fn validate_a_missing_file_says_which() {
    let output = run(&["validate", "no/such/sweep.yaml"]);
    assert_eq!(output.status.code(), Some(2));
    let err = stderr(&output);
    assert!(err.starts_with("error: cannot read sweep file no/such/sweep.yaml: "), "{err}");
}

#[test]
fn validate_keys_prints_the_key_table() {
    let output = run(&["validate", "--keys"]);
    assert!(output.status.success());
    let text = stdout(&output);
    assert_eq!(text.lines().count(), spec::schema::KEY_COUNT + 1, "{text}");
    for key in ["eval_every ", "loss.npn_confidence ", "loss.class_weights "] {
        assert!(text.lines().any(|l| l.starts_with(key)), "{key}: {text}");
    }
    assert!(
        text.lines().any(|l| l.starts_with("noise.ratio ") && l.contains("number in [0, 1)")),
        "{text}"
    );
}

#[test]
fn expand_prints_an_aligned_table_and_the_total() {
    let output = run(&["expand", &sweeps("ablation.yaml")]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 26, "{text}");
    assert_eq!(lines[25], "total: 24 runs");
    let header = lines[0];
    let columns = ["id", "label", "method", "noise", "polarmix", "npn", "branch", "seed"];
    let starts: Vec<usize> =
        columns.iter().map(|c| header.find(&format!("  {c}")).unwrap() + 2).collect();
    assert_eq!(
        lines[1].split("  ").filter(|c| !c.is_empty()).map(str::trim).collect::<Vec<_>>()[2..],
        ["10% DGLSS", "dglss", "symmetric 0.1", "false", "false", "none", "0"]
    );
    for row in &lines[1..25] {
        // Every cell starts under its header, after two spaces of padding.
        for &start in &starts {
            assert_ne!(row.as_bytes()[start], b' ', "{row}");
            assert_eq!(&row[start - 2..start], "  ", "{row}");
        }
        let id = &row[starts[0]..starts[0] + 8];
        assert!(id.chars().all(|c| c.is_ascii_hexdigit()), "{row}");
    }
    // Seeds are innermost: the last row is 10% DuNe's third seed.
    assert!(lines[24].contains("10% DuNe") && lines[24].contains("strong"), "{}", lines[24]);
    assert!(lines[24].trim_end().ends_with("  2"), "{}", lines[24]);
}

#[derive(serde::Deserialize)]
struct JsonRun {
    index: u64,
    id: String,
    label: String,
    spec: RunSpec,
}

#[test]
fn expand_json_has_full_ids_that_match_the_specs() {
    let output = run(&["expand", "--format", "json", &sweeps("ablation.yaml")]);
    assert!(output.status.success(), "{}", stderr(&output));
    let runs: Vec<JsonRun> = serde_json::from_str(&stdout(&output)).expect("valid JSON");
    assert_eq!(runs.len(), 24);
    for (i, run) in runs.iter().enumerate() {
        assert_eq!(run.index, i as u64);
        assert_eq!(run.id, run_id(&run.spec).to_string());
        assert_eq!(run.id.len(), 36);
    }
    assert_eq!(runs[0].label, "10% DGLSS");
    let table = stdout(&run(&["expand", &sweeps("ablation.yaml")]));
    assert!(
        table.lines().nth(1).unwrap().contains(&run_id(&runs[0].spec).simple().to_string()[..8])
    );
}

#[test]
fn expand_tsv_has_every_key() {
    let output = run(&["expand", "--format", "tsv", &sweeps("methods.yaml")]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split('\t').collect()).collect();
    assert_eq!(rows.len(), 13);
    assert_eq!(rows[0][..7], ["index", "id", "label", "profile", "source", "targets", "method"]);
    assert_eq!(rows[0].len(), 6 + spec::schema::KEY_COUNT + 1);
    assert!(rows.iter().all(|r| r.len() == rows[0].len()));
    let column = |name: &str| rows[0].iter().position(|c| *c == name).unwrap();
    let last = &rows[12];
    assert_eq!(last[column("method")], "dune");
    assert_eq!(last[column("noise.ratio")], "0.5");
    assert_eq!(last[column("branch")], "weak");
    assert_eq!(last[column("targets")], "synthetic-kitti,synthetic-nuscenes,synthetic-poss");
    assert_eq!(last[1].len(), 36);
}

#[test]
fn expand_notes_duplicates_and_refuses_bad_files() {
    let (_dir, path) = temp_file(
        "dup",
        "name: dup\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\naxes:\n  - product: {steps: [5, 5, 6]}\n",
    );
    let file = path_str(&path);
    let output = run(&["expand", file]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(stdout(&output).lines().last(), Some("total: 2 runs (1 duplicate left out)"));
    assert_eq!(
        stderr(&output),
        format!("{file}:5:26: note: run 1 is the same run as run 0; it is left out\n")
    );

    let (_bad_dir, bad) = temp_file(
        "bad-expand",
        "name: x\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\nbase: {method: dune}\n",
    );
    let file = path_str(&bad);
    let output = run(&["expand", file]);
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(stdout(&output), "");
    assert_eq!(
        stderr(&output),
        format!(
            "{file}:4:16: base.method: run 0: method `dune` needs a branch, strong or weak; none is set\n{file}: 1 problem\n"
        )
    );
}

#[test]
fn help_texts_explain_the_commands() {
    let help = stdout(&run(&["expand", "--help"]));
    assert!(help.contains("--format"), "{help}");
    assert!(help.contains("json"), "{help}");
    let help = stdout(&run(&["validate", "--help"]));
    assert!(help.contains("FILE:LINE:COL"), "{help}");
    assert!(help.contains("--keys"), "{help}");
}

#[test]
fn help_lists_the_exit_statuses() {
    let help = stdout(&run(&["--help"]));
    for line in ["Exit status:", "  2    invalid input or usage", "  130  interrupted by SIGINT"] {
        assert!(help.contains(line), "{line:?} in:\n{help}");
    }
}

#[test]
fn run_refuses_a_bad_file_with_the_diagnostics_validate_prints() {
    let (_dir, path) = temp_file(
        "bad-run",
        "name: bad\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\nbase:\n  noise.ratoi: 0.1\n",
    );
    let file = path_str(&path);
    let validate = run(&["validate", file]);
    let output = run(&["run", file]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert_eq!(stderr(&output), stdout(&validate), "the same lines, on stderr");
    assert!(stderr(&output).contains(":5:3: base.noise.ratoi: unknown key"), "{}", stderr(&output));
    assert_eq!(stdout(&output), "");
    // Nothing was started: no run folder for the sweep.
    assert!(!Path::new("runs/bad").exists());
}

#[test]
fn usage_and_input_errors_exit_2_with_the_problem_named() {
    use trainer::device::ComputeDevice;
    let smoke = sweeps("smoke.yaml");
    // What this build says of a second GPU and of `--gpus all` here: a CPU-only build that it has
    // no GPU support, a GPU build how many GPUs the driver lists (CI: none, lavapipe is a CPU).
    let no_vulkan1 = ComputeDevice::Gpu(1).check_present().err().map(|e| format!("--device {e}"));
    let gpus_all = match ComputeDevice::all_gpus() {
        Err(e) => e,
        Ok(_) => "sweep peer needs --connect ENDPOINT".to_owned(),
    };
    let mut cases = vec![
        (vec!["run", &smoke, "--device", "tpu:0"], "--device tpu:0"),
        (vec!["status", "no/such/dir"], "no/such/dir: no sweep.db here"),
        (vec!["report", "no/such/dir"], "no/such/dir: no sweep.db here"),
        (vec!["expand", "--format", "yaml", &smoke], "invalid value 'yaml'"),
        (vec!["peer", "--role", "trainer", "--namespace", "x", "--slots", "0"], "--slots 0"),
        (
            vec!["peer", "--role", "trainer", "--namespace", "x", "--device", "vulkan:0,gpu:0"],
            "device vulkan:0 is listed twice",
        ),
        (vec!["peer", "--role", "trainer", "--namespace", "x", "--gpus", "all"], gpus_all.as_str()),
        (vec!["peer", "--role", "trainer", "--namespace", "x", "--gpus", "2"], "expected `all`"),
        (
            vec![
                "peer",
                "--role",
                "trainer",
                "--namespace",
                "x",
                "--gpus",
                "all",
                "--device",
                "cpu",
            ],
            "cannot be used with",
        ),
        (vec!["run", &smoke, "--device", "cpu,cpu"], "cpu is listed twice"),
        (
            vec!["run", &smoke, "--set", "train_on=gpu"],
            "smoke.yaml trains on GPUs only (train_on: gpu), but the local trainers run on \
             --device cpu",
        ),
    ];
    // A machine with two GPUs has a vulkan:1, which then starts a sweep: not a usage error.
    if let Some(says) = &no_vulkan1 {
        cases.push((vec!["run", &smoke, "--device", "cpu,vulkan:1"], says.as_str()));
        cases.push((
            vec!["peer", "--role", "trainer", "--namespace", "x", "--device", "cpu,vulkan:1"],
            says.as_str(),
        ));
    }
    if !trainer::device::GPU_BUILT {
        let says = no_vulkan1.as_deref().unwrap_or_default();
        assert!(says.starts_with("--device vulkan:1: this binary was built without GPU"), "{says}");
    }
    for (args, says) in cases {
        let output = run(&args);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {}", stderr(&output));
        assert!(stderr(&output).contains(says), "{args:?}: {}", stderr(&output));
    }
}

#[test]
fn cuda_is_said_to_be_vulkan() {
    let output = run(&["peer", "--role", "trainer", "--namespace", "x", "--device", "cuda:0"]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert!(
        stderr(&output).contains("note: --device cuda:0 is the Vulkan device vulkan:0"),
        "{}",
        stderr(&output)
    );
}

#[test]
fn validate_json_gives_every_diagnostic_with_its_position() {
    let (_dir, path) = temp_file(
        "json",
        "name: bad\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\nbase:\n  noise.ratoi: 0.1\n  noise: {ratio: 1.5}\n",
    );
    let output = run(&["validate", "--format", "json", path_str(&path)]);
    assert_eq!(output.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_str(&stdout(&output)).expect("JSON on stdout");
    assert_eq!(v["ok"], false);
    assert_eq!(v["runs"], serde_json::Value::Null);
    let d = v["diagnostics"].as_array().expect("a diagnostics array");
    assert_eq!(d.len(), 2, "{v}");
    assert_eq!(
        (&d[0]["severity"], &d[0]["line"], &d[0]["column"], &d[0]["path"]),
        (&"error".into(), &5.into(), &3.into(), &"base.noise.ratoi".into())
    );
    assert_eq!((&d[1]["line"], &d[1]["column"]), (&6.into(), &18.into()));

    let output = run(&["validate", "--format", "json", &sweeps("ablation.yaml")]);
    assert!(output.status.success(), "{}", stderr(&output));
    let v: serde_json::Value = serde_json::from_str(&stdout(&output)).expect("JSON on stdout");
    assert_eq!((&v["ok"], &v["runs"]), (&true.into(), &24.into()));
}

/// The cells of one CSV line, quotes undone (RFC 4180; no line breaks inside cells here).
fn csv_cells(line: &str) -> Vec<String> {
    let mut cells = vec![String::new()];
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                chars.next();
                cells.last_mut().unwrap().push('"');
            }
            ('"', _) => quoted = !quoted,
            (',', false) => cells.push(String::new()),
            (c, _) => cells.last_mut().unwrap().push(c),
        }
    }
    cells
}

#[test]
fn expand_csv_holds_the_same_cells_as_tsv_and_table_is_text() {
    let file = sweeps("ablation.yaml");
    let tsv = stdout(&run(&["expand", "--format", "tsv", &file]));
    let csv = stdout(&run(&["expand", "--format", "csv", &file]));
    let tsv_rows: Vec<Vec<String>> =
        tsv.lines().map(|l| l.split('\t').map(str::to_owned).collect()).collect();
    let csv_rows: Vec<Vec<String>> = csv.lines().map(csv_cells).collect();
    assert_eq!(csv_rows, tsv_rows);
    assert_eq!(csv_rows.len(), 25, "a header and 24 runs");
    assert!(csv.contains("\"synthetic-kitti,"), "the targets cell is quoted: {csv}");
    // `table`, the old name of `text`, still works.
    assert_eq!(
        stdout(&run(&["expand", "--format", "table", &file])),
        stdout(&run(&["expand", &file]))
    );
}

#[test]
fn completions_are_printed_for_each_shell() {
    for (shell, marker) in
        [("bash", "complete -F _sweep"), ("zsh", "#compdef sweep"), ("fish", "complete -c sweep")]
    {
        let output = run(&["completions", shell]);
        assert!(output.status.success(), "{shell}: {}", stderr(&output));
        let text = stdout(&output);
        assert!(text.contains(marker), "{shell}: {marker:?} missing");
        assert!(text.contains("validate") && text.contains("format"), "{shell}: subcommands");
    }
}

#[test]
fn set_changes_every_run_and_its_problems_name_the_set() {
    let file = sweeps("ablation.yaml");
    let output = run(&["expand", "--format", "json", "--set", "loss.npn_confidence=0.8", &file]);
    assert!(output.status.success(), "{}", stderr(&output));
    let runs: Vec<serde_json::Value> = serde_json::from_str(&stdout(&output)).unwrap();
    assert_eq!(runs.len(), 24);
    assert!(runs.iter().all(|r| r["spec"]["loss"]["npn_confidence"] == 0.8), "{runs:?}");

    let output = run(&["validate", "--set", "noise.ratoi=0.1", "--set", "seeds=3", &file]);
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(
        stdout(&output),
        format!(
            "--set noise.ratoi=0.1:1:1: noise.ratoi: unknown key `noise.ratoi` (did you mean `noise.ratio`?)\n\
             {file}: 1 problem\n"
        )
    );
    let output = run(&["validate", "--set", "seeds=5", "--set", "name=ablation-5", &file]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        stdout(&output).contains("ok: sweep `ablation-5`, 40 runs (1 axis × 5 seeds)"),
        "{}",
        stdout(&output)
    );
}
