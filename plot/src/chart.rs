//! The report's charts: line charts (mIoU against noise ratio, training curves) and grouped bar
//! charts (per-class IoU), each rendered as SVG text and as PNG bytes.
//!
//! Both outputs come from one scene: the chart is laid out once in pixels (title, axes with 1-2-5
//! ticks, grid, series, legend) as a list of shapes, the SVG writer writes those shapes, and the
//! PNG is that SVG rendered by resvg ([`crate::render_svg`]): antialiased, its text in the
//! embedded DejaVu Sans Mono, whose advance (12 px at 20 px) is the one the layout counts.
//!
//! Colours follow the Okabe–Ito palette (safe for colour-blind readers), and the markers change
//! shape from series to series as well, so that series differ without colour. Non-finite points
//! break a line; missing bar values leave a gap. A chart without any finite value draws its
//! frame with "no data" instead of axes. This module draws; it computes no statistics.

use std::fmt::Write as _;

use crate::svg::{ADVANCE, Anchor, CAP_HEIGHT, escape_xml, hex, num};
use crate::{PlotError, render_svg};

/// One line of a [`LineChart`]: points in drawing order (non-finite ones break the line).
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The legend entry.
    pub name: String,
    /// `(x, y)` in data units.
    pub points: Vec<(f64, f64)>,
}

/// A chart of lines with markers on a shared pair of axes.
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    /// Drawn above the plot.
    pub title: String,
    /// Below the x axis; empty draws none.
    pub x_label: String,
    /// Beside the y axis, reading upwards; empty draws none.
    pub y_label: String,
    /// One colour and marker each, in order.
    pub series: Vec<Series>,
}

/// One coloured set of bars of a [`BarChart`]: a value per category, `None` for a gap.
#[derive(Clone, Debug, PartialEq)]
pub struct BarGroup {
    /// The legend entry.
    pub name: String,
    /// One per category, in the chart's category order; missing or non-finite values are gaps,
    /// values past the last category are ignored.
    pub values: Vec<Option<f64>>,
}

/// Bars grouped by category: each category holds one bar per group, side by side.
#[derive(Clone, Debug, PartialEq)]
pub struct BarChart {
    /// Drawn above the plot.
    pub title: String,
    /// Beside the y axis, reading upwards; empty draws none.
    pub y_label: String,
    /// Names along the x axis (drawn upright when they do not fit across).
    pub categories: Vec<String>,
    /// One colour each, in order.
    pub groups: Vec<BarGroup>,
}

/// Width of every chart in pixels.
pub const WIDTH: u32 = 800;
/// Height of every chart in pixels.
pub const HEIGHT: u32 = 500;
/// The picture's background.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Text, axes and tick marks.
pub const INK: [u8; 3] = [34, 34, 34];
/// Grid lines.
pub const GRID: [u8; 3] = [224, 224, 224];
/// The "no data" note and the empty frame.
pub const MUTED: [u8; 3] = [120, 120, 120];

/// Okabe–Ito's colour-blind-safe palette, ordered for contrast on white (yellow, the weakest,
/// last); series past eight reuse it with another marker.
pub const PALETTE: [[u8; 3]; 8] = [
    [0, 114, 178],   // blue
    [213, 94, 0],    // vermillion
    [0, 158, 115],   // bluish green
    [204, 121, 167], // reddish purple
    [230, 159, 0],   // orange
    [86, 180, 233],  // sky blue
    [0, 0, 0],       // black
    [240, 228, 66],  // yellow
];

/// The colour of series (or bar group) `k`.
pub fn series_colour(k: usize) -> [u8; 3] {
    PALETTE[k % PALETTE.len()]
}

/// A marker's shape; series `k` takes `MARKERS[k % 5]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    /// A filled disc.
    Circle,
    /// A filled square.
    Square,
    /// A triangle pointing up.
    TriangleUp,
    /// A square standing on a corner.
    Diamond,
    /// A triangle pointing down.
    TriangleDown,
}

/// Marker shapes in series order; 5 is prime to 8 colours, so 40 series stay distinct.
pub const MARKERS: [Marker; 5] =
    [Marker::Circle, Marker::Square, Marker::TriangleUp, Marker::Diamond, Marker::TriangleDown];

/// Marker radius in pixels.
pub const MARKER_RADIUS: f64 = 4.5;
/// A series with more points than this gets markers on every n-th point only...
pub const MAX_MARKERS: usize = 100;
/// ...about this many.
pub const DENSE_MARKERS: usize = 50;
/// Line width in pixels.
pub const LINE_WIDTH: f64 = 2.5;

/// Height of a line of text in pixels (the capitals' height).
const GLYPH_H: f64 = CAP_HEIGHT;
const MARGIN: f64 = 10.0;
const TICK: f64 = 5.0;
const LEGEND_ROW: f64 = 22.0;
const LEGEND_SWATCH: f64 = 28.0;
const LEGEND_GAP: f64 = 20.0;
/// Longest legend entry and category label, in characters, before truncation.
const MAX_NAME: usize = 32;
const MAX_CATEGORY: usize = 14;

/// Ticks of one axis: the axis runs from `lo` to `hi`, both multiples of `step`, and `values`
/// are the multiples of `step` between them, ends included.
#[derive(Clone, Debug, PartialEq)]
pub struct Ticks {
    /// The axis's lower end.
    pub lo: f64,
    /// The axis's upper end.
    pub hi: f64,
    /// 1, 2 or 5 times a power of ten.
    pub step: f64,
    /// The tick positions, ascending.
    pub values: Vec<f64>,
}

impl Ticks {
    /// The label of tick value `v`, with as many decimals as the step needs.
    pub fn label(&self, v: f64) -> String {
        tick_label(v, self.step)
    }
}

/// Nice ticks for data spanning `lo..=hi`: the step is the smallest of 1, 2 and 5 times a power
/// of ten that gives at most `target` intervals, and the axis widens to the enclosing multiples
/// of the step. A single value (or a reversed or non-finite span) gets an axis around it.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let (mut lo, mut hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
    if !lo.is_finite() || !hi.is_finite() || !(hi - lo).is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi == lo {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo, hi) = (lo - pad, hi + pad);
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        // A hair of tolerance so that 0.1 / 0.1 counts as 1 interval, not 1.0000000000000002.
        .find(|&s| s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag);
    let k_lo = (lo / step + 1e-9).floor();
    let k_hi = (hi / step - 1e-9).ceil();
    // Positions as integer multiples of the step, so that errors do not accumulate.
    let values = (0..=(k_hi - k_lo) as i64).map(|i| clean((k_lo + i as f64) * step)).collect();
    Ticks { lo: clean(k_lo * step), hi: clean(k_hi * step), step, values }
}

