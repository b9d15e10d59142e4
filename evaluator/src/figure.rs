//! The paper's Fig. 3 for one scan, as PNG: bird's-eye views of the ground truth, the prediction
//! and the errors side by side, then a per-class histogram of ground-truth against predicted
//! point counts, with the class names and colours as its legend.
//!
//! The panels are `plot`'s bird's-eye maps ([`plot::bev::Panel`]) with its conventions and
//! palette: forward (+x) up, left (+y) left, ground classes one pixel, objects two, exact colours;
//! range rings and all text antialiased through `plot`'s SVG layer in its embedded font. The error
//! panel shows correct points grey, ignored points dark, and wrong points as red 3×3 dots drawn
//! last so that none hides. The histogram counts the scored points only (ground truth not
//! ignore), so the two bars of a class compare like with like.
//!
//! This module draws; it does not run the model (see [`crate::infer`]).

use std::path::Path;

use lidar::{CLASS_NAMES, NUM_CLASSES, Scan};
use plot::bev::{BACKGROUND, CLASS_COLOURS, DRAW_ORDER, Panel, TEXT, object_size};
use plot::{Image, Layer, PlotError};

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
/// The widest panel side drawn (three panels side by side stay under 8192 pixels across).
const MAX_PIXELS: u32 = 2000;

/// What to draw.
#[derive(Clone, Debug)]
pub struct FigureConfig {
    /// Metres from the sensor to a panel's edge.
    pub half_extent: f32,
    /// Side of each square panel in pixels (64 to 2000).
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
    /// Drawing the text or rings, or encoding the PNG, failed.
    #[error("drawing the figure: {0}")]
    Draw(#[source] PlotError),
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
        let panel = pixels.clamp(64, MAX_PIXELS);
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
    let mut img = Image::new(lay.width, lay.height, BACKGROUND);
    let mut text = Layer::new(lay.width, lay.height);
    let mut label = |x: u32, y: u32, s: &str| text.text(f64::from(x), f64::from(y), s, TEXT);
    let r = cfg.half_extent.max(1.0);
    let scored = scan.labels.iter().filter(|&&t| t != 0).count();
    let wrong = scan.labels.iter().zip(predictions).filter(|&(&t, &p)| t != 0 && t != p).count();

    label(MARGIN, 8, &cfg.title);
    let share = 100.0 * wrong as f64 / scored.max(1) as f64;
    let labels = [
        "ground truth".to_string(),
        "prediction".to_string(),
        format!("wrong (red): {wrong}/{scored} {share:.0}%"),
    ];
    for (k, name) in labels.iter().enumerate() {
        label(lay.panel_x(k as u32), TITLE_HEIGHT + 4, name);
    }

    let panels =
        [0, 1, 2].map(|k| Panel { x0: lay.panel_x(k), y0: lay.panels_y, size: lay.panel, r });
    let mut rings = Layer::new(lay.width, lay.height);
    for p in &panels {
        p.rings(&mut rings);
    }
    img.draw(&rings).map_err(FigureError::Draw)?;
    for (panel, labels) in [(&panels[0], &scan.labels[..]), (&panels[1], predictions)] {
        for class in DRAW_ORDER {
            let (size, colour) = (object_size(class), CLASS_COLOURS[usize::from(class)]);
            for (p, _) in scan.points.iter().zip(labels).filter(|&(_, &l)| l == class) {
                panel.dot(&mut img, *p, size, colour);
            }
        }
    }
    let panel = &panels[2];
    let pairs = || scan.points.iter().zip(scan.labels.iter().zip(predictions));
    for (p, _) in pairs().filter(|&(_, (&t, _))| t == 0) {
        panel.dot(&mut img, *p, 1, UNSCORED);
    }
    for (p, _) in pairs().filter(|&(_, (&t, &q))| t != 0 && t == q) {
        panel.dot(&mut img, *p, 1, CORRECT);
    }
    for (p, _) in pairs().filter(|&(_, (&t, &q))| t != 0 && t != q) {
        panel.centred_dot(&mut img, *p, WRONG);
    }
    for p in &panels {
        p.sensor(&mut img, TEXT);
    }

    // Histogram: per class a swatch and name, the truth bar above the predicted bar.
    let counts = class_counts(&scan.labels, predictions);
    let max = counts.iter().flat_map(|&(t, p)| [t, p]).max().unwrap_or(0);
    let rect = |img: &mut Image, x: u32, y: u32, w: u32, h: u32, c: [u8; 3]| {
        img.rect(i64::from(x), i64::from(y), i64::from(w), i64::from(h), c);
    };
    let key_y = lay.hist_y - LABEL_HEIGHT + 4;
    label(MARGIN, key_y, "points per class: ");
    let key_x = MARGIN + 18 * 12;
    rect(&mut img, key_x, key_y, 24, BAR_HEIGHT, TRUTH_BAR);
    label(key_x + 30, key_y, "ground truth");
    let key_x = key_x + 30 + 13 * 12;
    rect(&mut img, key_x, key_y, 24, BAR_HEIGHT, CLASS_COLOURS[1]);
    label(key_x + 30, key_y, "prediction (class colour)");
    for (i, &(t, p)) in counts.iter().enumerate() {
        let c = i + 1;
        let y = lay.row_y(c);
        rect(&mut img, MARGIN, y + 4, 16, 16, CLASS_COLOURS[c]);
        label(MARGIN + 24, y + 5, CLASS_NAMES[i]);
        rect(&mut img, BAR_X, y + 2, lay.bar_len(t, max), BAR_HEIGHT, TRUTH_BAR);
        rect(
            &mut img,
            BAR_X,
            y + 4 + BAR_HEIGHT,
            lay.bar_len(p, max),
            BAR_HEIGHT,
            CLASS_COLOURS[c],
        );
        label(BAR_X + lay.bar_max + 8, y + 5, &format!("{t} / {p}"));
    }
    img.draw(&text).map_err(FigureError::Draw)?;
    Ok(img)
}

/// Renders the figure and writes it as PNG to `path`.
pub fn write(
    path: &Path,
    scan: &Scan,
    predictions: &[u8],
    cfg: &FigureConfig,
) -> Result<(), FigureError> {
    let png = render(scan, predictions, cfg)?.to_png().map_err(FigureError::Draw)?;
    std::fs::write(path, png).map_err(|source| FigureError::Io { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use lidar::{Dataset, ScanId};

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
        Image::from_png(png).expect("png")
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
        // The legend names are drawn as antialiased text: bright pixels in the name column of
        // every row, about as many as the name has letters, and none past the name.
        let bright = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| img.pixel(x, y).iter().all(|&v| v > 150))
                .count()
        };
        for c in 1..=10 {
            let y0 = lay.row_y(c);
            let name = CLASS_NAMES[c - 1].len() as u32;
            let lit = bright(MARGIN + 24, MARGIN + 24 + name * 12, y0, y0 + ROW);
            assert!(lit as u32 > 8 * name, "class {c}: name not drawn ({lit})");
            assert_eq!(bright(MARGIN + 24 + name * 12 + 4, BAR_X, y0, y0 + ROW), 0, "class {c}");
        }
        // The title "test: fig. 3" (12 characters) in the band above the panels.
        assert!(bright(MARGIN, MARGIN + 12 * 12, 4, TITLE_HEIGHT) > 80, "title");
        assert_eq!(bright(MARGIN + 12 * 12 + 4, lay.width, 0, TITLE_HEIGHT), 0, "past the title");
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
