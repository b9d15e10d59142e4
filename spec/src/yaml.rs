//! A YAML document as a tree whose every node knows its line and column. Built from
//! `saphyr-parser`'s event stream rather than `saphyr`'s loader, because the loader drops or
//! rejects duplicate keys while we want to report each of them, with its position, next to every
//! other problem of the file. Scalars are resolved with `saphyr`'s YAML 1.2 core schema.
//!
//! This is not a general YAML library: one document per file, nesting capped, aliases expanded
//! under a node budget (no "billion laughs").

use std::borrow::Cow;
use std::collections::HashMap;

use saphyr::Scalar;
use saphyr_parser::{Event, Marker, Parser, ScalarStyle, ScanError, Span, Tag};

use super::diag::{Diagnostic, Pos};

/// Deeper nesting than this is an error (a sweep file needs about six levels).
const MAX_DEPTH: usize = 64;
/// Aliases may copy at most this many nodes in all.
const MAX_ALIAS_NODES: usize = 100_000;

/// One node with the position where its text starts.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Node {
    pub(crate) pos: Pos,
    pub(crate) kind: Kind,
}

/// What a node holds. Mapping entries keep file order and duplicates.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Kind {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Seq(Vec<Node>),
    Map(Vec<(Node, Node)>),
}

impl Node {
    /// How the node's type reads in an error message: "a string `abc`", "a list", ...
    pub(crate) fn describe(&self) -> String {
        match &self.kind {
            Kind::Null => "nothing (null)".to_owned(),
            Kind::Bool(b) => format!("the boolean `{b}`"),
            Kind::Int(i) => format!("the integer `{i}`"),
            Kind::Float(x) => format!("the number `{x}`"),
            Kind::Str(s) => format!("the string `{s}`"),
            Kind::Seq(_) => "a list".to_owned(),
            Kind::Map(_) => "a mapping".to_owned(),
        }
    }

    /// The number of nodes in this subtree.
    fn size(&self) -> usize {
        match &self.kind {
            Kind::Seq(items) => 1 + items.iter().map(Node::size).sum::<usize>(),
            Kind::Map(entries) => {
                1 + entries.iter().map(|(k, v)| k.size() + v.size()).sum::<usize>()
            }
            _ => 1,
        }
    }
}

/// The width in characters of each line of the text, to keep positions inside it: at the end of
/// a file without a final newline the scanner's marker sits on the line after the last one.
struct Lines(Vec<u32>);

impl Lines {
    fn of(text: &str) -> Self {
        Lines(
            text.split('\n')
                .map(|l| u32::try_from(l.chars().count()).unwrap_or(u32::MAX))
                .collect(),
        )
    }

    /// The marker's 1-based position, or the end of the text for a marker past it.
    fn pos(&self, marker: Marker) -> Pos {
        let line = u32::try_from(marker.line()).unwrap_or(u32::MAX).max(1);
        let col = u32::try_from(marker.col() + 1).unwrap_or(u32::MAX);
        match usize::try_from(line - 1).ok().and_then(|i| self.0.get(i)) {
            Some(&width) => Pos::new(line, col.min(width.saturating_add(1))),
            None => {
                let last = u32::try_from(self.0.len()).unwrap_or(u32::MAX);
                Pos::new(last, self.0.last().map_or(0, |w| w.saturating_add(1)).max(1))
            }
        }
    }
}

fn syntax_error(error: &ScanError, lines: &Lines) -> Diagnostic {
    let message = format!("YAML syntax error: {}", error.info());
    Diagnostic::error(lines.pos(*error.marker()), "", message)
}

enum Frame {
    Seq { pos: Pos, anchor: usize, items: Vec<Node> },
    Map { pos: Pos, anchor: usize, entries: Vec<(Node, Node)>, key: Option<Node> },
}

