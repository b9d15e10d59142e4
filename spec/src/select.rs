//! Picking runs of a sweep from the command line (`--only`, `sweep checkpoint export RUN`): by id
//! (a prefix of at least four hex digits, as `sweep expand` prints eight) or by label (every
//! seed of it), with a message that names what would have matched when nothing does.

use crate::Run;

/// The shortest id prefix taken as an id: shorter ones match too many runs to be meant.
pub const MIN_ID_PREFIX: usize = 4;

/// Runs of `runs` that `selector` names: those whose id starts with it (hyphens ignored, any
/// case), or else those whose label equals it. An error says why none matched and lists the
/// labels there are.
pub fn select<'a>(runs: &'a [Run], selector: &str) -> Result<Vec<&'a Run>, String> {
    let wanted = selector.trim();
    if wanted.is_empty() {
        return Err("an empty run selector: give a run id (from `sweep expand`) or a label".into());
    }
    let hex: String = wanted.chars().filter(|c| *c != '-').collect::<String>().to_lowercase();
    let is_hex = hex.len() >= MIN_ID_PREFIX && hex.chars().all(|c| c.is_ascii_hexdigit());
    if is_hex {
        let by_id: Vec<&Run> =
            runs.iter().filter(|r| r.id.simple().to_string().starts_with(&hex)).collect();
        if !by_id.is_empty() {
            return Ok(by_id);
        }
    }
    let by_label: Vec<&Run> = runs.iter().filter(|r| r.label == wanted).collect();
    if !by_label.is_empty() {
        return Ok(by_label);
    }
    let mut labels: Vec<&str> =
        runs.iter().map(|r| r.label.as_str()).filter(|l| !l.is_empty()).collect();
    labels.dedup();
    let close: Vec<&str> = labels
        .iter()
        .copied()
        .filter(|l| l.to_lowercase().contains(&wanted.to_lowercase()))
        .collect();
    let what = if is_hex { "no run id starts with it and no run" } else { "no run" };
    let hint = match (close.as_slice(), labels.len()) {
        ([], 0) => "the sweep's runs have no labels; use an id from `sweep expand`".to_string(),
        ([], _) => format!("labels are: {}", quote_all(&labels, 12)),
        (close, _) => format!("did you mean {}?", quote_all(close, 6)),
    };
    Err(format!("`{wanted}`: {what} has that label; {hint}"))
}

/// Exactly one run, for commands that act on one: several seeds of a label are listed by id.
pub fn select_one<'a>(runs: &'a [Run], selector: &str) -> Result<&'a Run, String> {
    let found = select(runs, selector)?;
    match found.as_slice() {
        [one] => Ok(one),
        many => Err(format!(
            "`{}` matches {} runs; give one of their ids: {}",
            selector.trim(),
            many.len(),
            many.iter()
                .map(|r| format!("{} (seed {})", short_id(r), r.spec.seed))
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

/// The eight hex digits `sweep expand` prints.
pub fn short_id(run: &Run) -> String {
    run.id.simple().to_string()[..8].to_string()
}

fn quote_all(items: &[&str], max: usize) -> String {
    let mut text: Vec<String> = items.iter().take(max).map(|l| format!("`{l}`")).collect();
    if items.len() > max {
        text.push(format!("and {} more", items.len() - max));
    }
    text.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    const SWEEP: &str = "
name: pick
profile: smoke
source: synthetic-kitti
targets: [synthetic-kitti]
axes:
  - cases:
      - {label: clean, noise.ratio: 0.0}
      - {label: noisy 50%, noise.ratio: 0.5}
seeds: [0, 1]
";

    fn runs() -> Vec<Run> {
        crate::parse(SWEEP).expect("parses").runs().collect()
    }

    #[test]
    fn a_label_selects_every_seed_and_an_id_prefix_one_run() {
        let runs = runs();
        assert_eq!(runs.len(), 4);
        let noisy = select(&runs, "noisy 50%").unwrap();
        assert_eq!(noisy.len(), 2);
        assert!(noisy.iter().all(|r| r.label == "noisy 50%"));
        let id = runs[1].id.hyphenated().to_string();
        for prefix in [&id[..4], &id[..8], &id[..], &id.to_uppercase()[..13]] {
            let got = select(&runs, prefix).unwrap();
            assert_eq!(got.len(), 1, "{prefix}");
            assert_eq!(got[0].id, runs[1].id, "{prefix}");
        }
        assert_eq!(select_one(&runs, &id[..8]).unwrap().id, runs[1].id);
    }

    #[test]
    fn nothing_or_too_much_matched_is_an_error_that_says_what_would_have() {
        let runs = runs();
        let e = select(&runs, "noisy").unwrap_err();
        assert!(e.contains("did you mean `noisy 50%`?"), "{e}");
        let e = select(&runs, "dirty").unwrap_err();
        assert!(e.contains("labels are: `clean`, `noisy 50%`"), "{e}");
        // Three hex digits are not an id prefix; a hex string no id starts with says so.
        assert!(select(&runs, "abc").unwrap_err().contains("no run has that label"));
        let unused = (0..16u32)
            .map(|d| format!("{d:x}{d:x}{d:x}{d:x}"))
            .find(|p| runs.iter().all(|r| !r.id.simple().to_string().starts_with(p)))
            .unwrap();
        assert!(select(&runs, &unused).unwrap_err().contains("no run id starts with it"));
        let e = select_one(&runs, "clean").unwrap_err();
        assert!(e.contains("matches 2 runs") && e.contains("(seed 1)"), "{e}");
        assert!(select(&runs, " ").unwrap_err().contains("empty"));
    }
}