/// Rounds away the float noise of `k * step` (0.30000000000000004 → 0.3) and turns −0 into 0.
fn clean(v: f64) -> f64 {
    let r = (v * 1e12).round() / 1e12;
    if r == 0.0 {
        0.0
    } else if r.is_finite() {
        r
    } else {
        v
    }
}

/// `v` with the decimals that a tick step of `step` needs (0.2 → one, 0.05 → two, 5 → none).
pub fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0.0 } else { (-step.log10() - 1e-9).ceil().clamp(0.0, 12.0) };
    let s = format!("{:.*}", decimals as usize, clean(v));
    // "-0.0" after rounding a tiny negative.
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.replace('-', "")
    } else {
        s
    }
}

/// A rectangle in pixels, `y` downwards.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// Left edge.
    pub x: f64,
    /// Top edge.
    pub y: f64,
    /// Width.
    pub w: f64,
    /// Height.
    pub h: f64,
}

impl Rect {
    /// The right edge.
    pub fn right(&self) -> f64 {
        self.x + self.w
    }

    /// The bottom edge.
    pub fn bottom(&self) -> f64 {
        self.y + self.h
    }
}

/// Where a line chart's plot area lies and which data ranges its axes show.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The plot area: the x axis runs along its bottom edge, the y axis up its left edge.
    pub plot: Rect,
    /// The x axis.
    pub x: Ticks,
    /// The y axis.
    pub y: Ticks,
}

impl Frame {
    /// The pixel of the data point `(x, y)`.
    pub fn to_px(&self, x: f64, y: f64) -> (f64, f64) {
        let px = self.plot.x + (x - self.x.lo) / (self.x.hi - self.x.lo) * self.plot.w;
        let py = self.plot.bottom() - (y - self.y.lo) / (self.y.hi - self.y.lo) * self.plot.h;
        (px, py)
    }
}

/// One thing to draw, in pixels.
#[derive(Clone, Debug, PartialEq)]
enum Shape {
    Rect {
        r: Rect,
        fill: [u8; 3],
    },
    /// An open polyline with round joins and caps.
    Line {
        points: Vec<(f64, f64)>,
        width: f64,
        colour: [u8; 3],
    },
    Marker {
        at: (f64, f64),
        kind: Marker,
        colour: [u8; 3],
    },
    /// Horizontal text: `(x, y)` is the anchor on the glyphs' top edge. Upright text (reading
    /// upwards): `x` is the glyphs' left edge (their tops face left) and `y` the anchor.
    Text {
        at: (f64, f64),
        s: String,
        anchor: Anchor,
        upright: bool,
        bold: bool,
        colour: [u8; 3],
    },
}

/// A laid-out chart.
struct Scene {
    title: String,
    shapes: Vec<Shape>,
}

impl Scene {
    fn new(title: &str) -> Scene {
        let mut s = Scene { title: title.to_string(), shapes: Vec::new() };
        let title = truncate(title, ((f64::from(WIDTH) - 2.0 * MARGIN) / ADVANCE) as usize);
        s.text((f64::from(WIDTH) / 2.0, MARGIN + 2.0), title, Anchor::Middle, INK);
        if let Some(Shape::Text { bold, .. }) = s.shapes.last_mut() {
            *bold = true;
        }
        s
    }

    fn rect(&mut self, r: Rect, fill: [u8; 3]) {
        self.shapes.push(Shape::Rect { r, fill });
    }

    fn line(&mut self, points: Vec<(f64, f64)>, width: f64, colour: [u8; 3]) {
        self.shapes.push(Shape::Line { points, width, colour });
    }

    fn text(&mut self, at: (f64, f64), s: String, anchor: Anchor, colour: [u8; 3]) {
        self.shapes.push(Shape::Text { at, s, anchor, upright: false, bold: false, colour });
    }

    fn upright(&mut self, at: (f64, f64), s: String, colour: [u8; 3]) {
        let anchor = Anchor::Middle;
        self.shapes.push(Shape::Text { at, s, anchor, upright: true, bold: false, colour });
    }

    /// The empty chart: a muted frame with "no data" in the middle.
    fn no_data(&mut self) {
        self.note("no data");
    }

    /// A muted frame with `note` in the middle.
    fn note(&mut self, note: &str) {
        let r = Rect { x: 60.0, y: 40.0, w: f64::from(WIDTH) - 80.0, h: f64::from(HEIGHT) - 70.0 };
        self.outline(r, MUTED);
        let at = (r.x + r.w / 2.0, r.y + r.h / 2.0 - GLYPH_H / 2.0);
        let note = truncate(note, ((r.w - 2.0 * MARGIN) / ADVANCE) as usize);
        self.text(at, note, Anchor::Middle, MUTED);
    }

    fn outline(&mut self, r: Rect, c: [u8; 3]) {
        let (x0, y0, x1, y1) = (r.x, r.y, r.right(), r.bottom());
        self.line(vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)], 1.0, c);
    }

    /// Horizontal grid lines, y tick marks and labels, the y axis and its label.
    fn y_axis(&mut self, plot: Rect, y: &Ticks, y_label: &str) {
        let to_py = |v: f64| plot.bottom() - (v - y.lo) / (y.hi - y.lo) * plot.h;
        for &v in &y.values {
            let py = to_py(v);
            self.line(vec![(plot.x, py), (plot.right(), py)], 1.0, GRID);
            self.line(vec![(plot.x - TICK, py), (plot.x, py)], 1.0, INK);
            let at = (plot.x - TICK - 4.0, py - GLYPH_H / 2.0);
            self.text(at, y.label(v), Anchor::End, INK);
        }
        if !y_label.is_empty() {
            let label = truncate(y_label, (plot.h / ADVANCE) as usize);
            self.upright((MARGIN, plot.y + plot.h / 2.0), label, INK);
        }
    }

    /// The legend: one swatch and name per entry, flowing in rows from `top`.
    fn legend(
        &mut self,
        entries: &[String],
        top: f64,
        swatch: impl Fn(&mut Scene, usize, f64, f64),
    ) {
        let mut x = MARGIN;
        let mut y = top;
        for (k, name) in entries.iter().enumerate() {
            let name = truncate(name, MAX_NAME);
            let w = legend_width(&name);
            if x > MARGIN && x + w > f64::from(WIDTH) - MARGIN {
                x = MARGIN;
                y += LEGEND_ROW;
            }
            swatch(self, k, x, y + GLYPH_H / 2.0);
            self.text((x + LEGEND_SWATCH + 6.0, y), name, Anchor::Start, INK);
            x += w + LEGEND_GAP;
        }
    }
}

