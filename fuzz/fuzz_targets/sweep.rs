//! The sweep parser on arbitrary bytes (UTF-8 or not, as `sweep validate` reads a file): parsing
//! never panics; every problem has a position inside
//! the file (1-based line and column, the column at most one past the end of its line); a file
//! that parses expands without panicking and its runs can be resolved one by one.

#![no_main]

use libfuzzer_sys::fuzz_target;
use spec::{Diagnostic, run_id};

/// Runs resolved per input: enough to reach overrides and every axis, few enough to stay fast.
const RUNS_CHECKED: u64 = 64;

fn check_position(text: &str, d: &Diagnostic) {
    let lines: Vec<&str> = text.split('\n').collect();
    let line = d.pos.line as usize;
    assert!(line >= 1 && d.pos.col >= 1, "position {} of `{d}` is not 1-based", d.pos);
    assert!(line <= lines.len(), "`{d}`: line {line} past the end ({} lines)", lines.len());
    let width = lines[line - 1].chars().count() + 1;
    assert!(d.pos.col as usize <= width, "`{d}`: column past the end of line {line} ({width})");
    assert!(!d.message.is_empty(), "a diagnostic without a message at {}", d.pos);
}

fuzz_target!(|bytes: &[u8]| {
    // Positions before the first bad byte are the same in the lossy text.
    let text = String::from_utf8_lossy(bytes);
    match spec::parse_bytes(bytes) {
        Err(diagnostics) => {
            assert!(
                diagnostics.iter().any(Diagnostic::is_error),
                "a refused file without an error: {diagnostics:?}"
            );
            for d in &diagnostics {
                check_position(&text, d);
            }
        }
        Ok(sweep) => {
            for d in sweep.notes() {
                check_position(&text, d);
            }
            assert!(!sweep.is_empty(), "a parsed sweep without runs");
            let mut seen = 0;
            for run in sweep.runs().take(RUNS_CHECKED as usize) {
                // The id is a function of the resolved config alone.
                assert_eq!(
                    run.id,
                    run_id(&run.spec),
                    "run {} has an id of another config",
                    run.index
                );
                seen += 1;
            }
            assert_eq!(seen, sweep.len().min(RUNS_CHECKED));
            // The last grid point too: the mixed-radix decoding at its largest index.
            assert!(sweep.point(sweep.grid_len() - 1).is_some());
            assert!(sweep.point(sweep.grid_len()).is_none());
        }
    }
});
