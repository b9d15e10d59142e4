//! A bird's-eye picture of any scan, coloured by common class, with range rings, a title and a
//! legend (class colour, name, share of points). It is how a person checks that the synthetic
//! domains look like streets; it reads only a [`Scan`], so real scans render the same way.
//!
//! Points are exact pixel blocks in their class colour ([`Panel::dot`]: objects 2×2, ground
//! 1×1), drawn ground first so small objects stay visible; the range rings and all text are
//! antialiased SVG drawn through [`crate::svg`]. [`Panel`] is also the map of each panel of the
//! paper's Fig. 3 (`evaluator::figure`).

use lidar::{CLASS_NAMES, NUM_CLASSES, Scan};

use crate::svg::Layer;
use crate::{Image, PlotError};

/// Colour of each common class 0..=10 (0 = ignore), after SemanticKITTI's palette, brightened
/// where it would vanish on the dark background.
pub const CLASS_COLOURS: [[u8; 3]; NUM_CLASSES + 1] = [
    [110, 110, 110], // ignore
    [100, 150, 245], // car
    [100, 230, 245], // bicycle
    [30, 60, 150],   // motorcycle
    [80, 30, 180],   // truck
    [160, 120, 250], // other-vehicle
    [255, 30, 30],   // pedestrian
    [255, 0, 255],   // drivable-surface
    [150, 60, 190],  // sidewalk
    [150, 240, 80],  // terrain
    [0, 175, 0],     // vegetation
];

/// Drawing order: ground first, small objects last so they stay visible.
pub const DRAW_ORDER: [u8; NUM_CLASSES + 1] = [0, 7, 8, 9, 10, 1, 4, 5, 3, 2, 6];

/// The dark background of the maps.
pub const BACKGROUND: [u8; 3] = [16, 16, 20];
/// The range rings.
pub const RING: [u8; 3] = [48, 48, 56];
/// Text, the sensor's cross and the scale bar.
pub const TEXT: [u8; 3] = [230, 230, 230];
/// Width of the legend right of the map.
pub const LEGEND_WIDTH: u32 = 330;
/// Height of the title band above the map.
pub const TITLE_HEIGHT: u32 = 30;

/// Side of a class's point block: 2 for objects (classes 1..=6), 1 for ground and ignore.
pub fn object_size(class: u8) -> i64 {
    if (1..=6).contains(&class) { 2 } else { 1 }
}

/// One square map: its top-left corner and side in pixels, and the metres from the sensor to its
/// edge. Forward (+x) is up, left (+y) is left.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Panel {
    /// Left edge in pixels.
    pub x0: u32,
    /// Top edge in pixels.
    pub y0: u32,
    /// Side in pixels.
    pub size: u32,
    /// Metres from the sensor to the panel's edge (at least 1 is used).
    pub r: f32,
}

impl Panel {
    fn half_extent(&self) -> f32 {
        self.r.max(1.0)
    }

    /// Pixels per metre.
    pub fn px_per_m(&self) -> f32 {
        self.size as f32 / (2.0 * self.half_extent())
    }

    /// The pixel of the point `(x, y)` in metres: column from −y, row from −x.
    pub fn pixel_of(&self, x: f32, y: f32) -> (i64, i64) {
        let (r, s) = (self.half_extent(), self.px_per_m());
        let col = ((r - y) * s).floor() as i64;
        let row = ((r - x) * s).floor() as i64;
        (i64::from(self.x0) + col, i64::from(self.y0) + row)
    }

    /// Whether the pixel lies inside the panel.
    pub fn inside(&self, c: i64, row: i64) -> bool {
        let (x0, y0, n) = (i64::from(self.x0), i64::from(self.y0), i64::from(self.size));
        (x0..x0 + n).contains(&c) && (y0..y0 + n).contains(&row)
    }

    /// A `size`×`size` block with its top-left at the point's pixel, clipped to the panel.
    pub fn dot(&self, img: &mut Image, p: [f32; 3], size: i64, c: [u8; 3]) {
        let (col, row) = self.pixel_of(p[0], p[1]);
        self.block(img, col, row, size, c);
    }

    /// A 3×3 block centred on the point's pixel, clipped to the panel.
    pub fn centred_dot(&self, img: &mut Image, p: [f32; 3], c: [u8; 3]) {
        let (col, row) = self.pixel_of(p[0], p[1]);
        self.block(img, col - 1, row - 1, 3, c);
    }

    fn block(&self, img: &mut Image, col: i64, row: i64, size: i64, c: [u8; 3]) {
        for dy in 0..size {
            for dx in 0..size {
                if self.inside(col + dx, row + dy) {
                    img.put(col + dx, row + dy, c);
                }
            }
        }
    }