fn legend_width(name: &str) -> f64 {
    LEGEND_SWATCH + 6.0 + text_width(name)
}

/// How many legend rows `entries` take across the chart (the same flow as [`Scene::legend`]).
fn legend_rows(entries: &[String]) -> usize {
    if entries.is_empty() {
        return 0;
    }
    let mut rows = 1;
    let mut x = MARGIN;
    for name in entries {
        let w = legend_width(&truncate(name, MAX_NAME));
        if x > MARGIN && x + w > f64::from(WIDTH) - MARGIN {
            x = MARGIN;
            rows += 1;
        }
        x += w + LEGEND_GAP;
    }
    rows
}

/// Width of `s` in pixels in the chart font.
fn text_width(s: &str) -> f64 {
    let n = s.chars().count() as f64;
    if n == 0.0 { 0.0 } else { n * ADVANCE - 2.0 }
}

/// `s` cut to `max` characters, the cut marked with "..".
fn truncate(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        s.to_string()
    } else {
        let keep = max.saturating_sub(2);
        s.chars().take(keep).chain("..".chars()).collect()
    }
}

/// The finite points of a chart, or `None` when it has none.
fn finite_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Where the plot's bottom edge lies, above the legend, the x label and a band of `band` pixels
/// for the x tick or category labels.
fn plot_bottom(legend_rows: usize, x_label: bool, band: f64) -> f64 {
    let legend_top = f64::from(HEIGHT) - MARGIN - legend_rows as f64 * LEGEND_ROW;
    let label = if x_label { GLYPH_H + 8.0 } else { 0.0 };
    (legend_top - 6.0 - label - band - TICK - 6.0).floor()
}

/// The top of the plot, below the title.
const PLOT_TOP: f64 = MARGIN + GLYPH_H + 18.0;

/// The plot's left edge, right of the y label and the widest y tick label.
fn plot_left(y: &Ticks, y_label: bool) -> f64 {
    let widest = y.values.iter().map(|&v| text_width(&y.label(v))).fold(0.0, f64::max);
    let label = if y_label { GLYPH_H + 10.0 } else { 0.0 };
    (MARGIN + label + widest + 4.0 + TICK + 2.0).ceil()
}

/// The layout of a line chart, or `None` when no point is finite (the chart says "no data").
pub fn line_frame(c: &LineChart) -> Option<Frame> {
    let finite =
        || c.series.iter().flat_map(|s| &s.points).filter(|p| p.0.is_finite() && p.1.is_finite());
    let (x_lo, x_hi) = finite_range(finite().map(|p| p.0))?;
    let (y_lo, y_hi) = finite_range(finite().map(|p| p.1))?;
    let x = nice_ticks(x_lo, x_hi, 8);
    let y = nice_ticks(y_lo, y_hi, 6);
    let names: Vec<String> = c.series.iter().map(|s| s.name.clone()).collect();
    let left = plot_left(&y, !c.y_label.is_empty());
    let last = x.values.last().map_or(0.0, |&v| text_width(&x.label(v)));
    let right = (f64::from(WIDTH) - MARGIN - (last / 2.0).max(10.0)).floor();
    let bottom = plot_bottom(legend_rows(&names), !c.x_label.is_empty(), GLYPH_H);
    let plot = Rect { x: left, y: PLOT_TOP, w: right - left, h: bottom - PLOT_TOP };
    Some(Frame { plot, x, y })
}

fn line_scene(c: &LineChart) -> Scene {
    let mut s = Scene::new(&c.title);
    let Some(f) = line_frame(c) else {
        s.no_data();
        return s;
    };
    let p = f.plot;
    for &v in &f.x.values {
        let (px, _) = f.to_px(v, f.y.lo);
        s.line(vec![(px, p.y), (px, p.bottom())], 1.0, GRID);
        s.line(vec![(px, p.bottom()), (px, p.bottom() + TICK)], 1.0, INK);
        s.text((px, p.bottom() + TICK + 4.0), f.x.label(v), Anchor::Middle, INK);
    }
    s.y_axis(p, &f.y, &c.y_label);
    axes(&mut s, p);
    if !c.x_label.is_empty() {
        let label = truncate(&c.x_label, (p.w / ADVANCE) as usize);
        let at = (p.x + p.w / 2.0, p.bottom() + TICK + 4.0 + GLYPH_H + 8.0);
        s.text(at, label, Anchor::Middle, INK);
    }
    for (k, series) in c.series.iter().enumerate() {
        let colour = series_colour(k);
        // Runs of finite points; a non-finite one ends a run.
        let mut run = Vec::new();
        for &(x, y) in &series.points {
            if x.is_finite() && y.is_finite() {
                run.push(f.to_px(x, y));
            } else {
                // A lone point has no line; its marker shows it.
                if run.len() > 1 {
                    s.line(std::mem::take(&mut run), LINE_WIDTH, colour);
                }
                run.clear();
            }
        }
        if run.len() > 1 {
            s.line(run, LINE_WIDTH, colour);
        }
    }
    // Markers after every line, so that no line hides a point. A dense curve (a training
    // curve of thousands of steps) gets about `DENSE_MARKERS` of them, the last point included,
    // so that its line stays visible under them.
    for (k, series) in c.series.iter().enumerate() {
        let finite: Vec<(f64, f64)> =
            series.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
        let stride =
            if finite.len() > MAX_MARKERS { finite.len().div_ceil(DENSE_MARKERS) } else { 1 };
        for (i, &(x, y)) in finite.iter().enumerate() {
            if i % stride == 0 || i + 1 == finite.len() {
                let kind = MARKERS[k % MARKERS.len()];
                s.shapes.push(Shape::Marker { at: f.to_px(x, y), kind, colour: series_colour(k) });
            }
        }
    }
    let names: Vec<String> = c.series.iter().map(|s| s.name.clone()).collect();
    let top = f64::from(HEIGHT) - MARGIN - legend_rows(&names) as f64 * LEGEND_ROW + 4.0;
    s.legend(&names, top, |s, k, x, y| {
        let colour = series_colour(k);
        s.line(vec![(x + 2.0, y), (x + LEGEND_SWATCH - 2.0, y)], LINE_WIDTH, colour);
        let kind = MARKERS[k % MARKERS.len()];
        s.shapes.push(Shape::Marker { at: (x + LEGEND_SWATCH / 2.0, y), kind, colour });
    });
    s
}

