//! From the YAML tree to a [`Sweep`](super::Sweep): top-level keys, domains, settings (dotted or nested),
//! axes, overrides, seeds and the report block. Every problem is recorded and parsing goes on,
//! so one pass reports them all; a part with an error is left out of the result, which is only
//! built when no error was found.

use std::collections::HashMap;

use protocol::run::{Domain, Profile, RealDataset, SyntheticDomain};

use super::diag::{Diags, Pos, suggestion};
use super::schema::{self, Key, KeyDef, KeyType, Value, in_range};
use super::yaml::{Kind, Node};
use super::{
    Axis, Case, Column, Cond, Layout, Op, Override, ReportSpec, Seeds, Setting, SweepParts, TrainOn,
};

/// Top-level keys, in the order the docs present them.
const TOP_KEYS: [&str; 10] = [
    "name",
    "profile",
    "source",
    "targets",
    "base",
    "axes",
    "overrides",
    "seeds",
    "report",
    "train_on",
];

fn join(path: &str, key: &str) -> String {
    if path.is_empty() { key.to_owned() } else { format!("{path}.{key}") }
}

fn index(path: &str, i: usize) -> String {
    format!("{path}[{i}]")
}

/// The entries of a mapping whose keys are strings; duplicate keys are reported and dropped
/// (the first one counts). `None` (with an error) when the node is not a mapping.
fn entries<'a>(
    node: &'a Node,
    path: &str,
    diags: &mut Diags,
) -> Option<Vec<(&'a str, &'a Node, &'a Node)>> {
    let Kind::Map(pairs) = &node.kind else {
        let what = if path.is_empty() { "the file" } else { "this" };
        diags.error(
            node.pos,
            path,
            format!("{what} should be a mapping of keys, found {}", node.describe()),
        );
        return None;
    };
    let mut seen: HashMap<&str, Pos> = HashMap::new();
    let mut out = Vec::with_capacity(pairs.len());
    for (key, value) in pairs {
        let Kind::Str(name) = &key.kind else {
            diags.error(key.pos, path, format!("keys are names, found {}", key.describe()));
            continue;
        };
        if let Some(first) = seen.get(name.as_str()) {
            diags.error(
                key.pos,
                &join(path, name),
                format!("duplicate key `{name}` (first at {first})"),
            );
            continue;
        }
        seen.insert(name, key.pos);
        out.push((name.as_str(), key, value));
    }
    Some(out)
}

fn string<'a>(node: &'a Node, path: &str, what: &str, diags: &mut Diags) -> Option<&'a str> {
    match &node.kind {
        Kind::Str(s) => Some(s),
        _ => {
            diags.error(
                node.pos,
                path,
                format!("{what} should be a string, found {}", node.describe()),
            );
            None
        }
    }
}

fn list<'a>(node: &'a Node, path: &str, what: &str, diags: &mut Diags) -> Option<&'a [Node]> {
    match &node.kind {
        Kind::Seq(items) => Some(items),
        _ => {
            diags.error(
                node.pos,
                path,
                format!("{what} should be a list, found {}", node.describe()),
            );
            None
        }
    }
}

fn one_of(kind: &str, word: &str, names: &[&str]) -> String {
    format!(
        "unknown {kind} `{word}`; expected one of: {}{}",
        names.join(", "),
        suggestion(word, names.iter().copied())
    )
}

fn article(text: &str) -> &'static str {
    if text.starts_with("integer") { "an" } else { "a" }
}

