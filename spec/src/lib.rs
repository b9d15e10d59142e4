//! Sweep files: their format, validation and lazy expansion into runs.
//!
//! A sweep file is one YAML document:
//!
//! ```yaml
//! name: ablation                  # names the folder runs/<name>: letters, digits, - _ .
//! profile: small                  # smoke | small | paper (default small): sets the defaults
//! source: synthetic-kitti         # synthetic-kitti | synthetic-nuscenes | synthetic-poss, or a
//!                                 # real dataset: semantickitti | nuscenes | semanticposs,
//!                                 # optionally {dataset: semantickitti, path: /data/kitti}
//! targets: [synthetic-kitti, synthetic-nuscenes, synthetic-poss]
//! base:                           # every run starts from these
//!   method: dune
//!   noise: {kind: symmetric, ratio: 0.1}   # nested groups and dotted keys both work
//!   optimizer.lr: 0.01
//! axes:                           # combined as a product, first axis outermost
//!   - cases:                      # explicit points, each may carry a label
//!       - {label: "10% DGLSS", method: dglss, noise.ratio: 0.1}
//!       - {label: "10% DuNe", noise.ratio: 0.1}
//!   - product: {steps: [100, 200], batch: [2, 4]}     # every combination, first key outermost
//!   - zip: {model.width: [0.5, 1.0], model.arch: [minkunet18, minkunet34]}  # paired lists
//! overrides:                      # conditional values, in file order
//!   - when: {method: dune, noise.ratio: {le: 0.2}}   # all must hold; eq by default;
//!     set: {branch: strong}                          # ops: eq ne lt le gt ge in; a list = in
//!   - when: {method: dune, noise.ratio: {ge: 0.5}}
//!     set: {branch: weak}
//! seeds: [0, 1, 2]                # or a count: 3 means [0, 1, 2]; default [0]; innermost
//! report: {layout: table4, columns: [label, polarmix, npn, branch]}   # table1..table4; checkpoint: best | final
//! ```
//!
//! The settable keys, their types, ranges and per-profile defaults are one table,
//! [`schema::KEYS`] (`sweep validate --keys` prints it). `seed` is not a key: it comes from
//! `seeds`. A key belongs to at most one axis.
//!
//! **Precedence**, lowest first: profile defaults < `base` < matching overrides (in file order, a
//! later one winning) < the values an axis point sets. An override's `when` is tested on the
//! profile defaults, `base` and the axis values, never on what other overrides set, so overrides
//! cannot feed each other. An axis point that says `branch: weak` keeps it even where an override
//! would set `strong`: that is how an ablation row flips a default rule. The defaults of
//! `polarmix` and `npn` follow the run's method (true where the method's recipe has them).
//!
//! Expansion is lazy: run `i` is decoded from its index (mixed radix over the axes' lengths, the
//! seeds innermost), so a 100k-run grid is never held in memory. Each run resolves to a
//! [`protocol::run::RunSpec`], a label (its cases' labels) and an id, a UUID v5 of the canonical
//! resolved config (see [`id`]). Grid points that resolve to the same run are one run: the first
//! is kept, later ones are reported as notes.
//!
//! [`parse`] checks the whole file in one pass and returns every problem with its line, column
//! and key path; a [`Sweep`] value is therefore always valid, and iterating it cannot fail.
//! Problems of combinations (e.g. `branch: strong` on a `dglss` run) are found by resolving every
//! run; identical ones are reported once with the number of runs they affect.
//!
//! Not here: running, storing or reporting runs (the scheduler, store and reports read a
//! [`Sweep`]); printing (the CLI does that).

pub mod diag;
mod expand;
pub mod id;
mod parse;
pub mod schema;
pub mod select;
mod sets;
#[cfg(test)]
mod sets_tests;
#[cfg(test)]
mod tests;
mod yaml;

use std::path::{Path, PathBuf};

use protocol::run::{Domain, Profile};

pub use diag::{Diagnostic, Origin, Pos, Severity};
pub use expand::{Points, Run, Runs};
pub use id::{RUN_NAMESPACE, canonical_text, run_id};
use schema::{Key, Value};

/// Runs a sweep may expand to: ten times the largest grid the design plans for (100k). More is
/// a mistake in the file, not a plan, and validating it would take seconds and gigabytes.
pub const MAX_RUNS: u64 = 1_000_000;

/// Why a sweep file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("cannot read sweep file {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file has problems; each diagnostic names its line, column and key.
    #[error("{path}: {} problem(s) in the sweep file", .diagnostics.iter().filter(|d| d.is_error()).count())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every problem found, errors and notes, in file order.
        diagnostics: Vec<Diagnostic>,
    },
}

