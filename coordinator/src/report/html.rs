//! The report as one self-contained HTML page: a title, a table of contents, then sections of
//! tables (with captions and notes), inline SVG charts, PNG pictures as `data:` URIs and notes.
//!
//! The page reads offline and printed: the CSS is inline, nothing is fetched (no external URL
//! appears anywhere, not even the SVG namespace, which inline SVG in HTML does not need), and
//! the markup is well-formed XML as well as HTML, so a plain XML check can vouch for it. Every
//! text is escaped; the SVG blocks are inserted as they are and must come from
//! [`super::plot`] (or another trusted writer).
//!
//! This module lays out what it is given; the numbers come from the report's tables.

use std::fmt::Write as _;

use super::plot::escape_xml;

/// The whole page.
#[derive(Clone, Debug, PartialEq)]
pub struct Page {
    /// The `<title>` and the heading at the top.
    pub title: String,
    /// A line under the title (the sweep, the date); empty draws none.
    pub subtitle: String,
    /// In order; each gets an entry in the table of contents.
    pub sections: Vec<Section>,
}

/// A numbered section of the page.
#[derive(Clone, Debug, PartialEq)]
pub struct Section {
    /// The section's heading and its table-of-contents entry.
    pub heading: String,
    /// The section's content, in order.
    pub blocks: Vec<Block>,
}

/// One piece of a section.
#[derive(Clone, Debug, PartialEq)]
pub enum Block {
    /// A table: rows shorter than the header are padded with empty cells.
    Table {
        /// Shown above the table, numbered.
        caption: String,
        /// The column names.
        header: Vec<String>,
        /// The cells, row by row.
        rows: Vec<Vec<String>>,
        /// Lines under the table (sources, what ± means).
        notes: Vec<String>,
    },
    /// An SVG chart, inlined.
    Svg {
        /// Shown under the chart, numbered.
        caption: String,
        /// A whole `<svg>` document, such as [`super::plot::line_svg`] writes.
        svg: String,
    },
    /// A PNG picture, embedded as a `data:` URI.
    Png {
        /// Shown under the picture, numbered, and the picture's alternative text.
        caption: String,
        /// The PNG file's bytes.
        png: Vec<u8>,
    },
    /// A paragraph of text.
    Note(String),
}

