//! Expansion: decoding a run index into its axis points and seed, layering the values by
//! precedence, the checks of resolved combinations, and the lazy iterators over runs. The
//! validation pass ([`check`]) resolves every grid point once, so a [`Sweep`] that exists is
//! known to expand without error.

use std::collections::HashMap;
use std::collections::hash_map::Entry;

use protocol::run::{Method, RunSpec};
use uuid::Uuid;

use super::diag::{Diagnostic, Diags, Pos};
use super::id::{canonical_prefix, id_of_text, write_canonical_tail};
use super::schema::{self, KEY_COUNT, Key, Value, Values, method_of};
use super::{Axis, Cond, Duplicate, MAX_RUNS, Op, Setting, Sweep, SweepParts};

/// Notes about duplicate runs printed one by one; the rest are summed up in one more note.
const DUPLICATE_NOTES: usize = 20;

/// One run of a sweep, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Position in the grid: the mixed-radix number of its axis points and seed.
    pub index: u64,
    /// UUID v5 of the canonical resolved config (see [`super::id`]).
    pub id: Uuid,
    /// The labels of its cases, joined by ", "; empty when no case has one.
    pub label: String,
    /// Everything a trainer needs.
    pub spec: RunSpec,
}

/// For each key, the setting that gives its value, if any.
type Layer<'a> = [Option<&'a Setting>; KEY_COUNT];

/// A grid point's values and, for each, the setting it came from (`None`: a default).
pub(crate) struct Resolved<'a> {
    pub(crate) values: Values,
    pub(crate) origin: Layer<'a>,
    pub(crate) seed: u64,
}

impl Cond {
    fn holds(&self, value: Value) -> bool {
        use std::cmp::Ordering::{Equal, Greater, Less};
        let order = || match (value, self.values[0]) {
            (Value::Float(a), Value::Float(b)) => a.partial_cmp(&b),
            (Value::UInt(a), Value::UInt(b)) => Some(a.cmp(&b)),
            _ => None,
        };
        match self.op {
            Op::Eq => value == self.values[0],
            Op::Ne => value != self.values[0],
            Op::In => self.values.contains(&value),
            Op::Lt => order() == Some(Less),
            Op::Le => matches!(order(), Some(Less | Equal)),
            Op::Gt => order() == Some(Greater),
            Op::Ge => matches!(order(), Some(Greater | Equal)),
        }
    }
}

fn set_all<'a>(layer: &mut Layer<'a>, settings: impl IntoIterator<Item = &'a Setting>) {
    for setting in settings {
        layer[setting.key as usize] = Some(setting);
    }
}

/// Values of the explicit layer over the defaults of its method.
fn over_defaults(sweep: &Sweep, explicit: &Layer<'_>) -> Values {
    let method = match explicit[Key::Method as usize].map(|s| s.value) {
        Some(Value::Enum(m)) => usize::from(m),
        _ => 0,
    };
    let mut values = sweep.defaults[method];
    for (slot, setting) in values.iter_mut().zip(explicit.iter()) {
        if let Some(setting) = setting {
            *slot = setting.value;
        }
    }
    values
}

impl Sweep {
    pub(crate) fn new(parts: SweepParts) -> Result<Sweep, Diagnostic> {
        let seeds = parts.seeds.len();
        let mut strides = vec![0; parts.axes.len()];
        let mut stride = seeds;
        let mut too_many = stride > MAX_RUNS;
        for (slot, axis) in strides.iter_mut().zip(&parts.axes).rev() {
            *slot = stride;
            stride = stride.saturating_mul(axis.len());
            too_many |= stride > MAX_RUNS;
        }
        if too_many {
            let lens: Vec<String> =
                parts.axes.iter().map(|a| a.len().to_string()).chain([seeds.to_string()]).collect();
            return Err(Diagnostic::error(
                parts.axes_pos,
                "axes",
                format!(
                    "the sweep expands to {} runs (axes × seeds), more than the limit of {MAX_RUNS}",
                    lens.join(" × ")
                ),
            ));
        }
        let defaults = Method::ALL.iter().map(|&m| schema::defaults(parts.profile, m)).collect();
        let prefix = canonical_prefix(parts.profile, &parts.source, &parts.targets);
        Ok(Sweep {
            grid_len: stride,
            strides,
            defaults,
            prefix,
            duplicates: Vec::new(),
            notes: Vec::new(),
            parts,
        })
    }

