//! `--set KEY=VALUE` from the command line: the last word on a key, without editing the file.
//!
//! - A top-level key (`name`, `profile`, `source`, `targets`, `seeds`, `report`, `train_on`) or
//!   one key of the report block (`report.checkpoint=final`) replaces the file's value.
//! - A run key (`noise.ratio=0.2`, `optimizer.lr=0.01`, a group as `noise={kind: pair, ratio:
//!   0.2}`, or spelled `base.noise.ratio`) gives every run that value: it replaces the key in
//!   `base` and takes it out of every axis and every override's `set`, so nothing varies it any
//!   more (grid points that become the same run are noted as duplicates) and the overrides'
//!   `when` see it.
//!
//! The value is YAML, as in the file. Each set is checked by the same code as the file; its
//! problems carry [`Origin::Set`] and a column inside the argument. The file's own problems come
//! first: a set does not repair a file that does not parse.

use super::diag::{Diagnostic, Diags, Origin, Pos};
use super::parse::{self, Place};
use super::yaml::{self, Kind, Node};
use super::{Axis, Setting, SweepParts};

/// Top-level keys a set may replace.
const TOP: [&str; 7] = ["name", "profile", "source", "targets", "seeds", "report", "train_on"];
/// Top-level keys that hold structure a one-line set cannot sensibly replace.
const STRUCTURE: [&str; 3] = ["base", "axes", "overrides"];

/// Where set `i`'s positions live while the file is parsed: past the file's last line, so the
/// positions of the file and of each set never meet (see [`remap`]).
pub(crate) struct Lines {
    first: u32,
}

impl Lines {
    pub(crate) fn after(text: &str) -> Lines {
        let lines = u32::try_from(text.split('\n').count()).unwrap_or(u32::MAX / 2);
        Lines { first: lines.saturating_add(1) }
    }

    fn line(&self, set: usize) -> u32 {
        self.first.saturating_add(u32::try_from(set).unwrap_or(u32::MAX / 2))
    }
}

/// The sets that are run keys, as one-entry settings mappings (what `base` would hold).
pub(crate) struct RunSets(Vec<Node>);

/// Reads every set: top-level ones go into `root` (a mapping, or the file's own error stands),
/// run keys are returned for [`apply_runs`]. Problems go to `diags` at set positions.
pub(crate) fn apply_top(
    root: &mut Node,
    sets: &[String],
    lines: &Lines,
    diags: &mut Diags,
) -> RunSets {
    let mut runs = Vec::new();
    let mut seen: Vec<(String, usize)> = Vec::new();
    for (i, text) in sets.iter().enumerate() {
        let line = lines.line(i);
        let Some((key, value)) = read(text, line, diags) else { continue };
        let Kind::Str(name) = &key.kind else { continue };
        let name = name.strip_prefix("base.").unwrap_or(name).to_owned();
        if let Some((_, first)) = seen.iter().find(|(k, _)| *k == name) {
            diags.error(
                key.pos,
                &name,
                format!(
                    "`{name}` is set twice on the command line (first by --set {})",
                    sets[*first]
                ),
            );
            continue;
        }
        seen.push((name.clone(), i));
        let top = name.split('.').next().unwrap_or_default();
        if STRUCTURE.contains(&name.as_str()) {
            diags.error(
                key.pos,
                &name,
                format!(
                    "--set cannot replace `{name}`; set a run key instead (e.g. \
                     noise.ratio=0.2), which every run then takes, or edit the file"
                ),
            );
        } else if TOP.contains(&name.as_str()) {
            replace(root, Node { pos: key.pos, kind: Kind::Str(name) }, value);
        } else if top == "report" {
            let sub = Node { pos: key.pos, kind: Kind::Str(name["report.".len()..].to_owned()) };
            replace_in_report(root, sub, value);
        } else {
            let key = Node { pos: key.pos, kind: Kind::Str(name) };
            runs.push(Node { pos: key.pos, kind: Kind::Map(vec![(key, value)]) });
        }
    }
    RunSets(runs)
}

