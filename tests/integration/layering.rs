//! The workspace's structure, checked from its sources and manifests: the pure crates' dependency
//! trees hold no burn, Zenoh or tokio, and no two sibling modules of a crate import each other
//! (directly or around a loop). A child may use its parent's items; siblings import one way.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use integration::workspace_path;

/// A module's path inside its crate (`["synth", "geom"]`); the crate root is empty.
type ModPath = Vec<String>;

/// Every `.rs` file under `src` by its module path.
fn modules(src: &Path) -> BTreeMap<ModPath, PathBuf> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read a source folder") {
            let path = entry.expect("a folder entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let rel = path.strip_prefix(src).expect("under src").with_extension("");
                let mut parts: ModPath =
                    rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
                if matches!(parts.last().map(String::as_str), Some("lib" | "main" | "mod")) {
                    parts.pop();
                }
                out.insert(parts, path);
            }
        }
    }
    out
}

/// The code of a file without its comments and its `#[cfg(test)] mod tests { … }` block: tests
/// may reach across layers, the code they test may not.
fn code_of(text: &str) -> String {
    let text = text.split("#[cfg(test)]\nmod tests {").next().unwrap_or_default();
    text.lines().map(|l| l.split("//").next().unwrap_or_default()).collect::<Vec<_>>().join("\n")
}

/// Every path that starts with `crate` or `super` in `code`, use trees expanded
/// (`super::{a, b::{c}}` gives `super::a` and `super::b::c`).
fn paths(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let bytes: Vec<char> = code.chars().collect();
    let mut i = 0;
    while i < bytes.len() {
        let starts_word = i == 0 || !(bytes[i - 1].is_alphanumeric() || bytes[i - 1] == '_');
        let rest: String = bytes[i..bytes.len().min(i + 7)].iter().collect();
        if starts_word && (rest.starts_with("crate::") || rest.starts_with("super:")) {
            let (path, next) = read_tree(&bytes, i);
            out.extend(path);
            i = next;
        } else {
            i += 1;
        }
    }
    out
}

/// Reads a path or use tree starting at `i`; returns the expanded paths and where it ended.
fn read_tree(s: &[char], mut i: usize) -> (Vec<Vec<String>>, usize) {
    let mut prefix = Vec::new();
    loop {
        let start = i;
        while i < s.len() && (s[i].is_alphanumeric() || s[i] == '_') {
            i += 1;
        }
        if i > start {
            prefix.push(s[start..i].iter().collect::<String>());
        }
        if i + 1 < s.len() && s[i] == ':' && s[i + 1] == ':' {
            i += 2;
            if i < s.len() && s[i] == '{' {
                let mut all = Vec::new();
                i += 1;
                loop {
                    while i < s.len() && (s[i].is_whitespace() || s[i] == ',') {
                        i += 1;
                    }
                    if i >= s.len() || s[i] == '}' {
                        return (all, i + 1);
                    }
                    let (inner, next) = read_tree(s, i);
                    for p in inner {
                        all.push(prefix.iter().cloned().chain(p).collect());
                    }
                    // Skip an `as name` or a `*` up to the next item.
                    i = next;
                    while i < s.len() && s[i] != ',' && s[i] != '}' && s[i] != '{' {
                        i += 1;
                    }
                }
            }
            continue;
        }
        let path = prefix.into_iter().filter(|p| p != "self").collect();
        return (vec![path], i.max(start + 1));
    }
}

/// The module a path names (its longest prefix that is a module), seen from module `from`.
fn target(from: &ModPath, path: &[String], known: &BTreeSet<ModPath>) -> ModPath {
    let mut parts = path.iter().peekable();
    let mut at: ModPath = match parts.next().map(String::as_str) {
        Some("crate") => Vec::new(),
        _ => from[..from.len().saturating_sub(1)].to_vec(), // `super`
    };
    while parts.peek().is_some_and(|p| p.as_str() == "super") {
        at.pop();
        parts.next();
    }
    for p in parts {
        let mut next = at.clone();
        next.push(p.clone());
        if !known.contains(&next) {
            break;
        }
        at = next;
    }
    at
}