    /// Resolves grid point `index` (< `grid_len`): fills `label` and marks the overrides that
    /// matched in `matched` (when given).
    pub(crate) fn resolve(
        &self,
        index: u64,
        label: &mut String,
        mut matched: Option<&mut [bool]>,
    ) -> Resolved<'_> {
        let parts = &self.parts;
        let seed = parts.seeds.get(index % parts.seeds.len());
        let mut base: Layer<'_> = [None; KEY_COUNT];
        set_all(&mut base, &parts.base);
        let mut axes: Layer<'_> = [None; KEY_COUNT];
        label.clear();
        for (axis, &stride) in parts.axes.iter().zip(&self.strides) {
            let digit = (index / stride) % axis.len();
            // Digits fit in usize: each is below an axis length, which is a Vec length.
            let d = usize::try_from(digit).unwrap_or(0);
            match axis {
                Axis::Cases(cases) => {
                    let case = &cases[d];
                    set_all(&mut axes, &case.settings);
                    if let Some(text) = &case.label {
                        if !label.is_empty() {
                            label.push_str(", ");
                        }
                        label.push_str(text);
                    }
                }
                Axis::Product(lists) => {
                    let mut rest = d;
                    for (_, values) in lists.iter().rev() {
                        set_all(&mut axes, [&values[rest % values.len()]]);
                        rest /= values.len();
                    }
                }
                Axis::Zip(lists) => set_all(&mut axes, lists.iter().map(|(_, values)| &values[d])),
            }
        }

        // `when` sees defaults, base and axis values, never what overrides set.
        let mut seen = base;
        for (slot, setting) in seen.iter_mut().zip(axes.iter()) {
            if setting.is_some() {
                *slot = *setting;
            }
        }
        let before = over_defaults(self, &seen);
        let mut explicit = base;
        for (i, o) in parts.overrides.iter().enumerate() {
            if o.when.iter().all(|c| c.holds(before[c.key as usize])) {
                set_all(&mut explicit, &o.set);
                if let Some(m) = matched.as_deref_mut() {
                    m[i] = true;
                }
            }
        }
        for (slot, setting) in explicit.iter_mut().zip(axes.iter()) {
            if setting.is_some() {
                *slot = *setting;
            }
        }
        Resolved { values: over_defaults(self, &explicit), origin: explicit, seed }
    }

    /// Where the innermost axis's point of grid point `index` is written: the case, or the
    /// value of a product's last key or a zip's first key. Seeds are distinct, so two grid
    /// points that differ only in the seed are never duplicates; the innermost axis is where
    /// neighbours in the grid differ.
    fn innermost_point_pos(&self, index: u64) -> Option<Pos> {
        let (axis, &stride) = self.parts.axes.iter().zip(&self.strides).next_back()?;
        let d = usize::try_from((index / stride) % axis.len()).ok()?;
        match axis {
            Axis::Cases(cases) => cases.get(d).map(|c| c.pos),
            Axis::Product(lists) => {
                lists.last().and_then(|(_, v)| v.get(d % v.len())).map(|s| s.pos)
            }
            Axis::Zip(lists) => lists.first().and_then(|(_, v)| v.get(d)).map(|s| s.pos),
        }
    }

    pub(crate) fn resolve_run(&self, index: u64, text: &mut String) -> Run {
        let mut label = String::new();
        let resolved = self.resolve(index, &mut label, None);
        let id = self.id_of(&resolved, text);
        let parts = &self.parts;
        let spec = schema::to_run_spec(
            &resolved.values,
            parts.profile,
            &parts.source,
            &parts.targets,
            resolved.seed,
        );
        Run { index, id, label, spec }
    }

    /// The run id, through a reused text buffer.
    fn id_of(&self, resolved: &Resolved<'_>, text: &mut String) -> Uuid {
        text.clear();
        text.push_str(&self.prefix);
        write_canonical_tail(&resolved.values, resolved.seed, text);
        id_of_text(text)
    }
}

/// A problem of a resolved combination: where, under which key path, and what.
struct Problem {
    pos: Pos,
    path: String,
    message: String,
}

const DUNE: [Method; 2] = [Method::Dune, Method::DuneReleased];