/// Reads one value of `def`'s type; `ranged` also checks its range (conditions don't, so
/// `noise.ratio: {lt: 1}` is fine).
pub(crate) fn value(def: &KeyDef, node: &Node, ranged: bool) -> Result<Value, String> {
    match (def.ty, &node.kind) {
        (KeyType::Bool, Kind::Bool(b)) => Ok(Value::Bool(*b)),
        (KeyType::Bool, _) => Err(format!("expected true or false, found {}", node.describe())),
        (KeyType::Enum(names), Kind::Str(s)) => match names.iter().position(|n| n == s) {
            Some(i) => Ok(Value::Enum(u8::try_from(i).unwrap_or(u8::MAX))),
            None => Err(one_of(def.name, s, names)),
        },
        (KeyType::Enum(names), _) => {
            Err(format!("expected one of: {}; found {}", names.join(", "), node.describe()))
        }
        (KeyType::Float(lo, hi), Kind::Int(_) | Kind::Float(_)) => {
            let x = match node.kind {
                Kind::Int(i) => i as f64,
                Kind::Float(x) => x,
                _ => 0.0,
            };
            if !x.is_finite() {
                return Err(format!("must be a finite number, found `{x}`"));
            }
            if ranged && !in_range(x, lo, hi) {
                let range = def.type_text();
                return Err(format!("must be {} {range}, found {x}", article(&range)));
            }
            // -0.0 and 0.0 are the same setting; keep one spelling for the run id.
            Ok(Value::Float(if x == 0.0 { 0.0 } else { x }))
        }
        (KeyType::Float(..), _) => Err(format!("expected a number, found {}", node.describe())),
        (KeyType::UInt(min, max), Kind::Int(_) | Kind::Float(_)) => {
            let (shown, whole): (String, Option<i128>) = match node.kind {
                Kind::Int(i) => (i.to_string(), Some(i128::from(i))),
                // 1e5 is a float in YAML but a fine step count. A whole float too large for
                // i128 saturates, so 1e26 is refused by the range check, not as a fraction.
                Kind::Float(x) if x.is_finite() && x.fract() == 0.0 => {
                    (x.to_string(), Some(x as i128))
                }
                Kind::Float(x) => (x.to_string(), None),
                _ => (String::new(), None),
            };
            let Some(n) = whole else {
                return Err(format!("expected a whole number, found `{shown}`"));
            };
            match u64::try_from(n) {
                Ok(n) if !ranged || (min..=max).contains(&n) => Ok(Value::UInt(n)),
                _ => {
                    let range = def.type_text();
                    Err(format!("must be {} {range}, found {shown}", article(&range)))
                }
            }
        }
        (KeyType::UInt(..), _) => Err(format!("expected an integer, found {}", node.describe())),
    }
}

/// Where a settings mapping sits, for the keys that are special there.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Place {
    Base,
    Case,
    Set,
    When,
    Product,
    Zip,
}

/// One leaf of a settings mapping: the key, its full path and the value node.
struct Leaf<'a> {
    key: Key,
    path: String,
    value: &'a Node,
}

/// Flattens nested groups (`noise: {ratio: 0.1}`) and dotted keys (`noise.ratio: 0.1`) into
/// leaves, reporting unknown keys (with a suggestion), misplaced special keys and keys given
/// twice in any spelling.
fn leaves<'a>(node: &'a Node, path: &str, place: Place, diags: &mut Diags) -> Vec<Leaf<'a>> {
    let mut out = Vec::new();
    let mut seen: HashMap<Key, Pos> = HashMap::new();
    flatten(node, "", path, place, &mut seen, &mut out, diags);
    out
}

fn flatten<'a>(
    node: &'a Node,
    prefix: &str,
    path: &str,
    place: Place,
    seen: &mut HashMap<Key, Pos>,
    out: &mut Vec<Leaf<'a>>,
    diags: &mut Diags,
) {
    let Some(items) = entries(node, path, diags) else { return };
    for (name, key_node, value) in items {
        let full = format!("{prefix}{name}");
        let key_path = join(path, name);
        if let Some(key) = Key::from_name(&full) {
            if let Some(first) = seen.get(&key) {
                diags.error(
                    key_node.pos,
                    &key_path,
                    format!("`{full}` is set twice (first at {first})"),
                );
                continue;
            }
            seen.insert(key, key_node.pos);
            out.push(Leaf { key, path: key_path, value });
        } else if schema::groups().any(|g| g == full) {
            if matches!(value.kind, Kind::Map(_)) {
                flatten(value, &format!("{full}."), &key_path, place, seen, out, diags);
            } else {
                diags.error(
                    value.pos,
                    &key_path,
                    format!(
                        "`{full}` is a group of keys ({}); give it a mapping or use dotted keys, found {}",
                        schema::members(&full).join(", "),
                        value.describe()
                    ),
                );
            }
        } else if full == "seed" {
            diags.error(
                key_node.pos,
                &key_path,
                "`seed` is not a key: runs take their seeds from the top-level `seeds`",
            );
        } else if full == "label" && place != Place::Case {
            diags.error(key_node.pos, &key_path, "`label` belongs to a case of a `cases` axis");
        } else {
            let candidates = schema::KEYS.iter().map(|d| d.name).chain(schema::groups());
            let mut message = format!("unknown key `{full}`{}", suggestion(&full, candidates));
            if place == Place::When {
                message.push_str("; `when` tests keys of the key table");
            }
            diags.error(key_node.pos, &key_path, message);
        }
    }
}

