//! The one table of settable keys. Each row is a dotted name, a type with its range, a default
//! per profile and a line of documentation; the same rows drive the parsing of `base`, axes and
//! overrides, the "did you mean" suggestions, the defaults, the canonical text of a run id, the
//! `expand --format tsv` columns and `sweep validate --keys`.
//!
//! `seed` is not a key: runs take it from the top-level `seeds`.

use std::fmt::Write as _;

use protocol::run::{
    Arch, Branch, ClassWeights, Components, DataSize, Domain, LossWeights, Method, Model, Noise,
    NoiseKind, Optimizer, OptimizerKind, PolarMixVariant, Profile, RunSpec, Schedule,
};

/// A settable key; its position in [`KEYS`] is its discriminant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[allow(missing_docs)] // each key is documented in its `KEYS` row
pub enum Key {
    Method,
    Polarmix,
    PolarmixVariant,
    Npn,
    Branch,
    NoiseKind,
    NoiseRatio,
    NoiseIgnored,
    NoiseSeed,
    OptimizerKind,
    OptimizerLr,
    OptimizerMomentum,
    OptimizerWeightDecay,
    OptimizerSchedule,
    Steps,
    Batch,
    CheckpointEvery,
    EvalEvery,
    ModelArch,
    ModelWidth,
    ModelVoxelSize,
    LossSifc,
    LossScc,
    LossFc,
    LossNl,
    LossPll,
    LossFcConfidence,
    LossNpnConfidence,
    LossClassWeights,
    DataTrainScans,
    DataEvalScans,
}

/// How many keys there are.
pub const KEY_COUNT: usize = 31;

/// One value of a key. Enum values are indices into the key's `NAMES`; floats are finite and
/// never `-0.0` (parsing turns it into `0.0`, so equal configs print equal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// `true` / `false`.
    Bool(bool),
    /// A non-negative integer.
    UInt(u64),
    /// A finite number.
    Float(f64),
    /// Index into the key's list of names.
    Enum(u8),
}

/// One end of a float range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bound {
    /// No limit.
    Open,
    /// The end belongs to the range.
    Incl(f64),
    /// The end does not.
    Excl(f64),
}

/// The type of a key and the values it accepts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KeyType {
    /// `true` or `false`.
    Bool,
    /// One of these names.
    Enum(&'static [&'static str]),
    /// A finite number in the range; integers are accepted.
    Float(Bound, Bound),
    /// An integer in `min..=max`.
    UInt(u64, u64),
}

/// Where a key's default comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Default {
    /// The same for every profile.
    Fixed(Value),
    /// One per profile: smoke, small, paper. The `small` sizes were chosen by measurement so
    /// the ablation sweep finishes in about 20 minutes on a 2-core box (BENCHMARKS.md).
    PerProfile([Value; 3]),
    /// `true` exactly when the run's method is one of these (the method's recipe includes it).
    MethodUses(&'static [Method]),
}

/// One row of the key table.
#[derive(Clone, Copy, Debug)]
pub struct KeyDef {
    /// The key this row describes.
    pub key: Key,
    /// Dotted name, as written in sweep files.
    pub name: &'static str,
    /// Type and range.
    pub ty: KeyType,
    /// Default.
    pub default: Default,
    /// One line for `sweep validate --keys`.
    pub doc: &'static str,
}

const fn fixed_f(x: f64) -> Default {
    Default::Fixed(Value::Float(x))
}

const NON_NEGATIVE: KeyType = KeyType::Float(Bound::Incl(0.0), Bound::Open);
const POSITIVE: KeyType = KeyType::Float(Bound::Excl(0.0), Bound::Open);
const FRACTION: KeyType = KeyType::Float(Bound::Incl(0.0), Bound::Excl(1.0));
const COUNT: KeyType = KeyType::UInt(1, u64::MAX);
const U32_COUNT: KeyType = KeyType::UInt(1, u32::MAX as u64);
const U32_SIZE: KeyType = KeyType::UInt(0, u32::MAX as u64);