/// The combination rules. Each problem points at the value that breaks the rule when the file
/// sets it, else at the value it conflicts with.
fn problems(r: &Resolved<'_>, fallback: Pos, out: &mut Vec<Problem>) {
    let at = |primary: Key, other: Key| {
        r.origin[primary as usize]
            .or(r.origin[other as usize])
            .map_or((fallback, String::new()), |s| (s.pos, s.path.clone()))
    };
    let mut push =
        |(pos, path): (Pos, String), message: String| out.push(Problem { pos, path, message });
    let values = &r.values;
    let show = |key: Key| key.def().show(values[key as usize]);
    let flag = |key: Key| values[key as usize] == Value::Bool(true);
    let method = method_of(values);
    let dune = DUNE.contains(&method);
    let branch = show(Key::Branch);

    if branch != "none" && !dune {
        push(
            at(Key::Branch, Key::Method),
            format!(
                "branch `{branch}` needs method dune or dune-released, not `{}`",
                method.name()
            ),
        );
    }
    if branch == "none" && dune {
        push(
            at(Key::Branch, Key::Method),
            format!("method `{}` needs a branch, strong or weak; none is set", method.name()),
        );
    }
    if flag(Key::Npn) && matches!(method, Method::Tcl | Method::Disc) {
        push(
            at(Key::Npn, Key::Method),
            format!(
                "npn: true works with dglss, npn, dune and dune-released, not with `{}`",
                method.name()
            ),
        );
    }
    if !flag(Key::Npn) && method == Method::Npn {
        push(
            at(Key::Npn, Key::Method),
            "method `npn` is the NPN loss; npn: false contradicts it".to_owned(),
        );
    }
    if !flag(Key::Polarmix) && dune {
        push(
            at(Key::Polarmix, Key::Method),
            format!(
                "method `{}` needs polarmix: true (its strong view is a PolarMix scan)",
                method.name()
            ),
        );
    }
    let variant = show(Key::PolarmixVariant);
    if variant != "paper" && !flag(Key::Polarmix) {
        push(
            at(Key::PolarmixVariant, Key::Polarmix),
            format!("polarmix_variant: {variant} needs polarmix: true"),
        );
    }
    if flag(Key::NoiseIgnored) && values[Key::NoiseRatio as usize] == Value::Float(0.0) {
        push(
            at(Key::NoiseIgnored, Key::NoiseRatio),
            "noise.ignored: true needs noise.ratio > 0 (there is no noise to apply)".to_owned(),
        );
    }
}

fn quoted(label: &str) -> String {
    if label.is_empty() { String::new() } else { format!(" (\"{label}\")") }
}

/// A hash of everything that makes a run's identity apart from the sweep-wide prefix: equal
/// configs hash equal (floats are never -0.0 or NaN), unequal ones almost never do.
fn config_hash(resolved: &Resolved<'_>) -> u64 {
    use std::hash::{DefaultHasher, Hasher};
    let mut hasher = DefaultHasher::new();
    for value in &resolved.values {
        match *value {
            Value::Bool(b) => hasher.write_u64(u64::from(b)),
            Value::UInt(n) => hasher.write_u64(n),
            Value::Float(x) => hasher.write_u64(x.to_bits()),
            Value::Enum(i) => hasher.write_u64(u64::from(i)),
        }
    }
    hasher.write_u64(resolved.seed);
    hasher.finish()
}

/// Identical problems of many runs, reported once.
struct Group {
    first: u64,
    label: String,
    count: u64,
}