/// A settings mapping (base, a case, an override's `set`) into settings.
pub(crate) fn settings(node: &Node, path: &str, place: Place, diags: &mut Diags) -> Vec<Setting> {
    let mut out = Vec::new();
    for leaf in leaves(node, path, place, diags) {
        match value(leaf.key.def(), leaf.value, true) {
            Ok(v) => {
                out.push(Setting { key: leaf.key, value: v, pos: leaf.value.pos, path: leaf.path })
            }
            Err(message) => diags.error(leaf.value.pos, &leaf.path, message),
        }
    }
    out
}

/// A top-level key whose value is one of `names` (`profile`, `train_on`): the matching one of
/// `all`, or an error listing the names.
fn top_level_enum<T: Copy>(
    node: &Node,
    key: &str,
    names: &[&str],
    all: &[T],
    diags: &mut Diags,
) -> Option<T> {
    let name = string(node, key, &format!("`{key}`"), diags)?;
    match names.iter().position(|n| *n == name) {
        Some(i) => Some(all[i]),
        None => {
            diags.error(node.pos, key, one_of(key, name, names));
            None
        }
    }
}

fn domain_names() -> Vec<&'static str> {
    SyntheticDomain::NAMES.iter().chain(RealDataset::NAMES).copied().collect()
}

fn domain(node: &Node, path: &str, diags: &mut Diags) -> Option<Domain> {
    match &node.kind {
        Kind::Str(name) => {
            if let Some(i) = SyntheticDomain::NAMES.iter().position(|n| n == name) {
                Some(Domain::Synthetic(SyntheticDomain::ALL[i]))
            } else if let Some(i) = RealDataset::NAMES.iter().position(|n| n == name) {
                Some(Domain::Real { dataset: RealDataset::ALL[i], path: None })
            } else {
                diags.error(node.pos, path, one_of("domain", name, &domain_names()));
                None
            }
        }
        Kind::Map(_) => {
            let items = entries(node, path, diags)?;
            let mut dataset = None;
            let mut data_path = None;
            let mut ok = true;
            for (key, key_node, value) in items {
                let sub = join(path, key);
                match key {
                    "dataset" => {
                        let name = string(value, &sub, "`dataset`", diags)?;
                        match RealDataset::NAMES.iter().position(|n| *n == name) {
                            Some(i) => dataset = Some(RealDataset::ALL[i]),
                            None if SyntheticDomain::NAMES.contains(&name) => {
                                diags.error(
                                    value.pos,
                                    &sub,
                                    format!("`{name}` is synthetic: write it as a plain name, it has no path"),
                                );
                                ok = false;
                            }
                            None => {
                                diags.error(
                                    value.pos,
                                    &sub,
                                    one_of("dataset", name, RealDataset::NAMES),
                                );
                                ok = false;
                            }
                        }
                    }
                    "path" => match string(value, &sub, "`path`", diags) {
                        Some(p) => data_path = Some(p.to_owned()),
                        None => ok = false,
                    },
                    other => {
                        diags.error(
                            key_node.pos,
                            &sub,
                            format!(
                                "unknown key `{other}`{}; a real dataset has `dataset` and `path`",
                                suggestion(other, ["dataset", "path"])
                            ),
                        );
                        ok = false;
                    }
                }
            }
            match dataset {
                Some(dataset) if ok => Some(Domain::Real { dataset, path: data_path }),
                Some(_) => None,
                None => {
                    if ok {
                        diags.error(node.pos, path, "a real dataset needs `dataset` (semantickitti, nuscenes or semanticposs)");
                    }
                    None
                }
            }
        }
        _ => {
            diags.error(
                node.pos,
                path,
                format!(
                    "a domain is a name ({}) or {{dataset: NAME, path: DIR}}, found {}",
                    domain_names().join(", "),
                    node.describe()
                ),
            );
            None
        }
    }
}