    /// Range rings every 10 m, antialiased and clipped to the panel, added to `layer`.
    pub fn rings(&self, layer: &mut Layer) {
        let (r, s) = (self.half_extent(), f64::from(self.px_per_m()));
        let centre = (f64::from(self.x0) + f64::from(r) * s, f64::from(self.y0) + f64::from(r) * s);
        let clip =
            (f64::from(self.x0), f64::from(self.y0), f64::from(self.size), f64::from(self.size));
        let mut ring = 10.0;
        while ring < r * 1.5 {
            layer.circle(centre, f64::from(ring) * s, RING, 1.0, Some(clip));
            ring += 10.0;
        }
    }

    /// The sensor: a cross 9 pixels wide at the panel's centre, clipped to the panel.
    pub fn sensor(&self, img: &mut Image, c: [u8; 3]) {
        let (col, row) = self.pixel_of(0.0, 0.0);
        for d in -4..=4 {
            if self.inside(col + d, row) {
                img.put(col + d, row, c);
            }
            if self.inside(col, row + d) {
                img.put(col, row + d, c);
            }
        }
    }
}

/// What to draw.
#[derive(Clone, Debug)]
pub struct BevConfig {
    /// Metres from the sensor to the picture's edge.
    pub half_extent: f32,
    /// Side of the square map in pixels (at least 64).
    pub pixels: u32,
    /// Title line above the map.
    pub title: String,
}

/// The most pixels a map side may have.
pub const MAX_PIXELS: u32 = 8192;