/// The report a sweep asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Table I: one method over noise ratios, mIoU per domain with AM/HM.
    Table1,
    /// Table II: methods by noise ratio.
    Table2,
    /// Table III: per-class IoU.
    Table3,
    /// Table IV: ablation rows by label.
    Table4,
}

impl Layout {
    /// Every layout.
    pub const ALL: &'static [Layout] =
        &[Layout::Table1, Layout::Table2, Layout::Table3, Layout::Table4];
    /// Spellings, in the order of [`Self::ALL`].
    pub const NAMES: &'static [&'static str] = &["table1", "table2", "table3", "table4"];

    /// The spelling in sweep files.
    #[must_use]
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The group columns a report of this layout shows unless the file names others.
    #[must_use]
    pub fn default_columns(self) -> Vec<Column> {
        match self {
            Layout::Table1 => vec![Column::Key(Key::NoiseRatio)],
            Layout::Table2 | Layout::Table3 => {
                vec![Column::Key(Key::NoiseRatio), Column::Key(Key::Method)]
            }
            Layout::Table4 => vec![
                Column::Label,
                Column::Key(Key::Polarmix),
                Column::Key(Key::Npn),
                Column::Key(Key::Branch),
            ],
        }
    }
}

/// A group column of a report: what tells its rows apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Column {
    /// The run's label.
    Label,
    /// A key's value.
    Key(Key),
}

impl Column {
    /// The column's name (`label` or the key's dotted name).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Column::Label => "label",
            Column::Key(key) => key.name(),
        }
    }
}

/// The `report` block.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportSpec {
    /// Which of the paper's tables to lay the results out as.
    pub layout: Layout,
    /// Group columns, in order (the layout's defaults unless the file says).
    pub columns: Vec<Column>,
    /// Which checkpoint of each run is reported (`best`, the released protocol, unless the file
    /// says `final`); a run without a best-validated checkpoint reports its final one.
    pub checkpoint: protocol::CheckpointKind,
}

/// Which trainers may train the sweep's runs (`train_on`): where a run trains is not part of
/// what it is, so this is not in its id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TrainOn {
    /// Any trainer (the default).
    #[default]
    Any,
    /// Trainers on a GPU only (`--device vulkan:N`, `vulkan:auto` or a list of them).
    Gpu,
    /// Trainers on the CPU only.
    Cpu,
}

impl TrainOn {
    /// Every value, in the order of [`TrainOn::NAMES`].
    pub const ALL: [TrainOn; 3] = [TrainOn::Any, TrainOn::Gpu, TrainOn::Cpu];
    /// The spellings sweep files use.
    pub const NAMES: [&'static str; 3] = ["any", "gpu", "cpu"];

    /// How a sweep file spells it.
    #[must_use]
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// Where it trains, in words: `any device`, `GPUs`, `the CPU`.
    #[must_use]
    pub fn words(self) -> &'static str {
        match self {
            TrainOn::Any => "any device",
            TrainOn::Gpu => "GPUs",
            TrainOn::Cpu => "the CPU",
        }
    }

    /// Whether a trainer that computes on a GPU (`gpu`) or on the CPU (`!gpu`) may train.
    #[must_use]
    pub fn admits(self, gpu: bool) -> bool {
        match self {
            TrainOn::Any => true,
            TrainOn::Gpu => gpu,
            TrainOn::Cpu => !gpu,
        }
    }
}

/// One key set to one value, where the file says so.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Setting {
    pub(crate) key: Key,
    pub(crate) value: Value,
    pub(crate) pos: Pos,
    /// Key path of the value, for messages about the runs it ends up in.
    pub(crate) path: String,
}

/// One explicit point of a `cases` axis.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Case {
    /// Where the case's mapping starts.
    pub(crate) pos: Pos,
    pub(crate) label: Option<String>,
    pub(crate) settings: Vec<Setting>,
}

/// One axis of the grid.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Axis {
    /// Explicit points.
    Cases(Vec<Case>),
    /// Every combination of the keys' values, first key outermost.
    Product(Vec<(Key, Vec<Setting>)>),
    /// The i-th values of every list together (all lists have one length).
    Zip(Vec<(Key, Vec<Setting>)>),
}

impl Axis {
    /// Points on this axis.
    pub(crate) fn len(&self) -> u64 {
        match self {
            Axis::Cases(cases) => cases.len() as u64,
            Axis::Product(lists) => lists.iter().map(|(_, v)| v.len() as u64).product(),
            Axis::Zip(lists) => lists.first().map_or(0, |(_, v)| v.len() as u64),
        }
    }