fn targets(node: &Node, source: Option<(&Domain, Pos)>, diags: &mut Diags) -> Option<Vec<Domain>> {
    let items = list(node, "targets", "`targets`", diags)?;
    if items.is_empty() {
        diags.error(
            node.pos,
            "targets",
            "`targets` is empty: name at least one domain to evaluate on",
        );
        return None;
    }
    let mut out: Vec<Domain> = Vec::with_capacity(items.len());
    let mut first_at: Vec<Pos> = Vec::new();
    let mut ok = true;
    for (i, item) in items.iter().enumerate() {
        let path = index("targets", i);
        let Some(target) = domain(item, &path, diags) else {
            ok = false;
            continue;
        };
        if let Some(j) = out.iter().position(|t| t.name() == target.name()) {
            diags.error(
                item.pos,
                &path,
                format!("`{}` is listed twice (first at {})", target.name(), first_at[j]),
            );
            ok = false;
            continue;
        }
        // The synthetic benchmark and the real one are separate: a model trained on a synthetic
        // domain is scored on synthetic domains, one trained on real scans on real datasets.
        if let Some((source, source_pos)) = source {
            let synthetic = |d: &Domain| matches!(d, Domain::Synthetic(_));
            if synthetic(source) != synthetic(&target) {
                let (what, kind) = if synthetic(&target) {
                    ("synthetic domain", "real")
                } else {
                    ("real dataset", "synthetic")
                };
                diags.error(
                    item.pos,
                    &path,
                    format!(
                        "target `{}` is a {what}, which the {kind} source `{}` (at {source_pos}) cannot reach: \
                         use {kind} targets or change the source",
                        target.name(),
                        source.name()
                    ),
                );
                ok = false;
                continue;
            }
        }
        first_at.push(item.pos);
        out.push(target);
    }
    ok.then_some(out)
}

fn seeds(node: &Node, diags: &mut Diags) -> Option<Seeds> {
    match &node.kind {
        Kind::Int(n) if *n >= 1 => Some(Seeds::Count(n.unsigned_abs())),
        Kind::Int(n) => {
            diags.error(node.pos, "seeds", format!("a seed count must be >= 1, found {n}"));
            None
        }
        Kind::Seq(items) => {
            if items.is_empty() {
                diags.error(node.pos, "seeds", "`seeds` is empty: give a list of seeds or a count");
                return None;
            }
            let mut out: Vec<u64> = Vec::with_capacity(items.len());
            let mut first_at: HashMap<u64, Pos> = HashMap::new();
            let mut ok = true;
            for (i, item) in items.iter().enumerate() {
                let path = index("seeds", i);
                match item.kind {
                    Kind::Int(s) if s >= 0 => {
                        let s = s.unsigned_abs();
                        if let Some(first) = first_at.get(&s) {
                            diags.error(
                                item.pos,
                                &path,
                                format!("seed {s} is listed twice (first at {first})"),
                            );
                            ok = false;
                        } else {
                            first_at.insert(s, item.pos);
                            out.push(s);
                        }
                    }
                    _ => {
                        diags.error(
                            item.pos,
                            &path,
                            format!("a seed is an integer >= 0, found {}", item.describe()),
                        );
                        ok = false;
                    }
                }
            }
            ok.then_some(Seeds::List(out))
        }
        _ => {
            diags.error(
                node.pos,
                "seeds",
                format!("`seeds` is a list of integers or a count, found {}", node.describe()),
            );
            None
        }
    }
}