/// Parses one YAML document. Returns `Ok(None)` for a file with no content. The first syntax
/// error ends parsing: the parser cannot resynchronise after it.
pub(crate) fn parse(text: &str) -> Result<Option<Node>, Diagnostic> {
    let mut parser = Parser::new_from_str(text);
    let lines = Lines::of(text);
    let mut stack: Vec<Frame> = Vec::new();
    let mut anchors: HashMap<usize, Node> = HashMap::new();
    let mut alias_budget = MAX_ALIAS_NODES;
    let mut root: Option<Node> = None;
    let mut documents = 0usize;

    while let Some(event) = parser.next_event() {
        let (event, span): (Event<'_>, Span) = event.map_err(|e| syntax_error(&e, &lines))?;
        let pos = lines.pos(span.start);
        let done = match event {
            Event::StreamStart | Event::StreamEnd | Event::DocumentEnd | Event::Nothing => None,
            Event::DocumentStart(_) => {
                documents += 1;
                if documents > 1 {
                    return Err(Diagnostic::error(
                        pos,
                        "",
                        "a sweep file holds one YAML document, but a second one starts here",
                    ));
                }
                None
            }
            Event::SequenceStart(anchor, _) | Event::MappingStart(anchor, _) => {
                if stack.len() >= MAX_DEPTH {
                    return Err(Diagnostic::error(
                        pos,
                        "",
                        format!("nesting deeper than {MAX_DEPTH} levels"),
                    ));
                }
                stack.push(if matches!(event, Event::SequenceStart(..)) {
                    Frame::Seq { pos, anchor, items: Vec::new() }
                } else {
                    Frame::Map { pos, anchor, entries: Vec::new(), key: None }
                });
                None
            }
            Event::SequenceEnd | Event::MappingEnd => match stack.pop() {
                Some(Frame::Seq { pos, anchor, items }) => {
                    Some((Node { pos, kind: Kind::Seq(items) }, anchor))
                }
                Some(Frame::Map { pos, anchor, entries, .. }) => {
                    Some((Node { pos, kind: Kind::Map(entries) }, anchor))
                }
                None => None,
            },
            Event::Scalar(value, style, anchor, tag) => {
                Some((Node { pos, kind: scalar(value, style, tag.as_ref(), pos)? }, anchor))
            }
            Event::Alias(id) => {
                let Some(target) = anchors.get(&id) else {
                    return Err(Diagnostic::error(pos, "", "alias to an unknown anchor"));
                };
                let size = target.size();
                if size > alias_budget {
                    return Err(Diagnostic::error(
                        pos,
                        "",
                        format!("aliases expand to more than {MAX_ALIAS_NODES} nodes"),
                    ));
                }
                alias_budget -= size;
                Some((Node { pos, ..target.clone() }, 0))
            }
        };
        let Some((node, anchor)) = done else { continue };
        // Anchor ids start at 1; 0 means "no anchor".
        if anchor != 0 {
            anchors.insert(anchor, node.clone());
        }
        match stack.last_mut() {
            Some(Frame::Seq { items, .. }) => items.push(node),
            Some(Frame::Map { entries, key, .. }) => match key.take() {
                Some(k) => entries.push((k, node)),
                None => *key = Some(node),
            },
            None => root = Some(node),
        }
    }
    Ok(root.filter(|node| node.kind != Kind::Null))
}

/// Resolves a scalar by the YAML 1.2 core schema: quoted text is a string, plain text may be
/// null, a boolean, an integer or a float. A core-schema tag that does not fit is an error.
fn scalar(
    value: Cow<'_, str>,
    style: ScalarStyle,
    tag: Option<&Cow<'_, Tag>>,
    pos: Pos,
) -> Result<Kind, Diagnostic> {
    let text = value.to_string();
    match Scalar::parse_from_cow_and_metadata(value, style, tag) {
        Some(Scalar::Null) => Ok(Kind::Null),
        Some(Scalar::Boolean(b)) => Ok(Kind::Bool(b)),
        Some(Scalar::Integer(i)) => Ok(Kind::Int(i)),
        Some(Scalar::FloatingPoint(x)) => Ok(Kind::Float(x.into_inner())),
        Some(Scalar::String(s)) => Ok(Kind::Str(s.into_owned())),
        None => {
            let tag = tag.map(|t| format!("!!{}", t.suffix)).unwrap_or_default();
            Err(Diagnostic::error(pos, "", format!("`{text}` does not match its tag {tag}")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(line: u32, col: u32, kind: Kind) -> Node {
        Node { pos: Pos::new(line, col), kind }
    }

    fn s(text: &str) -> Kind {
        Kind::Str(text.to_owned())
    }

    #[test]
    fn nodes_carry_one_based_positions_and_keep_duplicate_keys() {
        let text = "a: 1\nb:\n  - x\n  - 'y'\na: [2.5, true, ~]\n";
        let root = parse(text).unwrap().unwrap();
        let expected = at(
            1,
            1,
            Kind::Map(vec![
                (at(1, 1, s("a")), at(1, 4, Kind::Int(1))),
                (at(2, 1, s("b")), at(3, 3, Kind::Seq(vec![at(3, 5, s("x")), at(4, 5, s("y"))]))),
                (
                    at(5, 1, s("a")),
                    at(
                        5,
                        4,
                        Kind::Seq(vec![
                            at(5, 5, Kind::Float(2.5)),
                            at(5, 10, Kind::Bool(true)),
                            at(5, 16, Kind::Null),
                        ]),
                    ),
                ),
            ]),
        );
        assert_eq!(root, expected);
    }

    #[test]
    fn quoted_numbers_stay_strings_and_tags_are_checked() {
        let root = parse("x: '0.1'\ny: !!float 1\n").unwrap().unwrap();
        let Kind::Map(entries) = root.kind else { panic!("not a map") };
        assert_eq!(entries[0].1.kind, s("0.1"));
        assert_eq!(entries[1].1.kind, Kind::Float(1.0));
        let error = parse("x: !!int abc\n").unwrap_err();
        assert_eq!(error.to_string(), "1:4: `abc` does not match its tag !!int");
    }

    #[test]
    fn syntax_errors_have_positions() {
        let error = parse("a: [1, 2\nb: 3\n").unwrap_err();
        assert!(error.message.starts_with("YAML syntax error: "), "{error}");
        assert_eq!(error.pos.line, 2);
        let error = parse("a: 1\n b: 2\n").unwrap_err();
        assert_eq!(error.pos, Pos::new(2, 3), "{error}");
        // Found by the fuzzer: at the end of a file without a final newline the scanner points
        // at the line after the last one; the position is the end of the text instead.
        let error = parse("a: b\nc: {d: e").unwrap_err();
        assert_eq!(error.pos, Pos::new(2, 9), "{error}");
        let error = parse("a: b\nc: [d").unwrap_err();
        assert_eq!(error.pos, Pos::new(2, 6), "{error}");
    }

    #[test]
    fn empty_files_and_second_documents() {
        assert_eq!(parse("").unwrap(), None);
        assert_eq!(parse("# only a comment\n").unwrap(), None);
        let error = parse("a: 1\n---\nb: 2\n").unwrap_err();
        assert_eq!(error.pos, Pos::new(2, 1));
        assert!(error.message.contains("second"), "{error}");
    }

    #[test]
    fn aliases_copy_their_anchor_but_not_without_limit() {
        let root = parse("a: &x {k: 1}\nb: *x\n").unwrap().unwrap();
        let Kind::Map(entries) = root.kind else { panic!("not a map") };
        assert_eq!(entries[1].1.pos, Pos::new(2, 4));
        assert_eq!(entries[1].1.kind, entries[0].1.kind);
        // Nine levels of ten-fold aliases would be 10^9 nodes.
        let mut text = String::from("l0: &l0 [0,0,0,0,0,0,0,0,0,0]\n");
        for i in 1..9 {
            let p = i - 1;
            text.push_str(&format!(
                "l{i}: &l{i} [*l{p},*l{p},*l{p},*l{p},*l{p},*l{p},*l{p},*l{p},*l{p},*l{p}]\n"
            ));
        }
        let error = parse(&text).unwrap_err();
        assert!(error.message.contains("aliases expand"), "{error}");
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let text = format!("{}{}", "[".repeat(100), "]".repeat(100));
        let error = parse(&text).unwrap_err();
        assert_eq!(error.to_string(), "1:65: nesting deeper than 64 levels");
        // Far deeper, the parser's own limit stops it first.
        let text = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
        let error = parse(&text).unwrap_err();
        assert_eq!(error.to_string(), "1:256: YAML syntax error: recursion limit exceeded");
    }
}