    pub(crate) fn for_each_setting(&self, mut f: impl FnMut(&Setting)) {
        match self {
            Axis::Cases(cases) => cases.iter().flat_map(|c| &c.settings).for_each(f),
            Axis::Product(lists) | Axis::Zip(lists) => {
                lists.iter().flat_map(|(_, v)| v).for_each(&mut f);
            }
        }
    }
}

/// A comparison in an override's `when`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Op {
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
    In,
}

impl Op {
    pub(crate) const ALL: &'static [Op] = &[Op::Eq, Op::Ne, Op::Lt, Op::Le, Op::Gt, Op::Ge, Op::In];
    pub(crate) const NAMES: &'static [&'static str] = &["eq", "ne", "lt", "le", "gt", "ge", "in"];

    /// Whether the operator needs ordered (numeric) values.
    pub(crate) fn orders(self) -> bool {
        matches!(self, Op::Lt | Op::Le | Op::Gt | Op::Ge)
    }
}

/// `key op values` (one value but for `in`).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Cond {
    pub(crate) key: Key,
    pub(crate) op: Op,
    pub(crate) values: Vec<Value>,
}

/// `when` all conditions hold, `set` these values.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Override {
    pub(crate) pos: Pos,
    pub(crate) when: Vec<Cond>,
    pub(crate) set: Vec<Setting>,
}

/// The training seeds every grid point runs with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Seeds {
    /// `seeds: 3` means 0, 1, 2.
    Count(u64),
    /// Explicit, distinct.
    List(Vec<u64>),
}

impl Seeds {
    pub(crate) fn len(&self) -> u64 {
        match self {
            Seeds::Count(n) => *n,
            Seeds::List(list) => list.len() as u64,
        }
    }

    pub(crate) fn get(&self, i: u64) -> u64 {
        match self {
            Seeds::Count(_) => i,
            Seeds::List(list) => {
                usize::try_from(i).ok().and_then(|i| list.get(i)).copied().unwrap_or(0)
            }
        }
    }
}

/// What the structural parse yields, before the expansion checks.
#[derive(Debug)]
pub(crate) struct SweepParts {
    pub(crate) name: String,
    pub(crate) profile: Profile,
    pub(crate) source: Domain,
    pub(crate) targets: Vec<Domain>,
    pub(crate) base: Vec<Setting>,
    pub(crate) axes: Vec<Axis>,
    pub(crate) overrides: Vec<Override>,
    pub(crate) seeds: Seeds,
    pub(crate) report: ReportSpec,
    pub(crate) train_on: TrainOn,
    pub(crate) name_pos: Pos,
    /// Where `axes` is (or `name`, without axes): the run count's problems point here.
    pub(crate) axes_pos: Pos,
}

/// Two grid points that resolve to the same run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Duplicate {
    /// The later grid point, left out.
    pub index: u64,
    /// The first grid point with the same run, kept.
    pub first: u64,
}

/// A valid sweep: its runs can be listed, counted and looked up by index without error.
#[derive(Debug)]
pub struct Sweep {
    parts: SweepParts,
    /// Grid points in all (duplicates included).
    grid_len: u64,
    /// Run-index divisor of each axis: the product of the lengths after it, seeds included.
    strides: Vec<u64>,
    /// The key defaults for each method (indexed like `Method::ALL`) under the profile.
    defaults: Vec<schema::Values>,
    /// The canonical text's lines before the keys, the same for every run.
    prefix: String,
    /// Later grid points that repeat an earlier run, by index.
    duplicates: Vec<Duplicate>,
    /// Notes found while checking (duplicates, overrides that match nothing).
    notes: Vec<Diagnostic>,
}

