//! The paper's Fig. 3 for one scan, as PNG: bird's-eye views of the ground truth, the prediction
//! and the errors side by side, then a per-class histogram of ground-truth against predicted
//! point counts, with the class names and colours as its legend.
//!
//! The panels use trainer's bird's-eye conventions and palette (`trainer::data::synth::bev`):
//! forward (+x) up, left (+y) left, ground classes one pixel, objects two. The error panel shows
//! correct points grey, ignored points dark, and wrong points as red 3×3 dots drawn last so that
//! none hides. The histogram counts the scored points only (ground truth not ignore), so the two
//! bars of a class compare like with like.
//!
//! This module draws; it does not run the model (see [`crate::infer`]).

use std::path::Path;

use trainer::data::synth::bev::{CLASS_COLOURS, Image, text};
use trainer::data::{CLASS_NAMES, DataError, NUM_CLASSES, Scan};

const BACKGROUND: [u8; 3] = [16, 16, 20];
const RING: [u8; 3] = [48, 48, 56];
const TEXT: [u8; 3] = [230, 230, 230];
/// Colour of a wrongly predicted point in the error panel.
pub const WRONG: [u8; 3] = [255, 0, 0];
/// Colour of a correctly predicted point in the error panel.
pub const CORRECT: [u8; 3] = [120, 120, 128];
/// Colour of an ignored (unscored) point in the error panel.
pub const UNSCORED: [u8; 3] = [52, 52, 60];
/// Colour of the ground-truth bars; the predicted bars take their class's colour.
pub const TRUTH_BAR: [u8; 3] = [200, 200, 200];

const MARGIN: u32 = 10;
const TITLE_HEIGHT: u32 = 30;
const LABEL_HEIGHT: u32 = 24;
const GAP: u32 = 10;
/// Pixels per histogram row (one class).
const ROW: u32 = 30;
const BAR_HEIGHT: u32 = 10;
/// Where the bars start, right of the swatch and the name.
const BAR_X: u32 = MARGIN + 24 + 17 * 12;
/// Room right of the longest bar for its counts.
const COUNT_WIDTH: u32 = 26 * 12;
/// Drawing order: ground first, small objects last so they stay visible (as in `bev`).
const DRAW_ORDER: [u8; NUM_CLASSES + 1] = [0, 7, 8, 9, 10, 1, 4, 5, 3, 2, 6];

/// What to draw.
#[derive(Clone, Debug)]
pub struct FigureConfig {
    /// Metres from the sensor to a panel's edge.
    pub half_extent: f32,
    /// Side of each square panel in pixels (at least 64).
    pub pixels: u32,
    /// Title line.
    pub title: String,
}

