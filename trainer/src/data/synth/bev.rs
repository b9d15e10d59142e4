//! A bird's-eye picture of any scan, coloured by common class, with range rings, a title and a
//! legend (class colour, name, share of points), encoded as PNG. It lives beside the generator
//! because it is how a person checks that the synthetic domains look like streets; it reads only
//! a [`Scan`], so real scans render the same way.
//!
//! The legend text uses a hand-drawn 5×7 bitmap font (letters are drawn as capitals).

use crate::data::error::{DataError, Result};
use crate::data::labels::{CLASS_NAMES, NUM_CLASSES};
use crate::data::scan::Scan;

/// An RGB picture, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    fn new(width: u32, height: u32, fill: [u8; 3]) -> Image {
        let mut rgb = Vec::with_capacity(width as usize * height as usize * 3);
        for _ in 0..width as usize * height as usize {
            rgb.extend_from_slice(&fill);
        }
        Image { width, height, rgb }
    }

    /// The colour at `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height) {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// Encodes the picture as PNG.
    pub fn to_png(&self) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        let bad = |e: png::EncodingError| DataError::invalid("png", e.to_string());
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(bad)?;
        writer.write_image_data(&self.rgb).map_err(bad)?;
        writer.finish().map_err(bad)?;
        Ok(out)
    }
}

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
const DRAW_ORDER: [u8; NUM_CLASSES + 1] = [0, 7, 8, 9, 10, 1, 4, 5, 3, 2, 6];

const BACKGROUND: [u8; 3] = [16, 16, 20];
const RING: [u8; 3] = [48, 48, 56];
const TEXT: [u8; 3] = [230, 230, 230];
const LEGEND_WIDTH: u32 = 330;
const TITLE_HEIGHT: u32 = 30;
const SCALE: i64 = 2;

/// What to draw.
#[derive(Clone, Debug)]
pub struct BevConfig {
    /// Metres from the sensor to the picture's edge.
    pub half_extent: f32,
    /// Side of the square map in pixels.
    pub pixels: u32,
    /// Title line above the map.
    pub title: String,
}

/// Draws a scan: forward (+x) is up, left (+y) is left.
pub fn render(scan: &Scan, cfg: &BevConfig) -> Image {
    let map = cfg.pixels.max(64);
    let height = (map + TITLE_HEIGHT).max(TITLE_HEIGHT + 40 + 22 * (NUM_CLASSES as u32 + 3));
    let mut img = Image::new(map + LEGEND_WIDTH, height, BACKGROUND);
    let r = cfg.half_extent.max(1.0);
    let px_per_m = map as f32 / (2.0 * r);
    let to_px = |x: f32, y: f32| -> (i64, i64) {
        let col = ((r - y) * px_per_m).floor() as i64;
        let row = ((r - x) * px_per_m).floor() as i64 + i64::from(TITLE_HEIGHT);
        (col, row)
    };
    let inside = |c: i64, row: i64| {
        c >= 0
            && c < i64::from(map)
            && row >= i64::from(TITLE_HEIGHT)
            && row < i64::from(map + TITLE_HEIGHT)
    };

    // Range rings every 10 m.
    let mut ring = 10.0;
    while ring < r * 1.5 {
        let steps = (ring * px_per_m * 8.0) as usize + 16;
        for k in 0..steps {
            let a = k as f32 / steps as f32 * std::f32::consts::TAU;
            let (c, row) = to_px(ring * a.cos(), ring * a.sin());
            if inside(c, row) {
                img.put(c, row, RING);
            }
        }
        ring += 10.0;
    }

    let mut counts = [0usize; NUM_CLASSES + 1];
    for &l in &scan.labels {
        counts[usize::from(l).min(NUM_CLASSES)] += 1;
    }
    for class in DRAW_ORDER {
        let colour = CLASS_COLOURS[usize::from(class)];
        let size = if (1..=6).contains(&class) { 2 } else { 1 };
        for (p, &l) in scan.points.iter().zip(&scan.labels) {
            if l.min(NUM_CLASSES as u8) != class {
                continue;
            }
            let (c, row) = to_px(p[0], p[1]);
            for dy in 0..size {
                for dx in 0..size {
                    if inside(c + dx, row + dy) {
                        img.put(c + dx, row + dy, colour);
                    }
                }
            }
        }
    }
    // The sensor: a white cross.
    let (c, row) = to_px(0.0, 0.0);
    for d in -4..=4 {
        img.put(c + d, row, TEXT);
        img.put(c, row + d, TEXT);
    }

    text(&mut img, 8, 8, &cfg.title, TEXT);
    let lx = i64::from(map) + 16;
    let mut ly = i64::from(TITLE_HEIGHT) + 10;
    text(&mut img, lx, ly, &format!("{} points", scan.len()), TEXT);
    ly += 28;
    let total = scan.len().max(1) as f64;
    let mut legend: Vec<(usize, &str)> =
        CLASS_NAMES.iter().enumerate().map(|(i, n)| (i + 1, *n)).collect();
    legend.push((0, "ignore"));
    for (class, name) in legend {
        img.rect(lx, ly, 16, 16, CLASS_COLOURS[class]);
        let share = 100.0 * counts[class] as f64 / total;
        text(&mut img, lx + 24, ly + 1, &format!("{name:<16}{share:5.1}%"), TEXT);
        ly += 22;
    }
    // A 10 m scale bar.
    ly += 12;
    let bar = (10.0 * px_per_m) as i64;
    img.rect(lx, ly + 4, bar, 3, TEXT);
    text(&mut img, lx + bar + 8, ly, "10 m", TEXT);
    img
}