impl Sweep {
    /// The sweep's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.parts.name
    }

    /// The compute profile.
    #[must_use]
    pub fn profile(&self) -> Profile {
        self.parts.profile
    }

    /// The training domain.
    #[must_use]
    pub fn source(&self) -> &Domain {
        &self.parts.source
    }

    /// The evaluation domains, in order.
    #[must_use]
    pub fn targets(&self) -> &[Domain] {
        &self.parts.targets
    }

    /// The report block.
    #[must_use]
    pub fn report(&self) -> &ReportSpec {
        &self.parts.report
    }

    /// Which trainers may train the runs (`train_on`, default `any`).
    #[must_use]
    pub fn train_on(&self) -> TrainOn {
        self.parts.train_on
    }

    /// Number of axes.
    #[must_use]
    pub fn axis_count(&self) -> usize {
        self.parts.axes.len()
    }

    /// Number of seeds each grid point runs with.
    #[must_use]
    pub fn seed_count(&self) -> u64 {
        self.parts.seeds.len()
    }

    /// Grid points, duplicates included: the range of run indices.
    #[must_use]
    pub fn grid_len(&self) -> u64 {
        self.grid_len
    }

    /// Distinct runs.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.grid_len - self.duplicates.len() as u64
    }

    /// Whether the sweep has no runs (never true for a parsed sweep).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Grid points that repeat an earlier run, by increasing index.
    #[must_use]
    pub fn duplicates(&self) -> &[Duplicate] {
        &self.duplicates
    }

    /// Notes found by validation (nothing that stops the sweep).
    #[must_use]
    pub fn notes(&self) -> &[Diagnostic] {
        &self.notes
    }

    /// The distinct runs, in grid order, lazily.
    #[must_use]
    pub fn runs(&self) -> Runs<'_> {
        Runs::new(self)
    }

    /// Every grid point, duplicates included, lazily.
    #[must_use]
    pub fn points(&self) -> Points<'_> {
        Points::new(self)
    }

    /// The grid point at `index` (`None` past the end).
    #[must_use]
    pub fn point(&self, index: u64) -> Option<Run> {
        (index < self.grid_len).then(|| self.resolve_run(index, &mut String::new()))
    }
}

/// Parses and checks a sweep file's text. On success the sweep carries its notes; on failure
/// every problem found, in file order.
pub fn parse(text: &str) -> Result<Sweep, Vec<Diagnostic>> {
    parse_with_sets(text, &[])
}

/// [`parse`], then the command line's `--set KEY=VALUE`s, in order (the `sets` module says what
/// each may change). Problems of a set come after the file's, with [`Origin::Set`].
pub fn parse_with_sets(text: &str, sets: &[String]) -> Result<Sweep, Vec<Diagnostic>> {
    let lines = sets::Lines::after(text);
    let mut diags = diag::Diags::default();
    let mut root = match yaml::parse(text) {
        Ok(Some(root)) => root,
        Ok(None) => {
            diags.error(Pos::new(1, 1), "", "the sweep file is empty");
            return Err(diags.into_sorted());
        }
        Err(error) => return Err(vec![error]),
    };
    let run_sets = sets::apply_top(&mut root, sets, &lines, &mut diags);
    let mut parsed = parse::sweep(&root, &mut diags);
    sets::apply_runs(parsed.as_mut(), &run_sets, &mut diags);
    let result = match parsed {
        Some(parts) if !diags.has_errors() => expand::check(parts, diags),
        _ => Err(diags.into_sorted()),
    };
    match result {
        Ok(mut sweep) => {
            sets::remap(&mut sweep.notes, &lines);
            Ok(sweep)
        }
        Err(mut diagnostics) => {
            sets::remap(&mut diagnostics, &lines);
            Err(diagnostics)
        }
    }
}

/// [`parse`] of a file's bytes: bytes that are not UTF-8 are one problem at the line and column
/// of the first bad byte.
pub fn parse_bytes(bytes: &[u8]) -> Result<Sweep, Vec<Diagnostic>> {
    parse_bytes_with_sets(bytes, &[])
}

/// [`parse_with_sets`] of a file's bytes.
pub fn parse_bytes_with_sets(bytes: &[u8], sets: &[String]) -> Result<Sweep, Vec<Diagnostic>> {
    match std::str::from_utf8(bytes) {
        Ok(text) => parse_with_sets(text, sets),
        Err(error) => {
            let at = error.valid_up_to();
            // The bytes before the error are valid UTF-8 by definition.
            let before = std::str::from_utf8(&bytes[..at]).unwrap_or_default();
            let line = before.matches('\n').count() + 1;
            let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            let pos = Pos::new(
                u32::try_from(line).unwrap_or(u32::MAX),
                u32::try_from(col).unwrap_or(u32::MAX),
            );
            let message = format!(
                "the file is not UTF-8 text: byte 0x{:02x} cannot be read here; save it as UTF-8",
                bytes[at]
            );
            Err(vec![Diagnostic::error(pos, "", message)])
        }
    }
}

/// Reads and parses a sweep file.
pub fn load(path: &Path) -> Result<Sweep, SpecError> {
    let bytes =
        std::fs::read(path).map_err(|source| SpecError::Read { path: path.to_owned(), source })?;
    parse_bytes(&bytes)
        .map_err(|diagnostics| SpecError::Invalid { path: path.to_owned(), diagnostics })
}
