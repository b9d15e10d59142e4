//! A run's identity: a UUID v5 of its canonical resolved config. The canonical text is one
//! `key=value` line per field in a fixed order (profile, source, targets, every key of the
//! schema table in table order, seed), enum values by name, floats in their shortest round-trip
//! form (Rust's `Display` for `f64`: `0.1`, `0.0001`, `1`). Left out: the label (cosmetic) and the
//! real datasets' paths (where the data is, not which data it is). The first line names the
//! format version, so a change of the text's rules changes every id on purpose, never by accident.

use std::fmt::Write as _;

use protocol::run::{Domain, Profile, RunSpec};
use uuid::Uuid;

use super::schema::{KEYS, Values, values_of};

/// The namespace of run ids: `Uuid::new_v5(&Uuid::NAMESPACE_URL,
/// b"https://example.invalid/dglss-sweep/run")`, computed once and pinned here (a test checks it).
pub const RUN_NAMESPACE: Uuid = Uuid::from_u128(0x5f62_3aad_09b7_5086_a716_99fd_4f81_7294);

/// First line of the canonical text.
const VERSION_LINE: &str = "dglss-sweep run v1\n";

/// The lines of a run that do not come from the key table: version, profile, source, targets.
pub(crate) fn canonical_prefix(profile: Profile, source: &Domain, targets: &[Domain]) -> String {
    let mut out = String::from(VERSION_LINE);
    let targets: Vec<&str> = targets.iter().map(Domain::name).collect();
    let _ = write!(
        out,
        "profile={}\nsource={}\ntargets={}\n",
        profile.name(),
        source.name(),
        targets.join(",")
    );
    out
}

/// Appends the key lines and the seed line to `out` (which holds the prefix).
pub(crate) fn write_canonical_tail(values: &Values, seed: u64, out: &mut String) {
    for (def, &value) in KEYS.iter().zip(values.iter()) {
        out.push_str(def.name);
        out.push('=');
        def.write_value(value, out);
        out.push('\n');
    }
    let _ = writeln!(out, "seed={seed}");
}

/// The id of a canonical text.
pub(crate) fn id_of_text(text: &str) -> Uuid {
    Uuid::new_v5(&RUN_NAMESPACE, text.as_bytes())
}

/// The canonical text of a resolved run (see the module docs).
#[must_use]
pub fn canonical_text(spec: &RunSpec) -> String {
    let mut out = canonical_prefix(spec.profile, &spec.source, &spec.targets);
    write_canonical_tail(&values_of(spec), spec.seed, &mut out);
    out
}

/// The run's id: the same resolved config always gets the same id, on every machine.
#[must_use]
pub fn run_id(spec: &RunSpec) -> Uuid {
    id_of_text(&canonical_text(spec))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespace_is_the_documented_v5_name() {
        let derived =
            Uuid::new_v5(&Uuid::NAMESPACE_URL, b"https://example.invalid/dglss-sweep/run");
        assert_eq!(
            RUN_NAMESPACE,
            derived,
            "pin RUN_NAMESPACE to {derived:#x}",
            derived = derived.as_u128()
        );
    }
}