fn report(node: &Node, diags: &mut Diags) -> Option<ReportSpec> {
    let items = entries(node, "report", diags)?;
    let mut layout = None;
    let mut columns = None;
    let mut checkpoint = protocol::CheckpointKind::Best;
    let mut ok = true;
    for (key, key_node, value) in items {
        let path = join("report", key);
        match key {
            "checkpoint" => {
                let Some(name) = string(value, &path, "`checkpoint`", diags) else {
                    ok = false;
                    continue;
                };
                let kinds = protocol::CheckpointKind::ALL;
                match kinds.iter().find(|k| k.name() == name) {
                    Some(k) => checkpoint = *k,
                    None => {
                        let names = kinds.map(|k| k.name());
                        diags.error(value.pos, &path, one_of("checkpoint", name, &names));
                        ok = false;
                    }
                }
            }
            "layout" => {
                let Some(name) = string(value, &path, "`layout`", diags) else {
                    ok = false;
                    continue;
                };
                match Layout::NAMES.iter().position(|n| *n == name) {
                    Some(i) => layout = Some(Layout::ALL[i]),
                    None => {
                        diags.error(value.pos, &path, one_of("layout", name, Layout::NAMES));
                        ok = false;
                    }
                }
            }
            "columns" => {
                let Some(items) = list(value, &path, "`columns`", diags) else {
                    ok = false;
                    continue;
                };
                let mut cols = Vec::with_capacity(items.len());
                for (i, item) in items.iter().enumerate() {
                    let col_path = index(&path, i);
                    let Some(name) = string(item, &col_path, "a column", diags) else {
                        ok = false;
                        continue;
                    };
                    let column = if name == "label" {
                        Column::Label
                    } else if let Some(key) = Key::from_name(name) {
                        Column::Key(key)
                    } else {
                        let candidates =
                            std::iter::once("label").chain(schema::KEYS.iter().map(|d| d.name));
                        diags.error(
                            item.pos,
                            &col_path,
                            format!(
                                "unknown column `{name}`{}; a column is `label` or a key",
                                suggestion(name, candidates)
                            ),
                        );
                        ok = false;
                        continue;
                    };
                    if cols.contains(&column) {
                        diags.error(
                            item.pos,
                            &col_path,
                            format!("column `{name}` is listed twice"),
                        );
                        ok = false;
                        continue;
                    }
                    cols.push(column);
                }
                columns = Some(cols);
            }
            other => {
                diags.error(
                    key_node.pos,
                    &path,
                    format!(
                        "unknown key `{other}`{}; `report` has `layout`, `columns` and \
                         `checkpoint`",
                        suggestion(other, ["layout", "columns", "checkpoint"])
                    ),
                );
                ok = false;
            }
        }
    }
    let Some(layout) = layout else {
        if ok {
            diags.error(
                node.pos,
                "report",
                format!("`report` needs a `layout` ({})", Layout::NAMES.join(", ")),
            );
        }
        return None;
    };
    ok.then(|| ReportSpec {
        layout,
        columns: columns.unwrap_or_else(|| layout.default_columns()),
        checkpoint,
    })
}

/// The lists of a `product` or `zip` axis, key by key.
fn value_lists(
    node: &Node,
    path: &str,
    place: Place,
    diags: &mut Diags,
) -> Vec<(Key, Vec<Setting>, Pos)> {
    let mut out = Vec::new();
    for leaf in leaves(node, path, place, diags) {
        let Some(items) =
            list(leaf.value, &leaf.path, &format!("`{}` in an axis", leaf.key.name()), diags)
        else {
            continue;
        };
        if items.is_empty() {
            diags.error(
                leaf.value.pos,
                &leaf.path,
                format!("empty axis: `{}` has no values", leaf.key.name()),
            );
            continue;
        }
        let mut values = Vec::with_capacity(items.len());
        for (i, item) in items.iter().enumerate() {
            match value(leaf.key.def(), item, true) {
                Ok(v) => values.push(Setting {
                    key: leaf.key,
                    value: v,
                    pos: item.pos,
                    path: index(&leaf.path, i),
                }),
                Err(message) => diags.error(item.pos, &index(&leaf.path, i), message),
            }
        }
        if values.len() == items.len() {
            out.push((leaf.key, values, leaf.value.pos));
        }
    }
    out
}

