//! The code a peer runs, as its hello says and every attempt records: `sweep VERSION (git
//! COMMIT[+dirty]) DEVICE@HOST`. The part up to the closing parenthesis names the code; a
//! finished run whose training attempt ran other code than this build is *stale*.

/// This build's code: crate version and git commit, `+dirty` when tracked files differed from it.
#[must_use]
pub fn code() -> String {
    let dirty = if env!("SWEEP_GIT_DIRTY") == "true" { "+dirty" } else { "" };
    format!("sweep {} (git {}{dirty})", env!("CARGO_PKG_VERSION"), env!("SWEEP_GIT_COMMIT"))
}

/// What a peer on `device` (its `--device` spelling) sends as its software: this build's code,
/// the device and the host, at most `max` bytes (the host is shortened first).
#[must_use]
pub fn software(device: &str, max: usize) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown-host".into());
    let mut text = format!("{} {device}@{host}", code());
    while text.len() > max {
        text.pop();
    }
    text
}

/// The code part of a software string (all of it when it has no parenthesis: peers of builds
/// before provenance sent `sweep VERSION`).
#[must_use]
pub fn code_of(software: &str) -> &str {
    software.find(')').map_or(software, |end| &software[..=end])
}

/// Trained runs by the code that trained them, and how many of them are stale.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TrainedBy {
    /// Runs per code (the code part of their training attempt's software).
    pub by_code: std::collections::BTreeMap<String, usize>,
    /// Runs trained by other code than `current`.
    pub stale: usize,
    /// This build's code.
    pub current: String,
}

impl TrainedBy {
    /// Counts `software` (one per trained run) against the code `current`.
    pub fn count<'a>(software: impl IntoIterator<Item = &'a String>, current: &str) -> TrainedBy {
        let mut out = TrainedBy { current: current.to_owned(), ..TrainedBy::default() };
        for s in software {
            let code = code_of(s);
            *out.by_code.entry(code.to_owned()).or_default() += 1;
            out.stale += usize::from(code != current);
        }
        out
    }

    /// The report's sentence on it; `None` when no run recorded its code.
    #[must_use]
    pub fn note(&self) -> Option<String> {
        if self.by_code.is_empty() {
            return None;
        }
        let parts: Vec<String> = self
            .by_code
            .iter()
            .map(|(code, n)| {
                let mark = if *code == self.current { ", this build" } else { ", stale" };
                format!("{n} run(s) by {code}{mark}")
            })
            .collect();
        let mut text = format!("Trained by: {}.", parts.join("; "));
        if self.stale > 0 {
            text.push_str(&format!(
                " {} run(s) were trained by other code than this build ({}); their scores are \
                 shown as they were.",
                self.stale, self.current
            ));
        }
        Some(text)
    }
}

/// Which finished runs `sweep run --rerun` trains again.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rerun {
    /// Trained by other code than this build (or by a build that did not record its code).
    Stale,
    /// Given up on.
    Failed,
    /// Every run with a result.
    All,
}

impl Rerun {
    /// The name on the command line and in the store's history.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Rerun::Stale => "stale",
            Rerun::Failed => "failed",
            Rerun::All => "all",
        }
    }
}

/// A run as [`to_rerun`] sees it: its id, stored status and its training attempt's software.
pub type RunResult<'a> = (crate::scheduler::RunStatus, Option<&'a str>);

/// Whether a run in this state is to be trained again under `rerun` (`None`: it was named by
/// `--only`, so any result of it is). Runs with no result (pending) or whose training a
/// restarted coordinator resumes (training) never are.
#[must_use]
pub fn to_rerun(run: RunResult<'_>, rerun: Option<Rerun>, current: &str) -> bool {
    use crate::scheduler::RunStatus::{Done, Evaluating, Failed, Pending, Trained, Training};
    let (status, software) = run;
    match (rerun, status) {
        (_, Pending | Training) => false,
        (None | Some(Rerun::All), _) => true,
        (Some(Rerun::Failed), s) => s == Failed,
        (Some(Rerun::Stale), Trained | Evaluating | Done) => software.map(code_of) != Some(current),
        (Some(Rerun::Stale), Failed) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_code_part_is_what_is_compared() {
        let mine = code();
        assert!(mine.starts_with(&format!("sweep {} (git ", env!("CARGO_PKG_VERSION"))), "{mine}");
        assert!(mine.ends_with(')'));
        let sent = software("cpu", 128);
        assert!(sent.starts_with(&format!("{mine} cpu@")), "{sent}");
        assert_eq!(code_of(&sent), mine);
        assert_eq!(code_of("sweep 0.1.0"), "sweep 0.1.0");
        assert_eq!(
            code_of("sweep 0.1.0 (git 0123456789ab+dirty) gpu:0@node7"),
            "sweep 0.1.0 (git 0123456789ab+dirty)"
        );
        assert!(software("cpu", 20).len() <= 20);
    }

    #[test]
    fn runs_of_other_code_are_counted_stale() {
        let mine = "sweep 0.1.0 (git aaaaaaaaaaaa)";
        let runs: Vec<String> = vec![
            format!("{mine} cpu@a"),
            format!("{mine} gpu:0@b"),
            "sweep 0.1.0 (git bbbbbbbbbbbb+dirty) cpu@a".into(),
        ];
        let t = TrainedBy::count(&runs, mine);
        assert_eq!(t.stale, 1);
        assert_eq!(t.by_code[mine], 2, "device and host are not the code");
        assert_eq!(
            t.note().unwrap(),
            "Trained by: 2 run(s) by sweep 0.1.0 (git aaaaaaaaaaaa), this build; 1 run(s) by \
             sweep 0.1.0 (git bbbbbbbbbbbb+dirty), stale. 1 run(s) were trained by other code \
             than this build (sweep 0.1.0 (git aaaaaaaaaaaa)); their scores are shown as they were."
        );
        assert_eq!(TrainedBy::count(&Vec::new(), mine).note(), None);
    }

    #[test]
    fn rerun_picks_runs_by_state_and_code() {
        use crate::scheduler::RunStatus::{Done, Evaluating, Failed, Pending, Trained, Training};
        let now = "sweep 0.1.0 (git aaaaaaaaaaaa)";
        let this = Some("sweep 0.1.0 (git aaaaaaaaaaaa) cpu@host");
        let other = Some("sweep 0.1.0 (git bbbbbbbbbbbb) cpu@host");
        let stale = Some(Rerun::Stale);
        assert!(!to_rerun((Done, this), stale, now));
        assert!(to_rerun((Done, other), stale, now));
        assert!(to_rerun((Evaluating, other), stale, now));
        assert!(to_rerun((Trained, None), stale, now), "no recorded code is not this build's");
        assert!(!to_rerun((Failed, other), stale, now), "a failed run has no result to be stale");
        assert!(to_rerun((Failed, this), Some(Rerun::Failed), now));
        assert!(!to_rerun((Done, other), Some(Rerun::Failed), now));
        assert!(to_rerun((Done, this), Some(Rerun::All), now));
        assert!(to_rerun((Failed, this), None, now), "--only alone: any result");
        for status in [Pending, Training] {
            for rerun in [None, Some(Rerun::All), stale, Some(Rerun::Failed)] {
                assert!(!to_rerun((status, other), rerun, now), "{status:?} {rerun:?}");
            }
        }
    }
}