/// Draws `s` at `(x, y)` in the 5×7 font at twice its size.
pub fn text(img: &mut Image, x: i64, y: i64, s: &str, colour: [u8; 3]) {
    let mut cx = x;
    for ch in s.chars() {
        let rows = glyph(ch);
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..5 {
                if bits & (0x10 >> rx) != 0 {
                    img.rect(cx + rx * SCALE, y + ry as i64 * SCALE, SCALE, SCALE, colour);
                }
            }
        }
        cx += 6 * SCALE;
    }
}

/// The 5×7 bitmap of a character: seven rows, the high bit of five the leftmost pixel. Letters of
/// either case are drawn as capitals; characters without a glyph are drawn as `?`.
pub fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        ' ' => [0; 7],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        _ => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::labels::Dataset;
    use crate::data::scan::ScanId;

    fn scan() -> Scan {
        Scan {
            id: ScanId { dataset: Dataset::SemanticKitti, sequence: "00".into(), frame: 0 },
            // A car 10 m ahead, a pedestrian 5 m to the left, road under the sensor's right.
            points: vec![[10.0, 0.0, -1.0], [0.0, 5.0, -1.0], [-3.0, -3.0, -1.7]],
            remission: vec![0.5; 3],
            labels: vec![1, 6, 7],
        }
    }

    #[test]
    fn points_land_where_they_should_in_their_colours() {
        let cfg = BevConfig { half_extent: 20.0, pixels: 400, title: "test".into() };
        let img = render(&scan(), &cfg);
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
    }

    #[test]
    fn legend_and_title_are_drawn_and_png_round_trips() {
        let cfg =
            BevConfig { half_extent: 20.0, pixels: 200, title: "synthetic-kitti val #0".into() };
        let img = render(&scan(), &cfg);
        let lit = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| img.pixel(x, y) == TEXT)
                .count()
        };
        assert!(lit(0, 200, 0, TITLE_HEIGHT) > 50, "title");
        assert!(lit(200, 200 + LEGEND_WIDTH, TITLE_HEIGHT, img.height) > 500, "legend");
        // Each legend swatch shows its class colour.
        let swatch = |k: u32| img.pixel(200 + 16 + 8, TITLE_HEIGHT + 10 + 28 + 22 * k + 8);
        assert_eq!(swatch(0), CLASS_COLOURS[1]);
        assert_eq!(swatch(9), CLASS_COLOURS[10]);
        assert_eq!(swatch(10), CLASS_COLOURS[0]);

        let png = img.to_png().unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let mut reader = png::Decoder::new(std::io::Cursor::new(png)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (img.width, img.height));
        assert_eq!(&buf[..info.buffer_size()], &img.rgb[..]);
    }

    #[test]
    fn the_font_covers_the_legend() {
        let unknown = glyph('\u{1}');
        for name in
            CLASS_NAMES.iter().chain(&["ignore", "synthetic-nuscenes target #12: 100.0% 10 m"])
        {
            for c in name.chars() {
                assert!(c == '?' || glyph(c) != unknown, "no glyph for {c:?}");
            }
        }
        // Glyphs fit five columns.
        for c in ('A'..='Z').chain('0'..='9') {
            assert!(glyph(c).iter().all(|r| *r < 0x20), "{c}");
        }
    }
}