fn axis(node: &Node, path: &str, diags: &mut Diags) -> Option<Axis> {
    let items = entries(node, path, diags)?;
    let [(kind, key_node, body)] = items[..] else {
        let found: Vec<&str> = items.iter().map(|(k, _, _)| *k).collect();
        diags.error(
            node.pos,
            path,
            format!(
                "an axis has exactly one of `cases`, `product` or `zip`, found {}",
                if found.is_empty() { "none".to_owned() } else { found.join(", ") }
            ),
        );
        return None;
    };
    let path = join(path, kind);
    let errors_before = diags.list.len();
    let axis = match kind {
        "cases" => {
            let cases = list(body, &path, "`cases`", diags)?;
            if cases.is_empty() {
                diags.error(body.pos, &path, "empty axis: `cases` has no cases");
                return None;
            }
            let mut out = Vec::with_capacity(cases.len());
            for (i, case) in cases.iter().enumerate() {
                let case_path = index(&path, i);
                let mut label: Option<(String, Pos)> = None;
                if let Kind::Map(pairs) = &case.kind {
                    for (k, v) in
                        pairs.iter().filter(|(k, _)| k.kind == Kind::Str("label".to_owned()))
                    {
                        let label_path = join(&case_path, "label");
                        if let Some((_, first)) = &label {
                            diags.error(
                                k.pos,
                                &label_path,
                                format!("duplicate key `label` (first at {first})"),
                            );
                        } else if let Some(text) = string(v, &label_path, "`label`", diags) {
                            label = Some((text.to_owned(), k.pos));
                        }
                    }
                }
                let label = label.map(|(text, _)| text);
                let without_label = strip_label(case);
                let settings = settings(&without_label, &case_path, Place::Case, diags);
                out.push(Case { pos: case.pos, label, settings });
            }
            Axis::Cases(out)
        }
        "product" | "zip" => {
            let place = if kind == "zip" { Place::Zip } else { Place::Product };
            let lists = value_lists(body, &path, place, diags);
            if lists.is_empty() && diags.list.len() == errors_before {
                diags.error(body.pos, &path, format!("empty axis: `{kind}` names no keys"));
                return None;
            }
            if kind == "zip" {
                if let Some((first_key, first, _)) = lists.first() {
                    for (key, values, pos) in &lists[1..] {
                        if values.len() != first.len() {
                            diags.error(
                                *pos,
                                &join(&path, key.name()),
                                format!(
                                    "zip lists have unequal lengths: `{}` has {} values, `{}` has {}",
                                    first_key.name(),
                                    first.len(),
                                    key.name(),
                                    values.len()
                                ),
                            );
                        }
                    }
                }
                Axis::Zip(lists.into_iter().map(|(k, v, _)| (k, v)).collect())
            } else {
                Axis::Product(lists.into_iter().map(|(k, v, _)| (k, v)).collect())
            }
        }
        other => {
            diags.error(
                key_node.pos,
                &path,
                format!(
                    "unknown axis kind `{other}`{}; an axis is `cases`, `product` or `zip`",
                    suggestion(other, ["cases", "product", "zip"])
                ),
            );
            return None;
        }
    };
    (diags.list.len() == errors_before).then_some(axis)
}

/// The case mapping without its `label` entries (they are read separately).
fn strip_label(case: &Node) -> Node {
    match &case.kind {
        Kind::Map(pairs) => Node {
            pos: case.pos,
            kind: Kind::Map(
                pairs
                    .iter()
                    .filter(|(k, _)| k.kind != Kind::Str("label".to_owned()))
                    .cloned()
                    .collect(),
            ),
        },
        _ => case.clone(),
    }
}