/// `KEY=VALUE` as a key node and a value node at set positions (line `line`, columns inside the
/// argument), or `None` after reporting why it cannot be read.
fn read(text: &str, line: u32, diags: &mut Diags) -> Option<(Node, Node)> {
    let Some((key, value)) = text.split_once('=').filter(|(k, _)| !k.trim().is_empty()) else {
        diags.error(
            Pos::new(line, 1),
            "",
            format!("--set takes KEY=VALUE (e.g. noise.ratio=0.2), found `{text}`"),
        );
        return None;
    };
    let key_chars = u32::try_from(key.chars().count()).unwrap_or(u32::MAX);
    // `KEY: VALUE` is a one-entry mapping in YAML; positions after the key move back by one,
    // to where they are in `KEY=VALUE`. (An argument with a line break keeps its first line.)
    let at = |pos: Pos| {
        let col = if pos.line == 1 && pos.col > key_chars + 1 { pos.col - 1 } else { pos.col };
        Pos::new(line, col)
    };
    let mut diagnostic = |d: Diagnostic| diags.list.push(Diagnostic { pos: at(d.pos), ..d });
    let root = match yaml::parse(&format!("{key}: {value}")) {
        Ok(Some(root)) => root,
        Ok(None) => return None,
        Err(error) => {
            diagnostic(error);
            return None;
        }
    };
    let Kind::Map(mut pairs) = root.kind else {
        diags.error(Pos::new(line, 1), "", format!("--set takes KEY=VALUE, found `{text}`"));
        return None;
    };
    if pairs.len() != 1 {
        diags.error(Pos::new(line, 1), "", format!("--set takes one KEY=VALUE, found `{text}`"));
        return None;
    }
    let (mut k, mut v) = pairs.remove(0);
    shift(&mut k, &at);
    shift(&mut v, &at);
    Some((k, v))
}

fn shift(node: &mut Node, at: &impl Fn(Pos) -> Pos) {
    node.pos = at(node.pos);
    match &mut node.kind {
        Kind::Seq(items) => items.iter_mut().for_each(|n| shift(n, at)),
        Kind::Map(pairs) => pairs.iter_mut().for_each(|(k, v)| {
            shift(k, at);
            shift(v, at);
        }),
        _ => {}
    }
}

/// Puts `key: value` into the mapping `map`, replacing an entry of the same key.
fn replace(map: &mut Node, key: Node, value: Node) {
    let Kind::Map(pairs) = &mut map.kind else { return };
    match pairs.iter_mut().find(|(k, _)| k.kind == key.kind) {
        Some(pair) => pair.1 = value,
        None => pairs.push((key, value)),
    }
}

/// `report.KEY`: into the file's report block, or a new one with the default layout.
fn replace_in_report(root: &mut Node, key: Node, value: Node) {
    let Kind::Map(pairs) = &mut root.kind else { return };
    let report = Kind::Str("report".to_owned());
    if let Some((_, block)) = pairs.iter_mut().find(|(k, _)| k.kind == report) {
        replace(block, key, value);
    } else {
        let pos = key.pos;
        let layout = (
            Node { pos, kind: Kind::Str("layout".to_owned()) },
            Node { pos, kind: Kind::Str(super::Layout::Table2.name().to_owned()) },
        );
        let block = Node { pos, kind: Kind::Map(vec![layout, (key, value)]) };
        pairs.push((Node { pos, kind: report }, block));
    }
}

/// Checks the run-key sets as `base` is checked and makes each the value of every run of
/// `parts` (only checks them when the file itself did not parse).
pub(crate) fn apply_runs(parts: Option<&mut SweepParts>, sets: &RunSets, diags: &mut Diags) {
    let settings: Vec<Setting> =
        sets.0.iter().flat_map(|node| parse::settings(node, "", Place::Base, diags)).collect();
    let Some(parts) = parts else { return };
    for set in settings {
        parts.base.retain(|s| s.key != set.key);
        for axis in &mut parts.axes {
            match axis {
                Axis::Cases(cases) => {
                    cases.iter_mut().for_each(|c| c.settings.retain(|s| s.key != set.key));
                }
                Axis::Product(lists) | Axis::Zip(lists) => lists.retain(|(k, _)| *k != set.key),
            }
        }
        for o in &mut parts.overrides {
            o.set.retain(|s| s.key != set.key);
        }
        parts.base.push(set);
    }
    // An axis with no lists left, or an override with nothing left to set, says nothing.
    parts.axes.retain(|a| !matches!(a, Axis::Product(l) | Axis::Zip(l) if l.is_empty()));
    parts.overrides.retain(|o| !o.set.is_empty());
}

/// Gives the problems found at set positions their origin and their line inside the argument.
pub(crate) fn remap(diagnostics: &mut [Diagnostic], lines: &Lines) {
    for d in diagnostics {
        if d.pos.line >= lines.first {
            let set = usize::try_from(d.pos.line - lines.first).unwrap_or(usize::MAX);
            d.origin = Origin::Set(set);
            d.pos.line = 1;
        }
    }
}