/// Standard base64 (RFC 4648, with padding) of `bytes`.
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], chunk.get(1).copied().unwrap_or(0), chunk.get(2).copied().unwrap_or(0)];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(char::from(ALPHABET[(n >> (18 - 6 * k) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The width and height in a PNG's header, when `png` starts like a PNG file.
pub fn png_size(png: &[u8]) -> Option<(u32, u32)> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n'];
    if png.len() < 24 || png[..8] != SIGNATURE || &png[12..16] != b"IHDR" {
        return None;
    }
    let be = |i: usize| u32::from_be_bytes([png[i], png[i + 1], png[i + 2], png[i + 3]]);
    Some((be(16), be(20)))
}

/// The id of section `s` (from 1) and of block `b` (from 1) in it.
fn section_id(s: usize) -> String {
    format!("sec-{s}")
}

fn block_id(s: usize, b: usize) -> String {
    format!("sec-{s}-{b}")
}

/// Whether a cell reads as a number (`0.52`, `-3`, `41.2 ± 0.3`, `+1.5`), so it aligns right.
fn numeric(cell: &str) -> bool {
    let t = cell.trim();
    let mut chars = t.chars();
    let first = chars.next();
    let lead = matches!(first, Some('0'..='9' | '.'))
        || (matches!(first, Some('-' | '+' | '−'))
            && chars.next().is_some_and(|c| c.is_ascii_digit() || c == '.'));
    lead && t.chars().all(|c| c.is_ascii_digit() || " .,+-−±%()eE".contains(c))
}

/// What a block contributes to the table of contents, with its kind's running number.
fn entry(block: &Block, tables: &mut usize, figures: &mut usize) -> Option<String> {
    match block {
        Block::Table { caption, .. } => {
            *tables += 1;
            Some(format!("Table {tables}. {caption}"))
        }
        Block::Svg { caption, .. } | Block::Png { caption, .. } => {
            *figures += 1;
            Some(format!("Figure {figures}. {caption}"))
        }
        Block::Note(_) => None,
    }
}

/// Inline SVG in HTML needs no namespace; dropping it keeps the page free of any URL.
fn inline_svg(svg: &str) -> String {
    let svg = svg.trim();
    let svg = match svg.strip_prefix("<?xml") {
        Some(rest) => rest.split_once("?>").map_or(rest, |(_, body)| body).trim_start(),
        None => svg,
    };
    svg.replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1)
}

const CSS: &str = "
:root { color-scheme: light; }
body { font-family: system-ui, -apple-system, 'Segoe UI', 'DejaVu Sans', sans-serif; color: #222;
  background: #fff; max-width: 1000px; margin: 0 auto; padding: 1.5em; line-height: 1.45; }
h1 { font-size: 1.7em; margin: 0 0 0.2em; }
h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
.subtitle { color: #555; margin: 0 0 1em; }
nav.toc { background: #f6f6f6; border: 1px solid #ddd; padding: 0.6em 1.2em; }
nav.toc h2 { margin: 0.2em 0; border: none; font-size: 1.1em; }
nav.toc ol { margin: 0.2em 0; }
nav.toc ol ol { list-style: none; padding-left: 1em; font-size: 0.92em; }
a { color: #0060a0; }
figure { margin: 1.2em 0; }
figcaption, caption { font-size: 0.95em; color: #333; text-align: left; padding: 0.3em 0; }
caption { caption-side: top; font-weight: 600; }
table { border-collapse: collapse; font-size: 0.92em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; }
th { background: #eee; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tbody tr:nth-child(even) { background: #fafafa; }
.table-wrap { overflow-x: auto; }
ul.notes { font-size: 0.88em; color: #444; margin: 0.3em 0 0; padding-left: 1.2em; }
.chart svg, figure img { max-width: 100%; height: auto; display: block; }
p.note { color: #333; }
footer { margin-top: 3em; font-size: 0.85em; color: #666; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav.toc { background: none; }
  a { color: inherit; text-decoration: none; }
  figure, table, .table-wrap { break-inside: avoid; page-break-inside: avoid; }
  h2 { break-after: avoid; page-break-after: avoid; }
  .table-wrap { overflow: visible; }
  tbody tr:nth-child(even) { background: none; }
}
";

/// The page as one HTML document.
pub fn render(page: &Page) -> String {
    let mut out = String::new();
    let title = escape_xml(&page.title);
    // Writing to a String cannot fail.
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"/>\n\
         <title>{title}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<header>\n<h1>{title}</h1>\n"
    );
    if !page.subtitle.is_empty() {
        let _ = writeln!(out, "<p class=\"subtitle\">{}</p>", escape_xml(&page.subtitle));
    }
    out.push_str("</header>\n");
    toc(&mut out, page);
    out.push_str("<main>\n");
    if page.sections.is_empty() {
        out.push_str("<p class=\"note\">This report has no sections.</p>\n");
    }
    let (mut tables, mut figures) = (0, 0);
    for (s, section) in page.sections.iter().enumerate() {
        let s = s + 1;
        let _ = writeln!(
            out,
            "<section id=\"{}\">\n<h2>{s}. {}</h2>",
            section_id(s),
            escape_xml(&section.heading)
        );
        for (b, block) in section.blocks.iter().enumerate() {
            let id = block_id(s, b + 1);
            let label = entry(block, &mut tables, &mut figures);
            write_block(&mut out, block, &id, label.as_deref().unwrap_or_default());
        }
        out.push_str("</section>\n");
    }
    out.push_str(
        "</main>\n<footer>Written by sweep. This page is self-contained: it loads nothing \
         from elsewhere.</footer>\n</body>\n</html>\n",
    );
    out
}

/// The table of contents: the sections, and under each its tables and figures.
fn toc(out: &mut String, page: &Page) {
    if page.sections.is_empty() {
        return;
    }
    out.push_str("<nav class=\"toc\">\n<h2>Contents</h2>\n<ol>\n");
    let (mut tables, mut figures) = (0, 0);
    for (s, section) in page.sections.iter().enumerate() {
        let s = s + 1;
        let _ =
            write!(out, "<li><a href=\"#{}\">{}</a>", section_id(s), escape_xml(&section.heading));
        let entries: Vec<(usize, String)> = section
            .blocks
            .iter()
            .enumerate()
            .filter_map(|(b, block)| Some((b + 1, entry(block, &mut tables, &mut figures)?)))
            .collect();
        if !entries.is_empty() {
            out.push_str("\n<ol>\n");
            for (b, label) in entries {
                let _ = writeln!(
                    out,
                    "<li><a href=\"#{}\">{}</a></li>",
                    block_id(s, b),
                    escape_xml(&label)
                );
            }
            out.push_str("</ol>\n");
        }
        out.push_str("</li>\n");
    }
    out.push_str("</ol>\n</nav>\n");
}

fn write_block(out: &mut String, block: &Block, id: &str, label: &str) {
    match block {
        Block::Table { header, rows, notes, .. } => {
            let _ = writeln!(
                out,
                "<figure class=\"table-wrap\" id=\"{id}\">\n<table>\n<caption>{}</caption>",
                escape_xml(label)
            );
            if !header.is_empty() {
                out.push_str("<thead><tr>");
                for h in header {
                    let _ = write!(out, "<th scope=\"col\">{}</th>", escape_xml(h));
                }
                out.push_str("</tr></thead>\n");
            }
            out.push_str("<tbody>\n");
            for row in rows {
                out.push_str("<tr>");
                let width = row.len().max(header.len());
                for k in 0..width {
                    let cell = row.get(k).map_or("", String::as_str);
                    let class = if numeric(cell) { " class=\"num\"" } else { "" };
                    let _ = write!(out, "<td{class}>{}</td>", escape_xml(cell));
                }
                out.push_str("</tr>\n");
            }
            out.push_str("</tbody>\n</table>\n");
            if !notes.is_empty() {
                out.push_str("<ul class=\"notes\">\n");
                for n in notes {
                    let _ = writeln!(out, "<li>{}</li>", escape_xml(n));
                }
                out.push_str("</ul>\n");
            }
            out.push_str("</figure>\n");
        }
        Block::Svg { svg, .. } => {
            let _ = writeln!(
                out,
                "<figure id=\"{id}\">\n<div class=\"chart\">\n{}\n</div>\n<figcaption>{}</figcaption>\n</figure>",
                inline_svg(svg),
                escape_xml(label)
            );
        }
        Block::Png { caption, png } => {
            let size = png_size(png)
                .map(|(w, h)| format!(" width=\"{w}\" height=\"{h}\""))
                .unwrap_or_default();
            let _ = writeln!(
                out,
                "<figure id=\"{id}\">\n<img alt=\"{}\"{size} src=\"data:image/png;base64,{}\"/>\n\
                 <figcaption>{}</figcaption>\n</figure>",
                escape_xml(caption),
                base64(png),
                escape_xml(label)
            );
        }
        Block::Note(text) => {
            let _ = writeln!(out, "<p class=\"note\">{}</p>", escape_xml(text));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::plot::{
        self, BarChart, BarGroup, LineChart, Series, xml_check::well_formed,
    };

    #[test]
    fn base64_matches_the_rfc_4648_vectors() {
        let vectors = [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ];
        for (input, expected) in vectors {
            assert_eq!(base64(input.as_bytes()), expected, "{input:?}");
        }
        // The two last letters of the alphabet: 111111 111111 1110(00) and 111110 111111 1111(00).
        assert_eq!(base64(&[0xFF, 0xFE]), "//4=");
        assert_eq!(base64(&[0xFB, 0xFF]), "+/8=");
        assert_eq!(base64(&[0, 0, 0]), "AAAA");
    }

    fn chart() -> LineChart {
        LineChart {
            title: "mIoU & noise".into(),
            x_label: "noise ratio".into(),
            y_label: "mIoU".into(),
            series: vec![Series { name: "CE".into(), points: vec![(0.0, 0.6), (0.5, 0.4)] }],
        }
    }

    fn page() -> Page {
        let bars = BarChart {
            title: "classes".into(),
            y_label: "IoU".into(),
            categories: vec!["car".into()],
            groups: vec![BarGroup { name: "CE".into(), values: vec![Some(0.7)] }],
        };
        Page {
            title: "sweep <demo>".into(),
            subtitle: "synthetic data & made-up \"numbers\"".into(),
            sections: vec![
                Section {
                    heading: "Table I".into(),
                    blocks: vec![
                        Block::Note("Published numbers are on the real datasets.".into()),
                        Block::Table {
                            caption: "Noise × method".into(),
                            header: vec!["method".into(), "K".into(), "HM".into()],
                            rows: vec![
                                vec!["CE".into(), "41.2 ± 0.3".into(), "-1.5".into()],
                                // Short row: padded with an empty cell.
                                vec!["<b>&x</b>".into(), "n/a".into()],
                            ],
                            notes: vec!["mean ± std over 3 seeds".into()],
                        },
                    ],
                },
                Section {
                    heading: "Figures".into(),
                    blocks: vec![
                        Block::Svg { caption: "line".into(), svg: plot::line_svg(&chart()) },
                        Block::Png { caption: "bars 'png'".into(), png: plot::bar_png(&bars) },
                    ],
                },
            ],
        }
    }

    #[test]
    fn the_page_is_well_formed_offline_and_escaped() {
        let html = render(&page());
        let names = well_formed(&html).unwrap_or_else(|e| panic!("{e}\n{html}"));
        assert_eq!(names[0], "html");
        for needle in ["http://", "https://", "//cdn", "@import", "url("] {
            assert!(!html.contains(needle), "page refers outside: {needle}");
        }
        // Every link is an anchor of this page; every source is data.
        for (k, _) in html.match_indices("href=\"") {
            let target = &html[k + 6..];
            let target = &target[..target.find('"').expect("closed")];
            let id = target.strip_prefix('#').unwrap_or_else(|| panic!("external href {target}"));
            assert!(html.contains(&format!("id=\"{id}\"")), "dangling link {target}");
        }
        for (k, _) in html.match_indices("src=\"") {
            assert!(html[k + 5..].starts_with("data:image/png;base64,"), "non-data src");
        }
        assert!(html.contains("<title>sweep &lt;demo&gt;</title>"));
        assert!(html.contains("synthetic data &amp; made-up &quot;numbers&quot;"));
        assert!(html.contains("<td>&lt;b&gt;&amp;x&lt;/b&gt;</td><td>n/a</td><td></td>"), "{html}");
        assert!(html.contains("<td class=\"num\">41.2 ± 0.3</td><td class=\"num\">-1.5</td>"));
        assert!(html.contains("<caption>Table 1. Noise × method</caption>"));
        assert!(html.contains("<li>mean ± std over 3 seeds</li>"));
        assert!(html.contains("<figcaption>Figure 2. bars &#39;png&#39;</figcaption>"));
        assert!(html.contains("@media print"));
        // The table of contents names both sections and their captions.
        assert!(html.contains("<a href=\"#sec-1\">Table I</a>"));
        assert!(html.contains("<a href=\"#sec-2-1\">Figure 1. line</a>"));
        assert!(html.contains("<a href=\"#sec-1-2\">Table 1. Noise × method</a>"));
        // The chart is inlined, the PNG embedded with its size.
        assert!(html.contains("<svg width=\"800\""));
        assert!(html.contains("mIoU &amp; noise"));
        assert!(
            html.contains("width=\"800\" height=\"500\" src=\"data:image/png;base64,iVBORw0KGgo")
        );
    }

    #[test]
    fn the_embedded_png_is_the_png_given() {
        let p = page();
        let Block::Png { png, .. } = &p.sections[1].blocks[1] else { panic!("block order") };
        assert_eq!(png_size(png), Some((plot::WIDTH, plot::HEIGHT)));
        let html = render(&p);
        assert!(html.contains(&format!("base64,{}\"", base64(png))));
        assert_eq!(png_size(b"GIF89a not a png at all...."), None);
        assert_eq!(png_size(&png[..10]), None);
    }

    #[test]
    fn an_empty_page_still_renders() {
        let html =
            render(&Page { title: String::new(), subtitle: String::new(), sections: vec![] });
        well_formed(&html).expect("well-formed");
        assert!(html.contains("This report has no sections."));
        assert!(!html.contains("<nav"));
        let one = Page {
            title: "t".into(),
            subtitle: String::new(),
            sections: vec![Section { heading: "empty".into(), blocks: vec![] }],
        };
        well_formed(&render(&one)).expect("well-formed");
    }

    #[test]
    fn numeric_cells_are_recognised() {
        for yes in ["0.52", "-3", "41.2 ± 0.3", "+1.5", "−0.4", "12%", ".5"] {
            assert!(numeric(yes), "{yes}");
        }
        for no in ["", "CE", "n/a", "-", "K→P", "1st"] {
            assert!(!numeric(no), "{no}");
        }
    }
}