/// Draws a scan: forward (+x) is up, left (+y) is left. Points past the labels (or labels past
/// the points) are not drawn; labels above 10 count and draw as class 10.
pub fn render(scan: &Scan, cfg: &BevConfig) -> Result<Image, PlotError> {
    let map = cfg.pixels.clamp(64, MAX_PIXELS);
    let height = (map + TITLE_HEIGHT).max(TITLE_HEIGHT + 40 + 22 * (NUM_CLASSES as u32 + 3));
    let mut img = Image::new(map + LEGEND_WIDTH, height, BACKGROUND);
    let panel = Panel { x0: 0, y0: TITLE_HEIGHT, size: map, r: cfg.half_extent };
    let mut rings = Layer::new(img.width, img.height);
    panel.rings(&mut rings);
    img.draw(&rings)?;

    let mut counts = [0usize; NUM_CLASSES + 1];
    for &l in &scan.labels {
        counts[usize::from(l).min(NUM_CLASSES)] += 1;
    }
    for class in DRAW_ORDER {
        let colour = CLASS_COLOURS[usize::from(class)];
        for (p, &l) in scan.points.iter().zip(&scan.labels) {
            if l.min(NUM_CLASSES as u8) == class {
                panel.dot(&mut img, *p, object_size(class), colour);
            }
        }
    }
    panel.sensor(&mut img, TEXT);

    let mut text = Layer::new(img.width, img.height);
    text.text(8.0, 8.0, &cfg.title, TEXT);
    let lx = i64::from(map) + 16;
    let mut ly = i64::from(TITLE_HEIGHT) + 10;
    text.text(lx as f64, ly as f64, &format!("{} points", scan.len()), TEXT);
    ly += 28;
    let total = scan.len().max(1) as f64;
    let mut legend: Vec<(usize, &str)> =
        CLASS_NAMES.iter().enumerate().map(|(i, n)| (i + 1, *n)).collect();
    legend.push((0, "ignore"));
    for (class, name) in legend {
        img.rect(lx, ly, 16, 16, CLASS_COLOURS[class]);
        let share = 100.0 * counts[class] as f64 / total;
        text.text((lx + 24) as f64, (ly + 1) as f64, &format!("{name:<16}{share:5.1}%"), TEXT);
        ly += 22;
    }
    // A 10 m scale bar.
    ly += 12;
    let bar = (10.0 * panel.px_per_m()) as i64;
    img.rect(lx, ly + 4, bar, 3, TEXT);
    text.text((lx + bar + 8) as f64, ly as f64, "10 m", TEXT);
    img.draw(&text)?;
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lidar::{Dataset, ScanId};

    fn scan() -> Scan {
        Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: "00".into(), frame: 0 },
            // A car 10 m ahead, a pedestrian 5 m to the left, road under the sensor's right.
            points: vec![[10.0, 0.0, -1.0], [0.0, 5.0, -1.0], [-3.0, -3.0, -1.7]],
            remission: vec![0.5; 3],
            labels: vec![1, 6, 7],
        }
    }

    /// Pixels within 40 of `c` on every channel in the box `x0..x1 × y0..y1`.
    fn near(img: &Image, (x0, x1, y0, y1): (u32, u32, u32, u32), c: [u8; 3]) -> usize {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| img.pixel(x, y).iter().zip(c).all(|(&a, b)| a.abs_diff(b) <= 40))
            .count()
    }

    #[test]
    fn points_land_where_they_should_in_their_colours() {
        let cfg = BevConfig { half_extent: 20.0, pixels: 400, title: "test".into() };
        let img = render(&scan(), &cfg).expect("renders");
        assert_eq!((img.width, img.height), (400 + LEGEND_WIDTH, 430));
        // 10 px per metre; the sensor is at column 200, row 200 + title.
        let t = TITLE_HEIGHT;
        assert_eq!(img.pixel(200, 100 + t), CLASS_COLOURS[1], "car ahead is up");
        assert_eq!(
            img.pixel(200 - 50, 200 + t),
            CLASS_COLOURS[6],
            "pedestrian on the left is left"
        );
        assert_eq!(img.pixel(200 + 30, 200 + 30 + t), CLASS_COLOURS[7]);
        // Objects are drawn 2×2, ground 1×1.
        assert_eq!(img.pixel(201, 101 + t), CLASS_COLOURS[1]);
        assert_eq!(img.pixel(231, 231 + t), BACKGROUND);
        // The sensor's cross, exact.
        assert_eq!(img.pixel(200 + 4, 200 + t), TEXT);
        assert_eq!(img.pixel(200, 200 - 4 + t), TEXT);
    }

    #[test]
    fn range_rings_are_antialiased_circles_inside_the_map() {
        let cfg = BevConfig { half_extent: 20.0, pixels: 400, title: String::new() };
        let img = render(&scan(), &cfg).expect("renders");
        let t = TITLE_HEIGHT;
        // Rings at 10 and 20 m: 100 and 200 px from the sensor at (200, 200 + title).
        let lum = |x: u32, y: u32| img.pixel(x, y).iter().map(|&v| u32::from(v)).sum::<u32>();
        let bg = BACKGROUND.iter().map(|&v| u32::from(v)).sum::<u32>();
        let ring_row = |dy: u32| (lum(200, 200 + t - dy) + lum(200, 200 + t - dy - 1)).max(1);
        assert!(ring_row(100) > 2 * bg + 20, "10 m ring ahead");
        assert!(lum(300, 200 + t) + lum(299, 200 + t) > 2 * bg + 20, "10 m ring right");
        assert_eq!(img.pixel(250, 200 + t), BACKGROUND, "between the rings");
        // Nothing of the rings spills into the legend.
        let spill = (t..430).flat_map(|y| (400..410).map(move |x| (x, y)));
        assert!(spill.clone().all(|(x, y)| img.pixel(x, y) == BACKGROUND));
        assert!(near(&img, (0, 400, t, 430), RING) > 1000, "rings drawn in the ring colour");
    }

    #[test]
    fn legend_and_title_are_drawn_as_text_and_png_round_trips() {
        let cfg =
            BevConfig { half_extent: 20.0, pixels: 200, title: "synthetic-kitti val #0".into() };
        let img = render(&scan(), &cfg).expect("renders");
        // The title: 22 characters from x 8, glyph tops at y 8.
        let title = near(&img, (8, 8 + 22 * 12, 4, TITLE_HEIGHT), TEXT);
        assert!(title > 100, "title: {title} text pixels");
        assert_eq!(near(&img, (8 + 22 * 12 + 4, 200, 0, TITLE_HEIGHT), TEXT), 0, "past the title");
        assert!(near(&img, (200, 200 + LEGEND_WIDTH, TITLE_HEIGHT, img.height), TEXT) > 800);
        // Antialiased text: pixels between text and background exist.
        let blends = (0..TITLE_HEIGHT)
            .flat_map(|y| (0..200).map(move |x| (x, y)))
            .filter(|&(x, y)| (60..200).contains(&img.pixel(x, y)[0]))
            .count();
        assert!(blends > 20, "{blends} blended pixels");
        // Each legend swatch shows its class colour.
        let swatch = |k: u32| img.pixel(200 + 16 + 8, TITLE_HEIGHT + 10 + 28 + 22 * k + 8);
        assert_eq!(swatch(0), CLASS_COLOURS[1]);
        assert_eq!(swatch(9), CLASS_COLOURS[10]);
        assert_eq!(swatch(10), CLASS_COLOURS[0]);

        let png = img.to_png().expect("encodes");
        assert_eq!(Image::from_png(&png).expect("decodes"), img);
    }

    #[test]
    fn odd_scans_and_sizes_do_not_fail() {
        let mut s = scan();
        s.labels = vec![200, 6];
        s.points.push([f32::NAN, f32::INFINITY, 0.0]);
        let cfg = BevConfig { half_extent: -3.0, pixels: 0, title: "\u{0}<&>".into() };
        let img = render(&s, &cfg).expect("renders");
        assert_eq!(img.width, 64 + LEGEND_WIDTH);
    }
}