/// Why a figure could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Predictions that do not cover the scan's points.
    #[error("{points} points but {predictions} predictions")]
    LengthMismatch {
        /// Points (and labels) of the scan.
        points: usize,
        /// Predictions given.
        predictions: usize,
    },
    /// A class outside 0..=10.
    #[error("{what} {label} at point {index} is outside 0..=10")]
    LabelOutOfRange {
        /// `ground truth` or `prediction`.
        what: &'static str,
        /// The label.
        label: u8,
        /// Where.
        index: usize,
    },
    /// PNG encoding failed.
    #[error("encoding the figure: {0}")]
    Encode(#[source] DataError),
    /// The file could not be written.
    #[error("write {path}: {source}")]
    Io {
        /// Where.
        path: std::path::PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// Per-class point counts of the scored points: `(truth, predicted)` for classes 1..=10.
pub fn class_counts(truth: &[u8], predictions: &[u8]) -> [(u64, u64); NUM_CLASSES] {
    let mut counts = [(0u64, 0u64); NUM_CLASSES];
    for (&t, &p) in truth.iter().zip(predictions) {
        if t == 0 || usize::from(t) > NUM_CLASSES {
            continue;
        }
        counts[usize::from(t) - 1].0 += 1;
        if (1..=NUM_CLASSES).contains(&usize::from(p)) {
            counts[usize::from(p) - 1].1 += 1;
        }
    }
    counts
}

/// The layout, shared by [`render`] and the tests.
#[derive(Clone, Copy, Debug)]
struct Layout {
    panel: u32,
    panels_y: u32,
    hist_y: u32,
    bar_max: u32,
    width: u32,
    height: u32,
}

impl Layout {
    fn new(pixels: u32) -> Layout {
        let panel = pixels.max(64);
        let width = (3 * panel + 2 * GAP + 2 * MARGIN).max(BAR_X + 200 + COUNT_WIDTH + MARGIN);
        let panels_y = TITLE_HEIGHT + LABEL_HEIGHT;
        let hist_y = panels_y + panel + GAP + LABEL_HEIGHT;
        let height = hist_y + ROW * NUM_CLASSES as u32 + MARGIN;
        let bar_max = width - BAR_X - COUNT_WIDTH - MARGIN;
        Layout { panel, panels_y, hist_y, bar_max, width, height }
    }

    /// Left edge of panel `k` (0 truth, 1 prediction, 2 errors).
    fn panel_x(&self, k: u32) -> u32 {
        MARGIN + k * (self.panel + GAP)
    }

    /// Top of class `c`'s (1..=10) histogram row.
    fn row_y(&self, c: usize) -> u32 {
        self.hist_y + ROW * (c as u32 - 1)
    }

    /// Length in pixels of a bar of `count` when the largest count is `max`.
    fn bar_len(&self, count: u64, max: u64) -> u32 {
        if max == 0 {
            0
        } else {
            ((count as f64 / max as f64) * f64::from(self.bar_max)).round() as u32
        }
    }
}

/// Draws the figure of `scan` (its labels are the ground truth) and `predictions`.
pub fn render(scan: &Scan, predictions: &[u8], cfg: &FigureConfig) -> Result<Image, FigureError> {
    if predictions.len() != scan.len() || scan.labels.len() != scan.len() {
        return Err(FigureError::LengthMismatch {
            points: scan.len(),
            predictions: predictions.len(),
        });
    }
    let bad = |what, labels: &[u8]| {
        labels
            .iter()
            .position(|&l| usize::from(l) > NUM_CLASSES)
            .map(|index| FigureError::LabelOutOfRange { what, label: labels[index], index })
    };
    if let Some(e) = bad("ground truth", &scan.labels).or_else(|| bad("prediction", predictions)) {
        return Err(e);
    }
    let lay = Layout::new(cfg.pixels);
    let mut img = Canvas::new(lay.width, lay.height);
    let r = cfg.half_extent.max(1.0);
    let scored = scan.labels.iter().filter(|&&t| t != 0).count();
    let wrong = scan.labels.iter().zip(predictions).filter(|&(&t, &p)| t != 0 && t != p).count();

    img.text(MARGIN, 8, &cfg.title);
    let share = 100.0 * wrong as f64 / scored.max(1) as f64;
    let labels = [
        "ground truth".to_string(),
        "prediction".to_string(),
        format!("wrong (red): {wrong}/{scored} {share:.0}%"),
    ];
    for (k, label) in labels.iter().enumerate() {
        img.text(lay.panel_x(k as u32), TITLE_HEIGHT + 4, label);
    }

    let panel = Panel { x0: lay.panel_x(0), y0: lay.panels_y, size: lay.panel, r };
    img.panel_frame(&panel);
    for class in DRAW_ORDER {
        let size = object_size(class);
        for (p, _) in scan.points.iter().zip(&scan.labels).filter(|&(_, &l)| l == class) {
            img.dot(&panel, *p, size, CLASS_COLOURS[usize::from(class)]);
        }
    }
    let panel = Panel { x0: lay.panel_x(1), ..panel };
    img.panel_frame(&panel);
    for class in DRAW_ORDER {
        let size = object_size(class);
        for (p, _) in scan.points.iter().zip(predictions).filter(|&(_, &l)| l == class) {
            img.dot(&panel, *p, size, CLASS_COLOURS[usize::from(class)]);
        }
    }
    let panel = Panel { x0: lay.panel_x(2), ..panel };
    img.panel_frame(&panel);
    let pairs = || scan.points.iter().zip(scan.labels.iter().zip(predictions));
    for (p, _) in pairs().filter(|&(_, (&t, _))| t == 0) {
        img.dot(&panel, *p, 1, UNSCORED);
    }
    for (p, _) in pairs().filter(|&(_, (&t, &q))| t != 0 && t == q) {
        img.dot(&panel, *p, 1, CORRECT);
    }
    for (p, _) in pairs().filter(|&(_, (&t, &q))| t != 0 && t != q) {
        img.centred_dot(&panel, *p, WRONG);
    }
    for k in 0..3 {
        img.sensor(&Panel { x0: lay.panel_x(k), ..panel });
    }

    // Histogram: per class a swatch and name, the truth bar above the predicted bar.
    let counts = class_counts(&scan.labels, predictions);
    let max = counts.iter().flat_map(|&(t, p)| [t, p]).max().unwrap_or(0);
    img.text(MARGIN, lay.hist_y - LABEL_HEIGHT + 4, "points per class: ");
    let key_x = MARGIN + 18 * 12;
    img.rect(key_x, lay.hist_y - LABEL_HEIGHT + 4, 24, BAR_HEIGHT, TRUTH_BAR);
    img.text(key_x + 30, lay.hist_y - LABEL_HEIGHT + 4, "ground truth");
    let key_x = key_x + 30 + 13 * 12;
    img.rect(key_x, lay.hist_y - LABEL_HEIGHT + 4, 24, BAR_HEIGHT, CLASS_COLOURS[1]);
    img.text(key_x + 30, lay.hist_y - LABEL_HEIGHT + 4, "prediction (class colour)");
    for (i, &(t, p)) in counts.iter().enumerate() {
        let c = i + 1;
        let y = lay.row_y(c);
        img.rect(MARGIN, y + 4, 16, 16, CLASS_COLOURS[c]);
        img.text(MARGIN + 24, y + 5, CLASS_NAMES[i]);
        img.rect(BAR_X, y + 2, lay.bar_len(t, max), BAR_HEIGHT, TRUTH_BAR);
        img.rect(BAR_X, y + 4 + BAR_HEIGHT, lay.bar_len(p, max), BAR_HEIGHT, CLASS_COLOURS[c]);
        img.text(BAR_X + lay.bar_max + 8, y + 5, &format!("{t} / {p}"));
    }
    Ok(img.0)
}

/// Renders the figure and writes it as PNG to `path`.
pub fn write(
    path: &Path,
    scan: &Scan,
    predictions: &[u8],
    cfg: &FigureConfig,
) -> Result<(), FigureError> {
    let png = render(scan, predictions, cfg)?.to_png().map_err(FigureError::Encode)?;
    std::fs::write(path, png).map_err(|source| FigureError::Io { path: path.to_path_buf(), source })
}

fn object_size(class: u8) -> i64 {
    if (1..=6).contains(&class) { 2 } else { 1 }
}

/// One square map panel: its top-left corner, side and half-extent in metres.
#[derive(Clone, Copy, Debug)]
struct Panel {
    x0: u32,
    y0: u32,
    size: u32,
    r: f32,
}

impl Panel {
    /// Pixel of a point: column from −y, row from −x.
    fn pixel_of(&self, x: f32, y: f32) -> (i64, i64) {
        let s = self.size as f32 / (2.0 * self.r);
        let col = ((self.r - y) * s).floor() as i64;
        let row = ((self.r - x) * s).floor() as i64;
        (i64::from(self.x0) + col, i64::from(self.y0) + row)
    }

    fn inside(&self, c: i64, row: i64) -> bool {
        let (x0, y0, n) = (i64::from(self.x0), i64::from(self.y0), i64::from(self.size));
        (x0..x0 + n).contains(&c) && (y0..y0 + n).contains(&row)
    }
}

/// An [`Image`] with the few drawing operations the figure needs.
struct Canvas(Image);

impl Canvas {
    fn new(width: u32, height: u32) -> Canvas {
        let rgb = BACKGROUND.repeat(width as usize * height as usize);
        Canvas(Image { width, height, rgb })
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        let img = &mut self.0;
        if x >= 0 && y >= 0 && x < i64::from(img.width) && y < i64::from(img.height) {
            let i = (y as usize * img.width as usize + x as usize) * 3;
            img.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x: u32, y: u32, w: u32, h: u32, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(i64::from(xx), i64::from(yy), c);
            }
        }
    }

    fn text(&mut self, x: u32, y: u32, s: &str) {
        text(&mut self.0, i64::from(x), i64::from(y), s, TEXT);
    }

    /// Range rings every 10 m, clipped to the panel.
    fn panel_frame(&mut self, panel: &Panel) {
        let px_per_m = panel.size as f32 / (2.0 * panel.r);
        let mut ring = 10.0;
        while ring < panel.r * 1.5 {
            let steps = (ring * px_per_m * 8.0) as usize + 16;
            for k in 0..steps {
                let a = k as f32 / steps as f32 * std::f32::consts::TAU;
                let (c, row) = panel.pixel_of(ring * a.cos(), ring * a.sin());
                if panel.inside(c, row) {
                    self.put(c, row, RING);
                }
            }
            ring += 10.0;
        }
    }

    /// A `size`×`size` dot with its top-left at the point's pixel, clipped to the panel.
    fn dot(&mut self, panel: &Panel, p: [f32; 3], size: i64, c: [u8; 3]) {
        let (col, row) = panel.pixel_of(p[0], p[1]);
        for dy in 0..size {
            for dx in 0..size {
                if panel.inside(col + dx, row + dy) {
                    self.put(col + dx, row + dy, c);
                }
            }
        }
    }

    /// A 3×3 dot centred on the point's pixel, clipped to the panel.
    fn centred_dot(&mut self, panel: &Panel, p: [f32; 3], c: [u8; 3]) {
        let (col, row) = panel.pixel_of(p[0], p[1]);
        for dy in -1..=1 {
            for dx in -1..=1 {
                if panel.inside(col + dx, row + dy) {
                    self.put(col + dx, row + dy, c);
                }
            }
        }
    }

    /// The sensor: a white cross at the panel's centre.
    fn sensor(&mut self, panel: &Panel) {
        let (c, row) = panel.pixel_of(0.0, 0.0);
        for d in -4..=4 {
            if panel.inside(c + d, row) {
                self.put(c + d, row, TEXT);
            }
            if panel.inside(c, row + d) {
                self.put(c, row + d, TEXT);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trainer::data::{Dataset, ScanId};

    /// A car 10 m ahead predicted as truck (wrong), a pedestrian 5 m left predicted right, road
    /// points behind the sensor, and an ignored point.
    fn scan() -> (Scan, Vec<u8>) {
        let mut points = vec![[10.0, 0.0, -1.0], [0.0, 5.0, -1.0], [-15.0, 15.0, 0.0]];
        let mut labels = vec![1, 6, 0];
        let mut pred = vec![4, 6, 7];
        // 30 road points predicted road, 10 of them predicted sidewalk.
        for k in 0..30 {
            points.push([-5.0, -10.0 + 0.5 * k as f32, -1.7]);
            labels.push(7);
            pred.push(if k < 10 { 8 } else { 7 });
        }
        let scan = Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: "08".into(), frame: 0 },
            remission: vec![0.0; points.len()],
            points,
            labels,
        };
        (scan, pred)
    }

    fn cfg() -> FigureConfig {
        FigureConfig { half_extent: 20.0, pixels: 200, title: "test: fig. 3".into() }
    }

    /// Decodes the PNG bytes back into an image.
    fn decode(png: &[u8]) -> Image {
        let mut reader = png::Decoder::new(std::io::Cursor::new(png)).read_info().expect("png");
        let mut buf = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("frame");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        Image { width: info.width, height: info.height, rgb: buf }
    }

    fn written() -> Image {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("fig3.png");
        let (scan, pred) = scan();
        write(&path, &scan, &pred, &cfg()).expect("writes");
        decode(&std::fs::read(&path).expect("read back"))
    }

    #[test]
    fn panels_show_truth_prediction_and_the_wrong_point_in_red() {
        let img = written();
        let lay = Layout::new(200);
        assert_eq!((img.width, img.height), (lay.width, lay.height));
        // 5 px per metre: the car at 10 m ahead is column 100, row 50 of each panel.
        let at = |k: u32, col: u32, row: u32| img.pixel(lay.panel_x(k) + col, lay.panels_y + row);
        assert_eq!(at(0, 100, 50), CLASS_COLOURS[1], "truth: car");
        assert_eq!(at(1, 100, 50), CLASS_COLOURS[4], "prediction: truck");
        assert_eq!(at(2, 100, 50), WRONG, "error panel: the car is wrong");
        // The red dot is 3×3 around it.
        assert_eq!(at(2, 99, 49), WRONG);
        assert_eq!(at(2, 101, 51), WRONG);
        // The pedestrian (5 m left: column 75, row 100) is right: grey in the error panel.
        assert_eq!(at(0, 75, 100), CLASS_COLOURS[6]);
        assert_eq!(at(2, 75, 100), CORRECT);
        // The ignored point at (−15, 15): column 25, row 175.
        assert_eq!(at(0, 25, 175), CLASS_COLOURS[0]);
        assert_eq!(at(1, 25, 175), CLASS_COLOURS[7], "ignored points still get a prediction");
        assert_eq!(at(2, 25, 175), UNSCORED);
        // A road point predicted sidewalk (k = 0 at y = −10: column 150, row 125) and a right one
        // (k = 29 at y = 4.5: column 77, row 125).
        assert_eq!(at(2, 150, 125), WRONG);
        assert_eq!(at(1, 150, 125), CLASS_COLOURS[8]);
        assert_eq!(at(2, 77, 125), CORRECT);
        // Nothing drawn outside the points: an empty spot of the error panel is background.
        assert_eq!(at(2, 180, 20), BACKGROUND);
    }

    /// Run length of `colour` from `x` rightwards along row `y`.
    fn run(img: &Image, x: u32, y: u32, colour: [u8; 3]) -> u32 {
        (x..img.width).take_while(|&xx| img.pixel(xx, y) == colour).count() as u32
    }

    #[test]
    fn histogram_bars_are_proportional_to_the_counts() {
        let img = written();
        let lay = Layout::new(200);
        let (scan, pred) = scan();
        let counts = class_counts(&scan.labels, &pred);
        // Scored points: car 1 (pred truck), pedestrian 1, road 30 (10 predicted sidewalk).
        assert_eq!(counts[0], (1, 0));
        assert_eq!(counts[3], (0, 1));
        assert_eq!(counts[5], (1, 1));
        assert_eq!(counts[6], (30, 20));
        assert_eq!(counts[7], (0, 10));
        let truth_bar = |c: usize| run(&img, BAR_X, lay.row_y(c) + 2 + BAR_HEIGHT / 2, TRUTH_BAR);
        let pred_bar =
            |c: usize| run(&img, BAR_X, lay.row_y(c) + 4 + BAR_HEIGHT * 3 / 2, CLASS_COLOURS[c]);
        // The largest count (road truth, 30) spans the full bar width.
        assert_eq!(truth_bar(7), lay.bar_max);
        assert_eq!(pred_bar(7), (lay.bar_max as f64 * 20.0 / 30.0).round() as u32);
        assert_eq!(pred_bar(8), (lay.bar_max as f64 * 10.0 / 30.0).round() as u32);
        assert_eq!(truth_bar(1), (lay.bar_max as f64 / 30.0).round() as u32);
        assert_eq!(pred_bar(1), 0, "no car predicted");
        assert_eq!(truth_bar(10), 0);
        // Each row's swatch shows its class colour.
        for (c, colour) in CLASS_COLOURS.iter().enumerate().skip(1) {
            assert_eq!(img.pixel(MARGIN + 8, lay.row_y(c) + 12), *colour);
        }
        // The legend names are drawn: text pixels in the name column of every row.
        for c in 1..=10 {
            let y0 = lay.row_y(c);
            let lit = (y0..y0 + ROW)
                .flat_map(|y| (MARGIN + 24..BAR_X).map(move |x| (x, y)))
                .filter(|&(x, y)| img.pixel(x, y) == TEXT)
                .count();
            assert!(lit > 20, "class {c}: name not drawn");
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let (scan, mut pred) = scan();
        let e = render(&scan, &pred[1..], &cfg()).expect_err("length");
        assert!(matches!(e, FigureError::LengthMismatch { points: 33, predictions: 32 }), "{e}");
        pred[2] = 11;
        let e = render(&scan, &pred, &cfg()).expect_err("label");
        assert!(e.to_string().contains("prediction 11 at point 2"), "{e}");
        let e = write(Path::new("/nonexistent/dir/f.png"), &scan, &scan.labels, &cfg())
            .expect_err("io");
        assert!(e.to_string().contains("/nonexistent/dir/f.png"), "{e}");
    }
}