/// The two axis lines along the plot's left and bottom edges.
fn axes(s: &mut Scene, p: Rect) {
    s.line(vec![(p.x, p.y), (p.x, p.bottom()), (p.right(), p.bottom())], 1.0, INK);
}

/// The layout of a bar chart: its plot area, the y axis and how the category labels stand; the
/// categories share the plot's width in equal bands.
#[derive(Clone, Debug, PartialEq)]
pub struct BarFrame {
    /// The plot area.
    pub plot: Rect,
    /// The y axis (it always includes 0, where the bars start).
    pub y: Ticks,
    /// Whether the category labels stand upright because they do not fit across.
    pub upright_labels: bool,
}

impl BarFrame {
    /// The pixel row of value `v`.
    pub fn to_py(&self, v: f64) -> f64 {
        self.plot.bottom() - (v - self.y.lo) / (self.y.hi - self.y.lo) * self.plot.h
    }

    /// The bar of group `g` (of `groups`) in category `i` (of `categories`) for value `v`.
    pub fn bar(&self, i: usize, categories: usize, g: usize, groups: usize, v: f64) -> Rect {
        let band = self.plot.w / categories as f64;
        let bar_w = band * 0.7 / groups as f64;
        let x = self.plot.x + i as f64 * band + band * 0.15 + g as f64 * bar_w;
        let (top, bottom) = (self.to_py(v.max(0.0)), self.to_py(v.min(0.0)));
        Rect { x, y: top, w: bar_w, h: bottom - top }
    }
}

/// The value of group `g` in category `i`, when present and finite.
fn bar_value(c: &BarChart, g: usize, i: usize) -> Option<f64> {
    c.groups.get(g)?.values.get(i).copied().flatten().filter(|v| v.is_finite())
}

/// The layout of a bar chart, or `None` when it has no category, no group or no finite value.
pub fn bar_frame(c: &BarChart) -> Option<BarFrame> {
    let n = c.categories.len();
    let values = (0..c.groups.len()).flat_map(|g| (0..n).filter_map(move |i| bar_value(c, g, i)));
    let (lo, hi) = finite_range(values)?;
    let y = nice_ticks(lo.min(0.0), hi.max(0.0), 6);
    let names: Vec<String> = c.groups.iter().map(|g| g.name.clone()).collect();
    let left = plot_left(&y, !c.y_label.is_empty());
    let right = f64::from(WIDTH) - MARGIN - 10.0;
    let band = (right - left) / n as f64;
    let widest =
        c.categories.iter().map(|s| text_width(&truncate(s, MAX_CATEGORY))).fold(0.0, f64::max);
    let upright_labels = widest > band - 4.0;
    let label_band = if upright_labels { widest } else { GLYPH_H };
    let bottom = plot_bottom(legend_rows(&names), false, label_band);
    let plot = Rect { x: left, y: PLOT_TOP, w: right - left, h: bottom - PLOT_TOP };
    Some(BarFrame { plot, y, upright_labels })
}

fn bar_scene(c: &BarChart) -> Scene {
    let mut s = Scene::new(&c.title);
    let Some(f) = bar_frame(c) else {
        s.no_data();
        return s;
    };
    let p = f.plot;
    s.y_axis(p, &f.y, &c.y_label);
    let (n, groups) = (c.categories.len(), c.groups.len());
    for g in 0..groups {
        for i in 0..n {
            if let Some(v) = bar_value(c, g, i) {
                s.rect(f.bar(i, n, g, groups, v), series_colour(g));
            }
        }
    }
    axes(&mut s, p);
    if f.y.lo < 0.0 {
        let zero = f.to_py(0.0);
        s.line(vec![(p.x, zero), (p.right(), zero)], 1.0, INK);
    }
    let band = p.w / n as f64;
    for (i, name) in c.categories.iter().enumerate() {
        let cx = p.x + (i as f64 + 0.5) * band;
        let name = truncate(name, MAX_CATEGORY);
        if f.upright_labels {
            // Upright text reads upwards and ends just under the axis.
            let w = text_width(&name);
            let at = (cx - GLYPH_H / 2.0, p.bottom() + TICK + 4.0 + w / 2.0);
            s.upright(at, name, INK);
        } else {
            s.text((cx, p.bottom() + TICK + 4.0), name, Anchor::Middle, INK);
        }
    }
    let names: Vec<String> = c.groups.iter().map(|g| g.name.clone()).collect();
    let top = f64::from(HEIGHT) - MARGIN - legend_rows(&names) as f64 * LEGEND_ROW + 4.0;
    s.legend(&names, top, |s, k, x, y| {
        let r = Rect { x: x + 7.0, y: y - 7.0, w: 14.0, h: 14.0 };
        s.rect(r, series_colour(k));
    });
    s
}

/// The line chart as a standalone SVG document.
pub fn line_svg(c: &LineChart) -> String {
    to_svg(&line_scene(c))
}

/// The line chart as PNG bytes, [`WIDTH`]×[`HEIGHT`], RGB: [`line_svg`] rendered. A chart
/// that cannot be rendered (over usvg's million elements) comes out as its title and the reason.
pub fn line_png(c: &LineChart) -> Vec<u8> {
    png_of(&line_scene(c))
}

/// The bar chart as a standalone SVG document.
pub fn bar_svg(c: &BarChart) -> String {
    to_svg(&bar_scene(c))
}

/// The bar chart as PNG bytes, [`WIDTH`]×[`HEIGHT`], RGB: [`bar_svg`] rendered. A chart that
/// cannot be rendered (over usvg's million elements) comes out as its title and the reason.
pub fn bar_png(c: &BarChart) -> Vec<u8> {
    png_of(&bar_scene(c))
}

/// The scene rendered from its SVG, or its title and why it could not be.
fn png_of(scene: &Scene) -> Vec<u8> {
    let png = |s: &Scene| -> Result<Vec<u8>, PlotError> { render_svg(&to_svg(s))?.to_png() };
    png(scene).unwrap_or_else(|e| {
        let mut s = Scene::new(&scene.title);
        s.note(&format!("cannot draw: {e}"));
        // A title cut to the width and one escaped line of text always parse and render.
        png(&s).expect("invariant: a title and a note render")
    })
}