/// The validation pass: resolves every grid point, checks its combination, finds duplicate
/// runs and overrides that match nothing. Errors fail the parse; notes stay with the sweep.
pub(crate) fn check(parts: SweepParts, mut diags: Diags) -> Result<Sweep, Vec<Diagnostic>> {
    let mut sweep = match Sweep::new(parts) {
        Ok(sweep) => sweep,
        Err(error) => {
            diags.list.push(error);
            return Err(diags.into_sorted());
        }
    };
    let fallback = sweep.parts.name_pos;
    let mut matched = vec![false; sweep.parts.overrides.len()];
    let mut groups: HashMap<(Pos, String, String), Group> = HashMap::new();
    let mut order: Vec<(Pos, String, String)> = Vec::new();
    // Duplicates are found by a fast hash of the resolved values, confirmed by comparing them:
    // the same runs as comparing ids, without a SHA-1 per grid point.
    let mut first_by_hash: HashMap<u64, u64> =
        HashMap::with_capacity(usize::try_from(sweep.grid_len).unwrap_or(0));
    let mut collided: HashMap<u64, Vec<u64>> = HashMap::new();
    let mut scratch = String::new();
    let mut duplicates = Vec::new();
    let mut duplicate_notes = Vec::new();
    let mut label = String::new();
    let mut found = Vec::new();
    for index in 0..sweep.grid_len {
        let resolved = sweep.resolve(index, &mut label, Some(&mut matched));
        problems(&resolved, fallback, &mut found);
        for Problem { pos, path, message } in found.drain(..) {
            let key = (pos, path, message);
            match groups.entry(key) {
                Entry::Occupied(mut group) => group.get_mut().count += 1,
                Entry::Vacant(slot) => {
                    order.push(slot.key().clone());
                    slot.insert(Group { first: index, label: label.clone(), count: 1 });
                }
            }
        }
        let hash = config_hash(&resolved);
        let Some(&candidate) = first_by_hash.get(&hash) else {
            first_by_hash.insert(hash, index);
            continue;
        };
        let mut same = |other: u64| {
            let earlier = sweep.resolve(other, &mut scratch, None);
            earlier.values == resolved.values && earlier.seed == resolved.seed
        };
        let others = collided.get(&hash).map_or(&[][..], Vec::as_slice);
        match std::iter::once(candidate).chain(others.iter().copied()).find(|&c| same(c)) {
            Some(first) => {
                duplicates.push(Duplicate { index, first });
                if duplicate_notes.len() < DUPLICATE_NOTES {
                    let pos = sweep.innermost_point_pos(index).unwrap_or(fallback);
                    duplicate_notes.push((pos, index, first, label.clone()));
                }
            }
            // Equal hashes of different configs: keep both.
            None => collided.entry(hash).or_default().push(index),
        }
    }
    for key in order {
        let Some(group) = groups.remove(&key) else { continue };
        let (pos, path, message) = key;
        let others = match group.count - 1 {
            0 => String::new(),
            1 => " and 1 other run".to_owned(),
            n => format!(" and {n} other runs"),
        };
        diags.error(
            pos,
            &path,
            format!("run {}{}{others}: {message}", group.first, quoted(&group.label)),
        );
    }
    for (pos, index, first, label) in duplicate_notes {
        let first_label = sweep.point(first).map(|r| r.label).unwrap_or_default();
        diags.note(
            pos,
            "",
            format!(
                "run {index}{} is the same run as run {first}{}; it is left out",
                quoted(&label),
                quoted(&first_label)
            ),
        );
    }
    if duplicates.len() > DUPLICATE_NOTES {
        diags.note(
            fallback,
            "",
            format!(
                "{} more runs repeat earlier ones and are left out",
                duplicates.len() - DUPLICATE_NOTES
            ),
        );
    }
    for (i, o) in sweep.parts.overrides.iter().enumerate() {
        if !matched[i] {
            diags.note(o.pos, &format!("overrides[{i}]"), "this override matches no run");
        }
    }
    if diags.has_errors() {
        return Err(diags.into_sorted());
    }
    sweep.duplicates = duplicates;
    sweep.notes = diags.into_sorted();
    Ok(sweep)
}

/// Every grid point of a sweep, duplicates included, in index order.
#[derive(Debug)]
pub struct Points<'a> {
    sweep: &'a Sweep,
    next: u64,
    text: String,
}

impl<'a> Points<'a> {
    pub(crate) fn new(sweep: &'a Sweep) -> Self {
        Points { sweep, next: 0, text: String::new() }
    }
}

impl Iterator for Points<'_> {
    type Item = Run;

    fn next(&mut self) -> Option<Run> {
        if self.next >= self.sweep.grid_len {
            return None;
        }
        let run = self.sweep.resolve_run(self.next, &mut self.text);
        self.next += 1;
        Some(run)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = usize::try_from(self.sweep.grid_len - self.next).unwrap_or(usize::MAX);
        (left, Some(left))
    }
}

/// The distinct runs of a sweep in index order: later duplicates are skipped.
#[derive(Debug)]
pub struct Runs<'a> {
    points: Points<'a>,
    /// Next entry of the sweep's (sorted) duplicates to skip.
    skip: usize,
}

impl<'a> Runs<'a> {
    pub(crate) fn new(sweep: &'a Sweep) -> Self {
        Runs { points: Points::new(sweep), skip: 0 }
    }
}

impl Iterator for Runs<'_> {
    type Item = Run;

    fn next(&mut self) -> Option<Run> {
        let duplicates = &self.points.sweep.duplicates;
        while duplicates.get(self.skip).is_some_and(|d| d.index == self.points.next) {
            self.skip += 1;
            self.points.next += 1;
        }
        self.points.next()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let sweep = self.points.sweep;
        let left = sweep.grid_len - self.points.next - (sweep.duplicates.len() - self.skip) as u64;
        let left = usize::try_from(left).unwrap_or(usize::MAX);
        (left, Some(left))
    }
}