fn condition(key: Key, node: &Node, path: &str, diags: &mut Diags) -> Vec<Cond> {
    let def = key.def();
    let numeric = matches!(def.ty, KeyType::Float(..) | KeyType::UInt(..));
    let one = |node: &Node, path: &str, diags: &mut Diags| match value(def, node, false) {
        Ok(v) => Some(v),
        Err(message) => {
            diags.error(node.pos, path, message);
            None
        }
    };
    let many = |node: &Node, path: &str, diags: &mut Diags| -> Option<Vec<Value>> {
        let items = list(node, path, "`in`", diags)?;
        if items.is_empty() {
            diags.error(node.pos, path, "`in` needs at least one value");
            return None;
        }
        let values: Vec<Value> = items
            .iter()
            .enumerate()
            .filter_map(|(i, it)| one(it, &index(path, i), diags))
            .collect();
        (values.len() == items.len()).then_some(values)
    };
    match &node.kind {
        Kind::Seq(_) => many(node, path, diags)
            .map(|values| vec![Cond { key, op: Op::In, values }])
            .unwrap_or_default(),
        Kind::Map(_) => {
            let Some(items) = entries(node, path, diags) else { return Vec::new() };
            if items.is_empty() {
                diags.error(
                    node.pos,
                    path,
                    format!("empty condition; use an operator ({})", Op::NAMES.join(", ")),
                );
            }
            let mut out = Vec::new();
            for (name, key_node, operand) in items {
                let op_path = join(path, name);
                let Some(op) = Op::NAMES.iter().position(|n| *n == name).map(|i| Op::ALL[i]) else {
                    diags.error(key_node.pos, &op_path, one_of("operator", name, Op::NAMES));
                    continue;
                };
                if op.orders() && !numeric {
                    diags.error(
                        key_node.pos,
                        &op_path,
                        format!(
                            "`{name}` compares numbers, but `{}` takes {}; use eq, ne or in",
                            key.name(),
                            def.type_text()
                        ),
                    );
                    continue;
                }
                let values = if op == Op::In {
                    many(operand, &op_path, diags)
                } else {
                    one(operand, &op_path, diags).map(|v| vec![v])
                };
                if let Some(values) = values {
                    out.push(Cond { key, op, values });
                }
            }
            out
        }
        _ => one(node, path, diags)
            .map(|v| vec![Cond { key, op: Op::Eq, values: vec![v] }])
            .unwrap_or_default(),
    }
}

fn override_(node: &Node, i: usize, diags: &mut Diags) -> Option<Override> {
    let path = index("overrides", i);
    let items = entries(node, &path, diags)?;
    let errors_before = diags.list.len();
    let mut when = None;
    let mut set = None;
    for (key, key_node, value) in items {
        let sub = join(&path, key);
        match key {
            "when" => {
                let leaves = leaves(value, &sub, Place::When, diags);
                if leaves.is_empty() && matches!(&value.kind, Kind::Map(p) if p.is_empty()) {
                    diags.error(
                        value.pos,
                        &sub,
                        "`when` is empty; put unconditional values in `base`",
                    );
                }
                let conds: Vec<Cond> =
                    leaves.iter().flat_map(|l| condition(l.key, l.value, &l.path, diags)).collect();
                when = Some(conds);
            }
            "set" => {
                let s = settings(value, &sub, Place::Set, diags);
                if s.is_empty() && matches!(&value.kind, Kind::Map(p) if p.is_empty()) {
                    diags.error(
                        value.pos,
                        &sub,
                        "`set` is empty: an override sets at least one key",
                    );
                }
                set = Some(s);
            }
            other => diags.error(
                key_node.pos,
                &sub,
                format!(
                    "unknown key `{other}`{}; an override has `when` and `set`",
                    suggestion(other, ["when", "set"])
                ),
            ),
        }
    }
    for (name, part) in [("when", when.is_none()), ("set", set.is_none())] {
        if part && diags.list.len() == errors_before {
            diags.error(node.pos, &path, format!("an override needs `{name}`"));
        }
    }
    if diags.list.len() != errors_before {
        return None;
    }
    Some(Override { pos: node.pos, when: when.unwrap_or_default(), set: set.unwrap_or_default() })
}

/// Checks that no key belongs to two axes: precedence between axes would be order-dependent.
fn check_axis_keys(axes: &[(Axis, Pos)], diags: &mut Diags) {
    let mut owner: HashMap<Key, (usize, Pos)> = HashMap::new();
    for (i, (axis, _)) in axes.iter().enumerate() {
        let mut mine: HashMap<Key, Pos> = HashMap::new();
        axis.for_each_setting(|s| {
            mine.entry(s.key).or_insert(s.pos);
        });
        let mut keys: Vec<(Key, Pos)> = mine.into_iter().collect();
        keys.sort_by_key(|&(_, pos)| pos);
        for (key, pos) in keys {
            match owner.get(&key) {
                Some(&(j, first)) => diags.error(
                    pos,
                    &index("axes", i),
                    format!(
                        "`{}` is already set by axis {j} (at {first}); a key belongs to one axis",
                        key.name()
                    ),
                ),
                None => {
                    owner.insert(key, (i, pos));
                }
            }
        }
    }
}