/// The loops among sibling modules of the crate at `src`: each as the modules on it.
fn import_loops(src: &Path) -> Vec<Vec<String>> {
    let mods = modules(src);
    let known: BTreeSet<ModPath> = mods.keys().cloned().collect();
    let mut edges: BTreeMap<ModPath, BTreeSet<ModPath>> = BTreeMap::new();
    for (m, file) in &mods {
        let name = file.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name == "tests.rs" || name.ends_with("_tests.rs") {
            continue;
        }
        let code = code_of(&std::fs::read_to_string(file).expect("read a source file"));
        for path in paths(&code) {
            let to = target(m, &path, &known);
            let common = m.iter().zip(&to).take_while(|(a, b)| a == b).count();
            // An edge between the two siblings (children of the common ancestor) that contain
            // the modules; a module using its own ancestor is no edge.
            if common < m.len() && common < to.len() {
                edges.entry(m[..=common].to_vec()).or_default().insert(to[..=common].to_vec());
            }
        }
    }
    // A loop exists where a module reaches itself; report each strongly connected group once.
    let reach = |from: &ModPath| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.clone()];
        while let Some(m) = todo.pop() {
            for n in edges.get(&m).into_iter().flatten() {
                if seen.insert(n.clone()) {
                    todo.push(n.clone());
                }
            }
        }
        seen
    };
    let mut loops: BTreeSet<Vec<String>> = BTreeSet::new();
    for m in edges.keys() {
        let from_m = reach(m);
        if from_m.contains(m) {
            let group: Vec<String> =
                from_m.iter().filter(|n| reach(n).contains(m)).map(|n| n.join("::")).collect();
            loops.insert(group);
        }
    }
    loops.into_iter().collect()
}

const CRATES: [&str; 7] =
    ["protocol", "spec", "lidar", "plot", "trainer", "evaluator", "coordinator"];

#[test]
fn no_two_sibling_modules_import_each_other() {
    for krate in CRATES {
        let loops = import_loops(&workspace_path!(krate).join("src"));
        assert!(loops.is_empty(), "{krate}: modules that import each other: {loops:?}");
    }
}

/// The checker itself finds loops: a two-module loop, one through a use tree, and one around
/// three modules, but not a child's use of its parent.
#[test]
fn the_loop_checker_sees_loops() {
    let dir = tempfile::tempdir().expect("temp dir");
    let src = dir.path();
    let write = |name: &str, text: &str| {
        let path = src.join(name);
        std::fs::create_dir_all(path.parent().expect("a parent")).expect("mkdir");
        std::fs::write(path, text).expect("write");
    };
    write("lib.rs", "pub mod a;\npub mod b;\npub mod c;\npub mod d;\npub struct Root;\n");
    write("a.rs", "use crate::b::X;\nuse crate::Root;\n");
    write("b.rs", "use super::{c, a::{self, Y}};\n");
    write("c.rs", "pub fn f() { crate::d::g() }\n");
    write("d/mod.rs", "pub mod e;\npub fn g() {}\n");
    write("d/e.rs", "use super::g;\n#[cfg(test)]\nmod tests {\n    use crate::a::Z;\n}\n");
    assert_eq!(import_loops(src), vec![vec!["a".to_string(), "b".to_string()]]);
    write("d/e.rs", "use crate::c::f;\n");
    assert_eq!(
        import_loops(src),
        vec![vec!["a".to_string(), "b".to_string()], vec!["c".to_string(), "d".to_string()]]
    );
}

/// `cargo tree` of one crate's normal dependencies, one package name a line.
fn dependency_names(args: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--locked", "--offline", "-e", "normal", "--prefix", "none"])
        .args(["--format", "{p}"])
        .args(args)
        .current_dir(workspace_path!(""))
        .output()
        .expect("run cargo tree");
    assert!(out.status.success(), "cargo tree {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

#[test]
fn the_pure_crates_build_neither_burn_nor_zenoh_nor_tokio() {
    for args in [
        &["-p", "lidar"][..],
        &["-p", "spec"],
        &["-p", "plot"],
        &["-p", "protocol", "--no-default-features"],
    ] {
        let names = dependency_names(args);
        let heavy: Vec<&String> = names
            .iter()
            .filter(|n| n.starts_with("burn") || n.starts_with("zenoh") || *n == "tokio")
            .collect();
        assert!(heavy.is_empty(), "{args:?} depends on {heavy:?}");
        assert!(names.len() > 3, "{args:?}: cargo tree listed {names:?}");
    }
    // And the check can fail: the trainer has all three.
    let trainer = dependency_names(&["-p", "trainer"]);
    for heavy in ["burn", "zenoh", "tokio"] {
        assert!(trainer.contains(heavy), "trainer's tree lacks {heavy}");
    }
}