/// The vertices of a polygonal marker centred at `(x, y)`.
fn marker_polygon(kind: Marker, (x, y): (f64, f64)) -> Vec<(f64, f64)> {
    let r = MARKER_RADIUS;
    match kind {
        Marker::TriangleUp => {
            vec![(x, y - r * 1.15), (x + r * 1.1, y + r * 0.8), (x - r * 1.1, y + r * 0.8)]
        }
        Marker::TriangleDown => {
            vec![(x, y + r * 1.15), (x - r * 1.1, y - r * 0.8), (x + r * 1.1, y - r * 0.8)]
        }
        Marker::Diamond => {
            vec![(x, y - r * 1.3), (x + r * 1.3, y), (x, y + r * 1.3), (x - r * 1.3, y)]
        }
        Marker::Circle | Marker::Square => {
            let r = if kind == Marker::Square { r * 0.9 } else { r };
            vec![(x - r, y - r), (x + r, y - r), (x + r, y + r), (x - r, y + r)]
        }
    }
}

fn to_svg(scene: &Scene) -> String {
    let (w, h) = (WIDTH, HEIGHT);
    let title = escape_xml(&scene.title);
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         viewBox=\"0 0 {w} {h}\" role=\"img\" aria-label=\"{title}\" \
         font-family=\"DejaVu Sans Mono, Menlo, Consolas, monospace\" font-size=\"{}\">",
        20
    );
    let _ = writeln!(out, "<title>{title}</title>");
    let _ = writeln!(out, "<rect width=\"{w}\" height=\"{h}\" fill=\"{}\"/>", hex(BACKGROUND));
    for shape in &scene.shapes {
        match shape {
            Shape::Rect { r, fill } => {
                let (width, height) = (num(r.w), num(r.h));
                // An empty bar (a score of 0, or one that rounds to a size of 0 at two decimals)
                // draws nothing; SVG renderers warn about a zero size.
                if width == "0" || height == "0" || r.w < 0.0 || r.h < 0.0 {
                    continue;
                }
                let _ = writeln!(
                    out,
                    "<rect x=\"{}\" y=\"{}\" width=\"{width}\" height=\"{height}\" fill=\"{}\"/>",
                    num(r.x),
                    num(r.y),
                    hex(*fill)
                );
            }
            Shape::Line { points, width, colour } => {
                let pts: Vec<String> =
                    points.iter().map(|&(x, y)| format!("{},{}", num(x), num(y))).collect();
                let _ = writeln!(
                    out,
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{}\" \
                     stroke-linejoin=\"round\" stroke-linecap=\"round\"/>",
                    pts.join(" "),
                    hex(*colour),
                    num(*width)
                );
            }
            Shape::Marker { at, kind: Marker::Circle, colour } => {
                let _ = writeln!(
                    out,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"{}\"/>",
                    num(at.0),
                    num(at.1),
                    num(MARKER_RADIUS),
                    hex(*colour)
                );
            }
            Shape::Marker { at, kind, colour } => {
                let pts: Vec<String> = marker_polygon(*kind, *at)
                    .iter()
                    .map(|&(x, y)| format!("{},{}", num(x), num(y)))
                    .collect();
                let _ = writeln!(
                    out,
                    "<polygon points=\"{}\" fill=\"{}\"/>",
                    pts.join(" "),
                    hex(*colour)
                );
            }
            Shape::Text { at, s, anchor, upright, bold, colour } => {
                let anchor = anchor.svg();
                let weight = if *bold { " font-weight=\"bold\"" } else { "" };
                // The SVG baseline sits under the glyphs' top edge by the capitals' height.
                let place = if *upright {
                    format!(
                        "transform=\"translate({},{}) rotate(-90)\"",
                        num(at.0 + GLYPH_H),
                        num(at.1)
                    )
                } else {
                    format!("x=\"{}\" y=\"{}\"", num(at.0), num(at.1 + GLYPH_H))
                };
                let _ = writeln!(
                    out,
                    "<text {place} text-anchor=\"{anchor}\" fill=\"{}\"{weight}>{}</text>",
                    hex(*colour),
                    escape_xml(s)
                );
            }
        }
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Image;

    /// Parses `doc` as XML; the element names in document order.
    fn well_formed(doc: &str) -> Result<Vec<String>, String> {
        let d = resvg::usvg::roxmltree::Document::parse(doc).map_err(|e| e.to_string())?;
        Ok(d.descendants()
            .filter(|n| n.is_element())
            .map(|n| n.tag_name().name().to_string())
            .collect())
    }

    fn decode(bytes: &[u8]) -> Image {
        Image::from_png(bytes).expect("a PNG")
    }

    fn pixel(img: &Image, x: u32, y: u32) -> [u8; 3] {
        img.pixel(x, y)
    }

    /// Within `tol` of `c` on every channel.
    fn close(p: [u8; 3], c: [u8; 3], tol: u8) -> bool {
        p.iter().zip(c).all(|(&a, b)| a.abs_diff(b) <= tol)
    }

    /// Pixels within 8 of `c` (the inside of a shape, whatever antialiasing does at its edges).
    fn count_colour(img: &Image, c: [u8; 3]) -> usize {
        img.rgb.chunks(3).filter(|p| close([p[0], p[1], p[2]], c, 8)).count()
    }

    /// Pixels darker than `level` on every channel in the box `x0..x1 × y0..y1`.
    fn dark(img: &Image, (x0, x1, y0, y1): (u32, u32, u32, u32), level: u8) -> usize {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| pixel(img, x, y).iter().all(|&v| v < level))
            .count()
    }

    /// Every `<rect>` of the SVG with its fill: `(x, y, w, h, colour)`.
    fn svg_rects(svg: &str) -> Vec<(f64, f64, f64, f64, [u8; 3])> {
        let d = resvg::usvg::roxmltree::Document::parse(svg).expect("xml");
        d.descendants()
            .filter(|n| n.has_tag_name("rect"))
            .filter_map(|n| {
                let f = |a: &str| n.attribute(a).and_then(|v| v.parse::<f64>().ok());
                let fill = n.attribute("fill")?.strip_prefix('#')?;
                let byte = |i: usize| u8::from_str_radix(fill.get(i..i + 2)?, 16).ok();
                Some((f("x")?, f("y")?, f("width")?, f("height")?, [byte(0)?, byte(2)?, byte(4)?]))
            })
            .collect()
    }

    #[test]
    fn ticks_are_1_2_5_steps_around_the_data() {
        let t = nice_ticks(0.0, 1.0, 5);
        assert_eq!((t.lo, t.hi, t.step), (0.0, 1.0, 0.2));
        assert_eq!(t.values, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        // 0.74 / 6 = 0.123 → 0.2; the axis widens to 0..1.
        let t = nice_ticks(0.13, 0.87, 6);
        assert_eq!((t.lo, t.hi, t.step), (0.0, 1.0, 0.2));
        // 94 / 5 = 18.8 → 20.
        let t = nice_ticks(3.0, 97.0, 5);
        assert_eq!(t.values, [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        // 30 / 6 = 5 exactly → 5, from −10 (below −7) to 25 (above 23).
        let t = nice_ticks(-7.0, 23.0, 6);
        assert_eq!(t.step, 5.0);
        assert_eq!(t.values, [-10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0, 25.0]);
        let t = nice_ticks(0.0, 12000.0, 5);
        assert_eq!(t.values, [0.0, 5000.0, 10000.0, 15000.0]);
        // Ten steps of 0.1 hold no float noise (0.30000000000000004).
        let t = nice_ticks(0.0, 1.0, 10);
        assert_eq!(t.step, 0.1);
        assert_eq!(t.values.len(), 11);
        assert_eq!(t.values[3], 0.3);
        assert_eq!(t.label(t.values[3]), "0.3");
        // One value: ±10% around it, 0.45..0.55 → step 0.02 → 0.44..0.56.
        let t = nice_ticks(0.5, 0.5, 5);
        assert_eq!((t.lo, t.hi, t.step), (0.44, 0.56, 0.02));
        assert_eq!(t.label(0.46), "0.46");
        // Zero alone: −1..1 in halves; non-finite input: 0..1.
        let t = nice_ticks(0.0, 0.0, 5);
        assert_eq!(t.values, [-1.0, -0.5, 0.0, 0.5, 1.0]);
        assert_eq!(nice_ticks(f64::NAN, 1.0, 5).values, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        // Reversed bounds are the same span.
        assert_eq!(nice_ticks(1.0, 0.0, 5), nice_ticks(0.0, 1.0, 5));
    }

    #[test]
    fn tick_labels_have_the_decimals_of_the_step() {
        assert_eq!(tick_label(0.3, 0.1), "0.3");
        assert_eq!(tick_label(0.05, 0.05), "0.05");
        assert_eq!(tick_label(15000.0, 5000.0), "15000");
        assert_eq!(tick_label(-0.5, 0.5), "-0.5");
        assert_eq!(tick_label(-1e-13, 0.1), "0.0");
        assert_eq!(tick_label(-0.0, 1.0), "0");
    }

    fn curve() -> LineChart {
        LineChart {
            title: "mIoU vs noise".into(),
            x_label: "noise".into(),
            y_label: "mIoU".into(),
            series: vec![
                Series { name: "A".into(), points: vec![(0.0, 0.0), (1.0, 0.5), (2.0, 1.0)] },
                // The middle point is missing: no line joins the two others.
                Series { name: "B".into(), points: vec![(0.0, 0.8), (1.0, f64::NAN), (2.0, 0.8)] },
            ],
        }
    }

    #[test]
    fn a_point_lands_at_its_hand_computed_pixel() {
        let f = line_frame(&curve()).expect("has data");
        // x: 2 / 8 = 0.25 → step 0.5 over 0..2; y: 1 / 6 → step 0.2 over 0..1.
        assert_eq!((f.x.lo, f.x.hi, f.x.step), (0.0, 2.0, 0.5));
        assert_eq!((f.y.lo, f.y.hi, f.y.step), (0.0, 1.0, 0.2));
        // Left: margin 10 + y label 14 + 10 + "0.0" (3 × 12 − 2 = 34) + 4 + tick 5 + 2 = 79.
        // Right: 800 − 10 − 34 / 2 = 773. Top: 10 + 14 + 18 = 42. Bottom: 500 − 10 − one legend
        // row 22 − 6 − x label (14 + 8) − tick labels 14 − tick 5 − 6 = 415.
        assert_eq!(f.plot, Rect { x: 79.0, y: 42.0, w: 694.0, h: 373.0 });
        assert_eq!(f.to_px(1.0, 0.5), (426.0, 228.5));
        assert_eq!(f.to_px(0.0, 0.0), (79.0, 415.0));
        assert_eq!(f.to_px(2.0, 1.0), (773.0, 42.0));

        let svg = line_svg(&curve());
        assert!(
            svg.contains("<circle cx=\"426\" cy=\"228.5\" r=\"4.5\" fill=\"#0072b2\"/>"),
            "{svg}"
        );
        // B is drawn as markers only: its one polyline is the legend's.
        assert_eq!(svg.matches("stroke=\"#d55e00\"").count(), 1);
        assert_eq!(svg.matches("stroke=\"#0072b2\"").count(), 2);

        let img = decode(&line_png(&curve()));
        assert_eq!((img.width, img.height), (WIDTH, HEIGHT));
        let blue = series_colour(0);
        let vermillion = series_colour(1);
        // Pixel (x, y) covers x..x + 1: the centres of markers and of the 2.5 px line are fully
        // covered, so they keep the series colour through the antialiasing.
        assert!(close(pixel(&img, 426, 228), blue, 2), "A's marker at (1, 0.5)");
        assert!(close(pixel(&img, 252, 321), blue, 8), "A's line halfway from (0, 0) to (1, 0.5)");
        // B's square markers at y = 415 − 0.8 × 373 = 116.6, and no line between them.
        assert!(close(pixel(&img, 773, 116), vermillion, 2));
        assert!(close(pixel(&img, 79, 116), vermillion, 2));
        assert!(!close(pixel(&img, 650, 116), vermillion, 80), "the NaN leaves a gap");
        assert_eq!(pixel(&img, 650, 380), BACKGROUND);
        // Grid line at y = 0.2 → 339.9..340.9 covers 90% of row 340, none of rows 338 and 342.
        assert!(close(pixel(&img, 650, 340), GRID, 6), "{:?}", pixel(&img, 650, 340));
        assert_eq!(pixel(&img, 650, 338), BACKGROUND);
        assert_eq!(pixel(&img, 650, 342), BACKGROUND);
        // Axis: the 1 px y axis at x = 79 covers half of columns 78 and 79, antialiased grey;
        // together they hold one pixel's worth of ink.
        let (a, b) = (pixel(&img, 78, 300)[0], pixel(&img, 79, 300)[0]);
        assert!((100..200).contains(&a) && (100..200).contains(&b), "{a} {b}");
        let ink = 2 * 255 - u32::from(a) - u32::from(b);
        assert!(ink.abs_diff(255 - u32::from(INK[0])) < 25, "{ink}");
        assert_eq!(pixel(&img, 76, 300), BACKGROUND);
        assert_eq!(pixel(&img, 81, 300), BACKGROUND);
        well_formed(&svg).expect("well-formed SVG");
    }

    #[test]
    fn labels_are_escaped_and_the_svg_stays_well_formed() {
        let mut c = curve();
        c.title = "a<b & \"c\" 'd'".into();
        c.series[0].name = "<script>alert(1)</script>".into();
        c.x_label = "x & y".into();
        let svg = line_svg(&c);
        assert!(svg.contains("a&lt;b &amp; &quot;c&quot; &#39;d&#39;"), "{svg}");
        assert!(svg.contains("&lt;script&gt;"));
        assert!(!svg.contains("<script"));
        let names = well_formed(&svg).expect("well-formed SVG");
        assert_eq!(names[0], "svg");
        assert_eq!(escape_xml("<&>\"'"), "&lt;&amp;&gt;&quot;&#39;");
        let bars = BarChart {
            title: "<&>".into(),
            y_label: "\"".into(),
            categories: vec!["a&b".into()],
            groups: vec![BarGroup { name: "'".into(), values: vec![Some(1.0)] }],
        };
        well_formed(&bar_svg(&bars)).expect("well-formed bar SVG");
    }

    #[test]
    fn empty_and_non_finite_charts_say_no_data() {
        let empty = LineChart {
            title: "t".into(),
            x_label: String::new(),
            y_label: String::new(),
            series: vec![],
        };
        let nan = LineChart {
            series: vec![Series {
                name: "s".into(),
                points: vec![(f64::NAN, 1.0), (1.0, f64::INFINITY)],
            }],
            ..empty.clone()
        };
        for c in [&empty, &nan] {
            assert!(line_frame(c).is_none());
            let svg = line_svg(c);
            assert!(svg.contains(">no data</text>"), "{svg}");
            well_formed(&svg).expect("well-formed");
            let img = decode(&line_png(c));
            assert_eq!((img.width, img.height), (WIDTH, HEIGHT));
            // The frame's 1 px lines along x = 60 and x = 780, and "no data" in the middle.
            assert!(dark(&img, (59, 61, 40, 470), 230) > 400, "the frame is drawn");
            assert!(dark(&img, (780, 781, 40, 470), 230) > 200, "the frame is drawn");
            let note = dark(&img, (420 - 42, 420 + 42, 248, 264), 200);
            assert!(note > 40, "the note is drawn: {note}");
        }
        let bars = |categories: Vec<String>, values: Vec<Option<f64>>| BarChart {
            title: "t".into(),
            y_label: String::new(),
            categories,
            groups: vec![BarGroup { name: "g".into(), values }],
        };
        for c in [
            bars(vec![], vec![Some(1.0)]),
            bars(vec!["a".into()], vec![None]),
            bars(vec!["a".into()], vec![Some(f64::NAN)]),
            bars(vec!["a".into()], vec![]),
        ] {
            assert!(bar_frame(&c).is_none(), "{c:?}");
            assert!(bar_svg(&c).contains(">no data</text>"));
            assert_eq!(decode(&bar_png(&c)).width, WIDTH);
        }
    }

    fn classes() -> BarChart {
        BarChart {
            title: "per-class IoU".into(),
            y_label: "IoU".into(),
            categories: vec!["car".into(), "road".into()],
            groups: vec![
                BarGroup { name: "G1".into(), values: vec![Some(0.5), Some(1.0)] },
                BarGroup { name: "G2".into(), values: vec![None, Some(0.25)] },
            ],
        }
    }

    #[test]
    fn bars_stand_where_hand_computed_and_missing_values_leave_gaps() {
        let c = classes();
        let f = bar_frame(&c).expect("has data");
        assert_eq!((f.y.lo, f.y.hi), (0.0, 1.0));
        // Left 79 as in the line chart; right 800 − 10 − 10; bottom 500 − 10 − 22 − 6 − 14 − 5 − 6.
        assert_eq!(f.plot, Rect { x: 79.0, y: 42.0, w: 701.0, h: 395.0 });
        assert!(!f.upright_labels);
        // Band 350.5; bars 350.5 × 0.7 / 2 = 122.675 wide from 79 + 0.15 × 350.5 = 131.575.
        let r = f.bar(0, 2, 0, 2, 0.5);
        assert!((r.x - 131.575).abs() < 1e-9 && (r.w - 122.675).abs() < 1e-9, "{r:?}");
        assert_eq!((r.y, r.h), (239.5, 197.5));
        let img = decode(&bar_png(&c));
        let (blue, vermillion) = (series_colour(0), series_colour(1));
        assert_eq!(pixel(&img, 192, 338), blue, "G1's car bar");
        // Its left edge at 131.575 covers 42.5% of column 131: a blend, not the colour.
        let edge = pixel(&img, 131, 338);
        assert!(edge != blue && edge != BACKGROUND, "{edge:?}");
        assert_eq!(pixel(&img, 132, 338), blue);
        assert_eq!(pixel(&img, 315, 400), BACKGROUND, "G2 has no car value");
        // G2's road bar: from x 604.75, top 437 − 0.25 × 395 = 338.25.
        assert_eq!(pixel(&img, 666, 400), vermillion);
        assert_eq!(pixel(&img, 666, 330), BACKGROUND);
        let svg = bar_svg(&c);
        // Two bars and a legend swatch for G1, one bar and a swatch for G2.
        assert_eq!(svg.matches("fill=\"#0072b2\"").count(), 3);
        assert_eq!(svg.matches("fill=\"#d55e00\"").count(), 2);
        well_formed(&svg).expect("well-formed");
    }

    #[test]
    fn long_category_names_stand_upright_and_negative_bars_hang_from_zero() {
        let names = ["car", "bicycle", "motorcycle", "truck", "other-vehicle", "pedestrian"];
        let c = BarChart {
            title: "delta".into(),
            y_label: String::new(),
            categories: names.iter().map(|s| s.to_string()).collect(),
            groups: vec![BarGroup {
                name: "d".into(),
                values: vec![Some(-0.3), Some(0.2), None, None, None, None],
            }],
        };
        let f = bar_frame(&c).expect("has data");
        assert!(f.upright_labels);
        assert_eq!((f.y.lo, f.y.hi), (-0.3, 0.2));
        let r = f.bar(0, 6, 0, 1, -0.3);
        assert_eq!(r.y, f.to_py(0.0));
        assert!((r.bottom() - f.plot.bottom()).abs() < 1e-9);
        let svg = bar_svg(&c);
        assert!(svg.contains("rotate(-90)"));
        well_formed(&svg).expect("well-formed");
        let img = decode(&bar_png(&c));
        let (cx, cy) = (r.x + r.w / 2.0, r.y + r.h / 2.0);
        assert_eq!(pixel(&img, cx as u32, cy as u32), series_colour(0));
    }

    #[test]
    fn dense_curves_get_thinned_markers_on_a_full_line() {
        let points: Vec<(f64, f64)> = (0..1000).map(|i| (f64::from(i), f64::from(i % 7))).collect();
        let c = LineChart {
            title: "loss".into(),
            x_label: String::new(),
            y_label: String::new(),
            series: vec![Series { name: "ce".into(), points }],
        };
        let svg = line_svg(&c);
        // Every 20th of 1000 points (0, 20, …, 980) and the last: 51, plus the legend's.
        assert_eq!(svg.matches("<circle").count(), 52);
        let line = svg
            .lines()
            .find(|l| l.starts_with("<polyline") && l.contains("#0072b2"))
            .expect("line");
        assert_eq!(line.matches(',').count(), 1000, "the line keeps every point");
    }

    #[test]
    fn many_series_get_distinct_colour_and_marker_pairs() {
        let pairs: std::collections::HashSet<_> =
            (0..40).map(|k| (series_colour(k), MARKERS[k % MARKERS.len()] as usize)).collect();
        assert_eq!(pairs.len(), 40);
        let series = (0..12)
            .map(|k| Series {
                name: format!("method number {k}"),
                points: vec![(0.0, k as f64), (1.0, 1.0)],
            })
            .collect();
        let c = LineChart { title: "t".into(), x_label: "x".into(), y_label: "y".into(), series };
        let names: Vec<String> = c.series.iter().map(|s| s.name.clone()).collect();
        assert!(legend_rows(&names) > 1, "twelve names wrap");
        let f = line_frame(&c).expect("data");
        assert!(f.plot.h > 100.0);
        let img = decode(&line_png(&c));
        for k in 0..8 {
            assert!(count_colour(&img, series_colour(k)) > 30, "series {k} visible");
        }
    }

    #[test]
    fn the_title_is_real_text_inside_its_box() {
        let c = curve();
        let img = decode(&line_png(&c));
        // "mIoU vs noise", 13 characters in bold, centred on 400, glyph tops at 12.
        let half = (13.0 * 12.0 / 2.0) as u32;
        let (x0, x1) = (400 - half - 2, 400 + half + 2);
        let inside = dark(&img, (x0, x1, 8, 32), 120);
        assert!(inside > 150, "title ink inside its box: {inside}");
        assert_eq!(dark(&img, (0, x0 - 4, 0, 32), 250), 0, "nothing left of the title");
        assert_eq!(dark(&img, (x1 + 4, WIDTH, 0, 32), 250), 0, "nothing right of it");
        // Antialiased glyph edges: greys between ink and paper.
        let greys = (8..32)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| (80..220).contains(&pixel(&img, x, y)[0]))
            .count();
        assert!(greys > 40, "{greys} antialiased pixels");
        // The same title in another chart kind is drawn the same.
        let bars = BarChart { title: c.title.clone(), ..classes() };
        let other = decode(&bar_png(&bars));
        for y in 8..32 {
            for x in x0..x1 {
                assert_eq!(pixel(&img, x, y), pixel(&other, x, y), "({x}, {y})");
            }
        }
    }

    #[test]
    fn every_bar_and_swatch_of_the_svg_shows_its_fill_at_its_centre() {
        for c in [classes(), BarChart { title: "t".into(), ..classes() }] {
            let svg = bar_svg(&c);
            let img = decode(&bar_png(&c));
            let rects = svg_rects(&svg);
            assert!(rects.len() >= 5, "{rects:?}");
            for (x, y, w, h, fill) in rects.into_iter().filter(|r| r.2 >= 3.0 && r.3 >= 3.0) {
                let (cx, cy) = ((x + w / 2.0) as u32, (y + h / 2.0) as u32);
                assert_eq!(pixel(&img, cx, cy), fill, "rect at ({x}, {y})");
            }
        }
    }

    #[test]
    fn a_bar_too_small_to_see_writes_no_rect_of_zero_size() {
        // 1e-6 of a 395-pixel axis rounds to height 0 in the SVG, which renderers warn about.
        let c = BarChart {
            groups: vec![BarGroup { name: "G1".into(), values: vec![Some(1e-6), Some(1.0)] }],
            ..classes()
        };
        let rects = svg_rects(&bar_svg(&c));
        assert!(rects.iter().all(|r| r.2 > 0.0 && r.3 > 0.0), "{rects:?}");
        let bar = bar_frame(&c).expect("has data").bar(0, 2, 0, 1, 1e-6);
        assert!(bar.h > 0.0 && num(bar.h) == "0", "the case this test is about: {bar:?}");
    }

    #[test]
    fn hostile_labels_and_values_still_render() {
        let nasty =
            "\u{0}\u{1b}[31m\u{FFFF}\u{FFFE}<![CDATA[&]]>\u{202e}\u{4e2d}\u{1F600}".to_string();
        let c = LineChart {
            title: nasty.repeat(20),
            x_label: nasty.clone(),
            y_label: nasty.clone(),
            series: vec![
                Series { name: nasty.clone(), points: vec![(-1e308, 1e308), (1e308, -1e308)] },
                Series { name: String::new(), points: vec![(0.0, 5e-324), (f64::MAX, 0.0)] },
            ],
        };
        well_formed(&line_svg(&c)).expect("well-formed");
        assert_eq!(decode(&line_png(&c)).width, WIDTH);
        let b = BarChart {
            title: nasty.clone(),
            y_label: nasty.clone(),
            categories: vec![nasty.clone(); 300],
            groups: vec![BarGroup { name: nasty, values: vec![Some(f64::MAX); 300] }; 3],
        };
        well_formed(&bar_svg(&b)).expect("well-formed");
        assert_eq!(decode(&bar_png(&b)).height, HEIGHT);
    }

    #[test]
    fn a_chart_too_big_to_render_says_why() {
        let groups = (0..1100)
            .map(|g| BarGroup { name: format!("g{g}"), values: vec![Some(1.0); 1000] })
            .collect();
        let c = BarChart {
            title: "huge".into(),
            y_label: String::new(),
            categories: (0..1000).map(|i| i.to_string()).collect(),
            groups,
        };
        let img = decode(&bar_png(&c));
        assert_eq!((img.width, img.height), (WIDTH, HEIGHT));
        assert!(dark(&img, (60, 780, 40, 470), 230) > 400, "the frame and the reason");
    }
}
