//! `--set KEY=VALUE`: what each kind of set changes, and its problems with their origin.

use protocol::run::Profile;

use super::schema::{Key, values_of};
use super::*;

fn sets(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

fn with(text: &str, list: &[&str]) -> Sweep {
    match parse_with_sets(text, &sets(list)) {
        Ok(sweep) => sweep,
        Err(d) => panic!("unexpected problems: {d:?}"),
    }
}

/// Each problem as `ORIGIN LINE:COL: path: message`.
fn problems(text: &str, list: &[&str]) -> Vec<String> {
    match parse_with_sets(text, &sets(list)) {
        Ok(sweep) => panic!("expected problems, got {} runs", sweep.len()),
        Err(d) => d
            .iter()
            .map(|d| match d.origin {
                Origin::File => format!("file {d}"),
                Origin::Set(i) => format!("set{i} {d}"),
            })
            .collect(),
    }
}

fn shown(run: &Run, key: Key) -> String {
    key.def().show(values_of(&run.spec)[key as usize])
}

const ABLATION: &str = include_str!("../../sweeps/ablation.yaml");
const HEAD: &str = "name: t\nsource: synthetic-kitti\ntargets: [synthetic-kitti]\n";

#[test]
fn no_sets_is_the_file() {
    let a: Vec<Run> = parse(ABLATION).unwrap().runs().collect();
    let b: Vec<Run> = with(ABLATION, &[]).runs().collect();
    assert_eq!(a, b);
}

#[test]
fn a_run_key_set_reaches_every_run_and_changes_their_ids() {
    let file = parse(ABLATION).unwrap();
    let set = with(ABLATION, &["loss.npn_confidence=0.8"]);
    assert_eq!(set.len(), file.len());
    for (a, b) in file.runs().zip(set.runs()) {
        assert_eq!(shown(&b, Key::LossNpnConfidence), "0.8");
        assert_eq!(a.label, b.label);
        assert_ne!(a.id, b.id, "a changed setting is another run");
    }
    // The nested spelling and the `base.` spelling are the same set.
    let nested = with(ABLATION, &["loss={npn_confidence: 0.8}"]);
    let based = with(ABLATION, &["base.loss.npn_confidence=0.8"]);
    let ids = |s: &Sweep| s.runs().map(|r| r.id).collect::<Vec<_>>();
    assert_eq!(ids(&nested), ids(&set));
    assert_eq!(ids(&based), ids(&set));
}

#[test]
fn a_set_beats_axes_and_overrides_and_overrides_see_it() {
    // The ablation varies noise.ratio per case; set to 0.5 the DuNe rows take the override for
    // high noise (branch weak) unless their case names a branch, and the cases that differed
    // only in the ratio become one run.
    let set = with(ABLATION, &["noise.ratio=0.5"]);
    let runs: Vec<Run> = set.runs().collect();
    assert!(runs.iter().all(|r| shown(r, Key::NoiseRatio) == "0.5"));
    let file = parse(ABLATION).unwrap();
    assert!(set.len() < file.len(), "{} runs, as many as the file's {}", set.len(), file.len());
    assert!(!set.duplicates().is_empty());
    assert!(set.notes().iter().any(|n| n.message.contains("same run as")), "{:?}", set.notes());
    let dune_default: Vec<&Run> =
        runs.iter().filter(|r| shown(r, Key::Method) == "dune" && r.label == "10% DuNe").collect();
    for r in dune_default {
        assert_eq!(shown(r, Key::Branch), "weak", "the override on noise.ratio >= 0.5 applies");
    }
    // A product axis that only varied the set key is gone.
    let text = format!("{HEAD}axes:\n  - product: {{noise.ratio: [0.1, 0.2]}}\n");
    assert_eq!(parse(&text).unwrap().len(), 2);
    assert_eq!(with(&text, &["noise.ratio=0.3"]).len(), 1);
}

#[test]
fn top_level_sets_replace_the_files_values() {
    let s = with(
        ABLATION,
        &["name=ablation-3seeds", "seeds=3", "profile=smoke", "report.checkpoint=final"],
    );
    assert_eq!(s.name(), "ablation-3seeds");
    assert_eq!(s.seed_count(), 3);
    assert_eq!(s.profile(), Profile::Smoke);
    assert_eq!(s.report().checkpoint, protocol::CheckpointKind::Final);
    assert_eq!(s.report().layout, Layout::Table4, "the rest of the report block stays");
    // A file without a report block gets one with the default layout.
    let s =
        with(HEAD, &["report.checkpoint=final", "targets=[synthetic-poss, synthetic-nuscenes]"]);
    assert_eq!(s.report().layout, Layout::Table2);
    assert_eq!(s.report().checkpoint, protocol::CheckpointKind::Final);
    assert_eq!(s.targets().len(), 2);
    assert_eq!(with(HEAD, &["train_on=cpu"]).train_on(), crate::TrainOn::Cpu);
}

#[test]
fn problems_of_a_set_name_the_set_and_a_column_inside_it() {
    assert_eq!(
        problems(HEAD, &["noise.ratoi=0.1"]),
        ["set0 1:1: noise.ratoi: unknown key `noise.ratoi` (did you mean `noise.ratio`?)"]
    );
    assert_eq!(
        problems(HEAD, &["steps=10", "noise.ratio=1.5"]),
        ["set1 1:13: noise.ratio: must be a number in [0, 1), found 1.5"]
    );
    assert_eq!(
        problems(HEAD, &["profile=huge"]),
        ["set0 1:9: profile: unknown profile `huge`; expected one of: smoke, small, paper"]
    );
    assert_eq!(
        problems(HEAD, &["noise.ratio"]),
        ["set0 1:1: --set takes KEY=VALUE (e.g. noise.ratio=0.2), found `noise.ratio`"]
    );
    let twice = problems(HEAD, &["steps=10", "steps=20"]);
    assert_eq!(
        twice,
        ["set1 1:1: steps: `steps` is set twice on the command line (first by --set steps=10)"]
    );
    let axes = problems(HEAD, &["axes=[]"]);
    assert_eq!(axes.len(), 1);
    assert!(axes[0].starts_with("set0 1:1: axes: --set cannot replace `axes`"), "{axes:?}");
    // A combination a set makes invalid is found by resolving the runs, as in the file.
    let combo = problems(&format!("{HEAD}base: {{method: dglss}}\n"), &["branch=strong"]);
    assert_eq!(combo.len(), 1, "{combo:?}");
    assert!(combo[0].starts_with("set0 1:8: branch:"), "{combo:?}");
}

#[test]
fn the_files_problems_come_first_and_the_sets_are_still_checked() {
    let bad = format!("{HEAD}base:\n  noise.ratoi: 0.1\n");
    let found = problems(&bad, &["stpes=3"]);
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found[0].starts_with("file 5:3: base.noise.ratoi"), "{found:?}");
    assert!(found[1].starts_with("set0 1:1: stpes: unknown key `stpes`"), "{found:?}");
}