/// Parses the structure of a sweep file. `None` when any error was recorded.
pub(crate) fn sweep(root: &Node, diags: &mut Diags) -> Option<SweepParts> {
    let items = entries(root, "", diags)?;
    let find =
        |name: &str| items.iter().find(|(k, _, _)| *k == name).map(|&(_, key, value)| (key, value));
    for &(key, key_node, _) in &items {
        if !TOP_KEYS.contains(&key) {
            diags.error(
                key_node.pos,
                key,
                format!(
                    "unknown key `{key}`{}; a sweep file has {}",
                    suggestion(key, TOP_KEYS),
                    TOP_KEYS.join(", ")
                ),
            );
        }
    }
    let required = |name: &str, diags: &mut Diags| {
        let found = find(name);
        if found.is_none() {
            diags.error(Pos::new(1, 1), name, format!("missing `{name}`"));
        }
        found.map(|(_, value)| value)
    };

    let name = required("name", diags).and_then(|node| {
        let name = string(node, "name", "`name`", diags)?;
        let valid = !name.is_empty()
            && !name.starts_with('.')
            && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !valid {
            diags.error(node.pos, "name", format!("`{name}` is not a valid sweep name: use letters, digits, `-`, `_` and `.` (it names the folder runs/<name>)"));
            return None;
        }
        Some(name.to_owned())
    });
    let profile = match find("profile") {
        Some((_, node)) => top_level_enum(node, "profile", Profile::NAMES, Profile::ALL, diags),
        None => Some(Profile::Small),
    };
    let source_node = required("source", diags);
    let source = source_node.and_then(|node| domain(node, "source", diags));
    let source_at = source.as_ref().zip(source_node.map(|n| n.pos));
    let targets = required("targets", diags).and_then(|node| targets(node, source_at, diags));
    let base = find("base")
        .map(|(_, node)| settings(node, "base", Place::Base, diags))
        .unwrap_or_default();

    let mut axes = Vec::new();
    if let Some((_, node)) = find("axes")
        && let Some(items) = list(node, "axes", "`axes`", diags)
    {
        if items.is_empty() {
            diags.error(
                node.pos,
                "axes",
                "`axes` is empty: leave it out for a single point, or add an axis",
            );
        }
        for (i, item) in items.iter().enumerate() {
            if let Some(axis) = axis(item, &index("axes", i), diags) {
                axes.push((axis, item.pos));
            }
        }
    }
    check_axis_keys(&axes, diags);

    let mut overrides = Vec::new();
    if let Some((_, node)) = find("overrides")
        && let Some(items) = list(node, "overrides", "`overrides`", diags)
    {
        for (i, item) in items.iter().enumerate() {
            if let Some(o) = override_(item, i, diags) {
                overrides.push(o);
            }
        }
    }
    let seeds = match find("seeds") {
        Some((_, node)) => seeds(node, diags),
        None => Some(Seeds::List(vec![0])),
    };
    let report = match find("report") {
        Some((_, node)) => report(node, diags),
        None => Some(ReportSpec {
            layout: Layout::Table2,
            columns: Layout::Table2.default_columns(),
            checkpoint: protocol::CheckpointKind::Best,
        }),
    };

    let train_on = match find("train_on") {
        Some((_, node)) => top_level_enum(node, "train_on", &TrainOn::NAMES, &TrainOn::ALL, diags),
        None => Some(TrainOn::Any),
    };

    if diags.has_errors() {
        return None;
    }
    Some(SweepParts {
        name: name?,
        profile: profile?,
        source: source?,
        targets: targets?,
        base,
        axes: axes.into_iter().map(|(a, _)| a).collect(),
        overrides,
        seeds: seeds?,
        report: report?,
        train_on: train_on?,
        name_pos: find("name").map_or(Pos::new(1, 1), |(k, _)| k.pos),
        axes_pos: find("axes").or(find("name")).map_or(Pos::new(1, 1), |(k, _)| k.pos),
    })
}