/// Every settable key, in the order of [`Key`] (and of the canonical text of a run id: append new
/// keys at the end of a group only together with a new id version).
pub const KEYS: [KeyDef; KEY_COUNT] = [
    KeyDef {
        key: Key::Method,
        name: "method",
        ty: KeyType::Enum(Method::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "training recipe",
    },
    KeyDef {
        key: Key::Polarmix,
        name: "polarmix",
        ty: KeyType::Bool,
        default: Default::MethodUses(&[Method::Dune, Method::DuneReleased]),
        doc: "PolarMix strong view",
    },
    KeyDef {
        key: Key::PolarmixVariant,
        name: "polarmix_variant",
        ty: KeyType::Enum(PolarMixVariant::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "PolarMix as the paper describes it, as the released code runs it, or pasting by the clean label (a diagnostic)",
    },
    KeyDef {
        key: Key::Npn,
        name: "npn",
        ty: KeyType::Bool,
        default: Default::MethodUses(&[Method::Npn, Method::Dune, Method::DuneReleased]),
        doc: "NPN loss on the strong branch",
    },
    KeyDef {
        key: Key::Branch,
        name: "branch",
        ty: KeyType::Enum(Branch::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "view set of DuNe's dual-view consistency (dune needs strong or weak)",
    },
    KeyDef {
        key: Key::NoiseKind,
        name: "noise.kind",
        ty: KeyType::Enum(NoiseKind::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "kind of training-label flips",
    },
    KeyDef {
        key: Key::NoiseRatio,
        name: "noise.ratio",
        ty: FRACTION,
        default: fixed_f(0.0),
        doc: "flip probability η",
    },
    KeyDef {
        key: Key::NoiseIgnored,
        name: "noise.ignored",
        ty: KeyType::Bool,
        default: Default::Fixed(Value::Bool(false)),
        doc: "also flip ignored points, as the released code did",
    },
    KeyDef {
        key: Key::NoiseSeed,
        name: "noise.seed",
        ty: KeyType::UInt(0, u64::MAX),
        default: Default::Fixed(Value::UInt(0)),
        doc: "seed of the label noise, independent of the training seed",
    },
    KeyDef {
        key: Key::OptimizerKind,
        name: "optimizer.kind",
        ty: KeyType::Enum(OptimizerKind::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "optimiser family",
    },
    KeyDef {
        key: Key::OptimizerLr,
        name: "optimizer.lr",
        ty: POSITIVE,
        default: fixed_f(0.01),
        doc: "initial learning rate",
    },
    KeyDef {
        key: Key::OptimizerMomentum,
        name: "optimizer.momentum",
        ty: FRACTION,
        default: fixed_f(0.9),
        doc: "momentum (SGD)",
    },
    KeyDef {
        key: Key::OptimizerWeightDecay,
        name: "optimizer.weight_decay",
        ty: NON_NEGATIVE,
        default: fixed_f(1e-4),
        doc: "weight decay",
    },
    KeyDef {
        key: Key::OptimizerSchedule,
        name: "optimizer.schedule",
        ty: KeyType::Enum(Schedule::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "learning-rate schedule",
    },
    KeyDef {
        key: Key::Steps,
        name: "steps",
        ty: COUNT,
        default: Default::PerProfile([Value::UInt(20), Value::UInt(100), Value::UInt(100_000)]),
        doc: "optimisation steps",
    },
    KeyDef {
        key: Key::Batch,
        name: "batch",
        ty: U32_COUNT,
        default: Default::PerProfile([Value::UInt(1), Value::UInt(1), Value::UInt(4)]),
        doc: "scans per batch",
    },
    KeyDef {
        key: Key::CheckpointEvery,
        name: "checkpoint_every",
        ty: COUNT,
        default: Default::PerProfile([Value::UInt(10), Value::UInt(25), Value::UInt(2000)]),
        doc: "save a checkpoint every this many steps",
    },
    KeyDef {
        key: Key::EvalEvery,
        name: "eval_every",
        ty: KeyType::UInt(0, u64::MAX),
        default: Default::PerProfile([Value::UInt(0), Value::UInt(25), Value::UInt(2000)]),
        doc: "score the source's validation split every this many steps and at the end, keeping \
              the best checkpoint (0 = never)",
    },
    KeyDef {
        key: Key::ModelArch,
        name: "model.arch",
        ty: KeyType::Enum(Arch::NAMES),
        default: Default::PerProfile([Value::Enum(0), Value::Enum(0), Value::Enum(2)]),
        doc: "backbone depth",
    },
    KeyDef {
        key: Key::ModelWidth,
        name: "model.width",
        ty: POSITIVE,
        default: Default::PerProfile([Value::Float(0.25), Value::Float(0.25), Value::Float(1.0)]),
        doc: "multiplier on the paper's channel widths",
    },
    KeyDef {
        key: Key::ModelVoxelSize,
        name: "model.voxel_size",
        ty: POSITIVE,
        default: fixed_f(0.2),
        doc: "voxel size in metres",
    },
    KeyDef {
        key: Key::LossSifc,
        name: "loss.sifc",
        ty: NON_NEGATIVE,
        default: fixed_f(1.0),
        doc: "α on L_SIFC",
    },
    KeyDef {
        key: Key::LossScc,
        name: "loss.scc",
        ty: NON_NEGATIVE,
        default: fixed_f(10.0),
        doc: "β on L_SCC",
    },
    KeyDef {
        key: Key::LossFc,
        name: "loss.fc",
        ty: NON_NEGATIVE,
        default: fixed_f(2.0),
        doc: "λ on the dual-view consistency L_FC",
    },
    KeyDef {
        key: Key::LossNl,
        name: "loss.nl",
        ty: NON_NEGATIVE,
        default: fixed_f(1.0),
        doc: "μ on NPN's negative learning",
    },
    KeyDef {
        key: Key::LossPll,
        name: "loss.pll",
        ty: NON_NEGATIVE,
        default: fixed_f(1.0),
        doc: "ν on NPN's partial-label cross-entropy",
    },
    KeyDef {
        key: Key::LossFcConfidence,
        name: "loss.fc_confidence",
        ty: KeyType::Float(Bound::Incl(0.0), Bound::Incl(1.0)),
        default: fixed_f(0.7),
        doc: "confidence threshold of the consistency filter",
    },
    KeyDef {
        key: Key::LossNpnConfidence,
        name: "loss.npn_confidence",
        ty: FRACTION,
        default: fixed_f(0.7),
        doc: "a prediction joins NPN's candidate set above this top probability",
    },
    KeyDef {
        key: Key::LossClassWeights,
        name: "loss.class_weights",
        ty: KeyType::Enum(ClassWeights::NAMES),
        default: Default::Fixed(Value::Enum(0)),
        doc: "L_wce's class frequencies: the source's clean labels or the noisy training labels",
    },
    KeyDef {
        key: Key::DataTrainScans,
        name: "data.train_scans",
        ty: U32_SIZE,
        default: Default::PerProfile([Value::UInt(8), Value::UInt(200), Value::UInt(0)]),
        doc: "training scans of the source (0 = the whole split)",
    },
    KeyDef {
        key: Key::DataEvalScans,
        name: "data.eval_scans",
        ty: U32_SIZE,
        default: Default::PerProfile([Value::UInt(4), Value::UInt(10), Value::UInt(0)]),
        doc: "evaluation scans per target (0 = the whole split)",
    },
];

impl Key {
    /// Every key, in table order.
    pub const ALL: [Key; KEY_COUNT] = {
        let mut all = [Key::Method; KEY_COUNT];
        let mut i = 0;
        while i < KEY_COUNT {
            all[i] = KEYS[i].key;
            i += 1;
        }
        all
    };

    /// This key's row.
    #[must_use]
    pub const fn def(self) -> &'static KeyDef {
        &KEYS[self as usize]
    }

    /// Dotted name.
    #[must_use]
    pub const fn name(self) -> &'static str {
        self.def().name
    }

    /// The key with this dotted name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Key> {
        KEYS.iter().find(|def| def.name == name).map(|def| def.key)
    }
}

/// The groups that nested mappings may spell out: `noise`, `optimizer`, `model`, `loss`, `data`.
pub(crate) fn groups() -> impl Iterator<Item = &'static str> {
    let mut seen: Vec<&'static str> = Vec::new();
    KEYS.iter().filter_map(move |def| {
        let (group, _) = def.name.split_once('.')?;
        if seen.contains(&group) {
            None
        } else {
            seen.push(group);
            Some(group)
        }
    })
}

/// Keys under `group.`, for messages.
pub(crate) fn members(group: &str) -> Vec<&'static str> {
    KEYS.iter()
        .map(|def| def.name)
        .filter(|name| name.split_once('.').is_some_and(|(g, _)| g == group))
        .collect()
}

/// A resolved value for every key, indexed by `Key as usize`.
pub type Values = [Value; KEY_COUNT];

fn profile_index(profile: Profile) -> usize {
    match profile {
        Profile::Smoke => 0,
        Profile::Small => 1,
        Profile::Paper => 2,
    }
}

/// The index of `value` in `all` (always found: `all` is the type's `ALL`).
fn index_of<T: PartialEq>(all: &[T], value: &T) -> Value {
    let index = all.iter().position(|v| v == value).unwrap_or(0);
    Value::Enum(u8::try_from(index).unwrap_or(0))
}

impl KeyDef {
    /// The default under `profile` for a run of `method`.
    #[must_use]
    pub fn default_value(&self, profile: Profile, method: Method) -> Value {
        match self.default {
            Default::Fixed(v) => v,
            Default::PerProfile(vs) => vs[profile_index(profile)],
            Default::MethodUses(methods) => Value::Bool(methods.contains(&method)),
        }
    }

    /// Writes a value as it reads in sweep files (and in the canonical text): enum names,
    /// `true`/`false`, integers, floats in their shortest round-trip form.
    pub fn write_value(&self, value: Value, out: &mut String) {
        // Writing to a String cannot fail.
        let _ = match (value, self.ty) {
            (Value::Enum(i), KeyType::Enum(names)) => {
                out.push_str(names.get(usize::from(i)).copied().unwrap_or("?"));
                Ok(())
            }
            (Value::Bool(b), _) => write!(out, "{b}"),
            (Value::UInt(n), _) => write!(out, "{n}"),
            (Value::Float(x), _) => write!(out, "{x}"),
            (Value::Enum(i), _) => write!(out, "#{i}"),
        };
    }

    /// [`Self::write_value`] into a new string.
    #[must_use]
    pub fn show(&self, value: Value) -> String {
        let mut out = String::new();
        self.write_value(value, &mut out);
        out
    }

    /// How the type and range read in messages and in `--keys`.
    #[must_use]
    pub fn type_text(&self) -> String {
        match self.ty {
            KeyType::Bool => "true | false".to_owned(),
            KeyType::Enum(names) => names.join(" | "),
            KeyType::Float(lo, hi) => float_range_text(lo, hi),
            KeyType::UInt(min, max) if max == u64::MAX => format!("integer >= {min}"),
            KeyType::UInt(min, max) => format!("integer in [{min}, {max}]"),
        }
    }
}

fn float_range_text(lo: Bound, hi: Bound) -> String {
    let lower = match lo {
        Bound::Open => None,
        Bound::Incl(a) => Some(('[', ">=", a)),
        Bound::Excl(a) => Some(('(', ">", a)),
    };
    let upper = match hi {
        Bound::Open => None,
        Bound::Incl(b) => Some((']', "<=", b)),
        Bound::Excl(b) => Some((')', "<", b)),
    };
    match (lower, upper) {
        (None, None) => "number".to_owned(),
        (Some((_, op, a)), None) => format!("number {op} {a}"),
        (None, Some((_, op, b))) => format!("number {op} {b}"),
        (Some((open, _, a)), Some((close, _, b))) => format!("number in {open}{a}, {b}{close}"),
    }
}

/// Whether `x` lies in the range.
pub(crate) fn in_range(x: f64, lo: Bound, hi: Bound) -> bool {
    let above = match lo {
        Bound::Open => true,
        Bound::Incl(a) => x >= a,
        Bound::Excl(a) => x > a,
    };
    let below = match hi {
        Bound::Open => true,
        Bound::Incl(b) => x <= b,
        Bound::Excl(b) => x < b,
    };
    above && below
}

/// Every key's default under `profile`; the method-derived ones follow `method`.
#[must_use]
pub fn defaults(profile: Profile, method: Method) -> Values {
    let mut values = [Value::Bool(false); KEY_COUNT];
    for (slot, def) in values.iter_mut().zip(KEYS.iter()) {
        *slot = def.default_value(profile, method);
    }
    values
}

/// The method named by a value of the `method` key.
#[must_use]
pub fn method_of(values: &Values) -> Method {
    enum_at(Method::ALL, values[Key::Method as usize])
}

fn enum_at<T: Copy>(all: &[T], value: Value) -> T {
    // Enum values only come from parsing a name of `all`, so the index is in range.
    match value {
        Value::Enum(i) => all[usize::from(i)],
        _ => all[0],
    }
}

fn float(values: &Values, key: Key) -> f64 {
    match values[key as usize] {
        Value::Float(x) => x,
        Value::UInt(n) => n as f64,
        _ => 0.0,
    }
}

fn uint(values: &Values, key: Key) -> u64 {
    match values[key as usize] {
        Value::UInt(n) => n,
        _ => 0,
    }
}

fn uint32(values: &Values, key: Key) -> u32 {
    // The key's range caps it at u32::MAX.
    u32::try_from(uint(values, key)).unwrap_or(u32::MAX)
}

fn boolean(values: &Values, key: Key) -> bool {
    matches!(values[key as usize], Value::Bool(true))
}

/// Builds the run a set of resolved values describes.
#[must_use]
pub fn to_run_spec(
    values: &Values,
    profile: Profile,
    source: &Domain,
    targets: &[Domain],
    seed: u64,
) -> RunSpec {
    use Key as K;
    let e = |key: K| values[key as usize];
    RunSpec {
        profile,
        source: source.clone(),
        targets: targets.to_vec(),
        method: method_of(values),
        components: Components {
            polarmix: boolean(values, K::Polarmix),
            polarmix_variant: enum_at(PolarMixVariant::ALL, e(K::PolarmixVariant)),
            npn: boolean(values, K::Npn),
            branch: enum_at(Branch::ALL, e(K::Branch)),
        },
        noise: Noise {
            kind: enum_at(NoiseKind::ALL, e(K::NoiseKind)),
            ratio: float(values, K::NoiseRatio),
            ignored: boolean(values, K::NoiseIgnored),
            seed: uint(values, K::NoiseSeed),
        },
        optimizer: Optimizer {
            kind: enum_at(OptimizerKind::ALL, e(K::OptimizerKind)),
            lr: float(values, K::OptimizerLr),
            momentum: float(values, K::OptimizerMomentum),
            weight_decay: float(values, K::OptimizerWeightDecay),
            schedule: enum_at(Schedule::ALL, e(K::OptimizerSchedule)),
        },
        steps: uint(values, K::Steps),
        batch: uint32(values, K::Batch),
        checkpoint_every: uint(values, K::CheckpointEvery),
        eval_every: uint(values, K::EvalEvery),
        model: Model {
            arch: enum_at(Arch::ALL, e(K::ModelArch)),
            width: float(values, K::ModelWidth),
            voxel_size: float(values, K::ModelVoxelSize),
        },
        loss: LossWeights {
            sifc: float(values, K::LossSifc),
            scc: float(values, K::LossScc),
            fc: float(values, K::LossFc),
            nl: float(values, K::LossNl),
            pll: float(values, K::LossPll),
            fc_confidence: float(values, K::LossFcConfidence),
            npn_confidence: float(values, K::LossNpnConfidence),
            class_weights: enum_at(ClassWeights::ALL, e(K::LossClassWeights)),
        },
        data: DataSize {
            train_scans: uint32(values, K::DataTrainScans),
            eval_scans: uint32(values, K::DataEvalScans),
        },
        seed,
    }
}

/// The key values of a run: the inverse of [`to_run_spec`] (its profile, domains and seed aside).
#[must_use]
pub fn values_of(spec: &RunSpec) -> Values {
    let f = |x: f64| Value::Float(if x == 0.0 { 0.0 } else { x });
    [
        index_of(Method::ALL, &spec.method),
        Value::Bool(spec.components.polarmix),
        index_of(PolarMixVariant::ALL, &spec.components.polarmix_variant),
        Value::Bool(spec.components.npn),
        index_of(Branch::ALL, &spec.components.branch),
        index_of(NoiseKind::ALL, &spec.noise.kind),
        f(spec.noise.ratio),
        Value::Bool(spec.noise.ignored),
        Value::UInt(spec.noise.seed),
        index_of(OptimizerKind::ALL, &spec.optimizer.kind),
        f(spec.optimizer.lr),
        f(spec.optimizer.momentum),
        f(spec.optimizer.weight_decay),
        index_of(Schedule::ALL, &spec.optimizer.schedule),
        Value::UInt(spec.steps),
        Value::UInt(u64::from(spec.batch)),
        Value::UInt(spec.checkpoint_every),
        Value::UInt(spec.eval_every),
        index_of(Arch::ALL, &spec.model.arch),
        f(spec.model.width),
        f(spec.model.voxel_size),
        f(spec.loss.sifc),
        f(spec.loss.scc),
        f(spec.loss.fc),
        f(spec.loss.nl),
        f(spec.loss.pll),
        f(spec.loss.fc_confidence),
        f(spec.loss.npn_confidence),
        index_of(ClassWeights::ALL, &spec.loss.class_weights),
        Value::UInt(u64::from(spec.data.train_scans)),
        Value::UInt(u64::from(spec.data.eval_scans)),
    ]
}

/// The key table as text: name, type and range, defaults for smoke / small / paper, doc.
#[must_use]
pub fn key_table() -> String {
    let mut rows: Vec<[String; 4]> = vec![[
        "key".to_owned(),
        "type".to_owned(),
        "default (smoke / small / paper)".to_owned(),
        "meaning".to_owned(),
    ]];
    for def in &KEYS {
        let default = match def.default {
            Default::Fixed(v) => def.show(v),
            Default::PerProfile(vs) => {
                vs.iter().map(|&v| def.show(v)).collect::<Vec<_>>().join(" / ")
            }
            Default::MethodUses(methods) => {
                let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
                format!("true for {}", names.join(", "))
            }
        };
        rows.push([def.name.to_owned(), def.type_text(), default, def.doc.to_owned()]);
    }
    let mut widths = [0usize; 3];
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row.iter()) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    for row in &rows {
        for (w, cell) in widths.iter().zip(row.iter()) {
            let _ = write!(out, "{cell:<w$}  ");
        }
        out.push_str(&row[3]);
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_rows_follow_the_key_enum() {
        for (i, def) in KEYS.iter().enumerate() {
            assert_eq!(def.key as usize, i, "{}", def.name);
            assert_eq!(Key::from_name(def.name), Some(def.key));
            assert_eq!(Key::ALL[i], def.key);
        }
        let mut names: Vec<&str> = KEYS.iter().map(|d| d.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), KEY_COUNT, "duplicate key names");
    }

    #[test]
    fn groups_and_members() {
        assert_eq!(groups().collect::<Vec<_>>(), ["noise", "optimizer", "model", "loss", "data"]);
        assert_eq!(members("data"), ["data.train_scans", "data.eval_scans"]);
    }

    #[test]
    fn defaults_in_range_and_type() {
        for profile in Profile::ALL {
            for &method in Method::ALL {
                for (def, value) in KEYS.iter().zip(defaults(*profile, method)) {
                    let ok = match (def.ty, value) {
                        (KeyType::Bool, Value::Bool(_)) => true,
                        (KeyType::Enum(names), Value::Enum(i)) => usize::from(i) < names.len(),
                        (KeyType::Float(lo, hi), Value::Float(x)) => in_range(x, lo, hi),
                        (KeyType::UInt(lo, hi), Value::UInt(n)) => (lo..=hi).contains(&n),
                        _ => false,
                    };
                    assert!(ok, "{} default {value:?} under {profile:?}", def.name);
                }
            }
        }
    }

    #[test]
    fn profile_defaults_are_the_recorded_ones() {
        let show =
            |profile, key: Key| key.def().show(defaults(profile, Method::Dglss)[key as usize]);
        let row = |p| {
            [
                Key::Steps,
                Key::Batch,
                Key::ModelArch,
                Key::ModelWidth,
                Key::DataTrainScans,
                Key::DataEvalScans,
                Key::CheckpointEvery,
            ]
            .map(|k| show(p, k))
        };
        assert_eq!(row(Profile::Smoke), ["20", "1", "minkunet14", "0.25", "8", "4", "10"]);
        assert_eq!(row(Profile::Small), ["100", "1", "minkunet14", "0.25", "200", "10", "25"]);
        assert_eq!(row(Profile::Paper), ["100000", "4", "minkunet34", "1", "0", "0", "2000"]);
    }

    #[test]
    fn run_spec_and_values_round_trip() {
        for (i, &method) in Method::ALL.iter().enumerate() {
            let mut values = defaults(Profile::Paper, method);
            values[Key::Method as usize] = Value::Enum(i as u8);
            let spec = to_run_spec(
                &values,
                Profile::Paper,
                &Domain::Synthetic(protocol::run::SyntheticDomain::Kitti),
                &[],
                3,
            );
            assert_eq!(values_of(&spec), values);
            assert_eq!(spec.method, method);
        }
        let spec = to_run_spec(
            &defaults(Profile::Small, Method::Dune),
            Profile::Small,
            &Domain::Synthetic(protocol::run::SyntheticDomain::Poss),
            &[],
            0,
        );
        // Method defaults from method.md.
        assert!(spec.components.polarmix && spec.components.npn);
        assert_eq!(
            (spec.optimizer.lr, spec.optimizer.momentum, spec.optimizer.weight_decay),
            (0.01, 0.9, 1e-4)
        );
        assert_eq!(
            (spec.loss.sifc, spec.loss.scc, spec.loss.fc, spec.loss.fc_confidence),
            (1.0, 10.0, 2.0, 0.7)
        );
        assert_eq!(spec.loss, LossWeights::paper());
        assert_eq!(spec.model.voxel_size, 0.2);
    }

    #[test]
    fn type_texts() {
        assert_eq!(Key::NoiseRatio.def().type_text(), "number in [0, 1)");
        assert_eq!(Key::OptimizerLr.def().type_text(), "number > 0");
        assert_eq!(Key::LossFcConfidence.def().type_text(), "number in [0, 1]");
        assert_eq!(Key::Steps.def().type_text(), "integer >= 1");
        assert_eq!(Key::Batch.def().type_text(), "integer in [1, 4294967295]");
        assert_eq!(Key::Branch.def().type_text(), "none | strong | weak");
    }

    #[test]
    fn key_table_lists_every_key_once() {
        let table = key_table();
        assert_eq!(table.lines().count(), KEY_COUNT + 1);
        let steps = table.lines().find(|l| l.starts_with("steps ")).unwrap();
        assert!(steps.contains("20 / 100 / 100000"), "{steps}");
    }
}
