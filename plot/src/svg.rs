//! SVG to pixels through resvg, with the one embedded font, and [`Layer`]: text and antialiased
//! strokes drawn over an [`Image`].
//!
//! Text metrics are the charts' and bird's-eye views' layout unit: at [`FONT_SIZE`] 20 px,
//! DejaVu Sans Mono advances 12.04 px a character ([`ADVANCE`] 12 is what layouts count) and its
//! capitals stand 14.6 px tall, so a line whose glyphs' top edge is at `y` has its baseline at
//! `y + CAP_HEIGHT`.

use std::fmt::Write as _;
use std::sync::{Arc, OnceLock};

use resvg::tiny_skia::{Pixmap, Transform};
use resvg::usvg::{self, fontdb};

use crate::{Image, PlotError};

/// The family of the embedded font, the default of every SVG rendered here.
pub const FONT_FAMILY: &str = "DejaVu Sans Mono";
/// Font size of all text, in pixels.
pub const FONT_SIZE: f64 = 20.0;
/// Horizontal advance of one character, in pixels, as layouts count it.
pub const ADVANCE: f64 = 12.0;
/// From the glyphs' top edge to the baseline, in pixels.
pub const CAP_HEIGHT: f64 = 14.0;
/// The most pixels a rendered SVG or a picture drawn on may have (9000 × 9000).
pub const MAX_PIXELS: u64 = 9000 * 9000;

/// The font database: DejaVu Sans Mono regular and bold from the `dejavu` crate, standing in for
/// every generic family; built once.
fn fonts() -> Arc<fontdb::Database> {
    static DB: OnceLock<Arc<fontdb::Database>> = OnceLock::new();
    DB.get_or_init(|| {
        let mut db = fontdb::Database::new();
        for face in [dejavu::sans_mono::regular(), dejavu::sans_mono::bold()] {
            db.load_font_source(fontdb::Source::Binary(Arc::new(face)));
        }
        db.set_monospace_family(FONT_FAMILY);
        db.set_sans_serif_family(FONT_FAMILY);
        db.set_serif_family(FONT_FAMILY);
        db.set_cursive_family(FONT_FAMILY);
        db.set_fantasy_family(FONT_FAMILY);
        Arc::new(db)
    })
    .clone()
}

/// Parse options: the embedded font as the default family, and no `<image>` ever loaded (no
/// file is read, whatever the SVG says).
fn options() -> usvg::Options<'static> {
    usvg::Options {
        font_family: FONT_FAMILY.to_string(),
        font_size: FONT_SIZE as f32,
        fontdb: fonts(),
        image_href_resolver: usvg::ImageHrefResolver {
            resolve_data: Box::new(|_, _, _| None),
            resolve_string: Box::new(|_, _| None),
        },
        ..usvg::Options::default()
    }
}

fn parse(svg: &str) -> Result<usvg::Tree, PlotError> {
    usvg::Tree::from_str(svg, &options()).map_err(|e| PlotError::Svg(e.to_string()))
}

/// Renders an SVG document at its own size (its `width` and `height`, rounded up) over a white
/// background.
pub fn render_svg(svg: &str) -> Result<Image, PlotError> {
    let tree = parse(svg)?;
    let size = tree.size().to_int_size();
    let (width, height) = (size.width(), size.height());
    if u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(PlotError::Size { width, height });
    }
    let mut img = Image::new(width, height, [255, 255, 255]);
    draw_tree(&mut img, &tree)?;
    Ok(img)
}

impl Image {
    /// Renders an SVG document over the picture, its user units the picture's pixels (whatever
    /// the document's own size; what falls outside is cut off).
    pub fn draw_svg(&mut self, svg: &str) -> Result<(), PlotError> {
        let tree = parse(svg)?;
        draw_tree(self, &tree)
    }

    /// Renders `layer` over the picture.
    pub fn draw(&mut self, layer: &Layer) -> Result<(), PlotError> {
        self.draw_svg(&layer.to_svg())
    }
}

fn draw_tree(img: &mut Image, tree: &usvg::Tree) -> Result<(), PlotError> {
    img.check()?;
    let (width, height) = (img.width, img.height);
    if u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(PlotError::Size { width, height });
    }
    let mut pixmap = Pixmap::new(width, height).ok_or(PlotError::Size { width, height })?;
    for (d, s) in pixmap.data_mut().chunks_exact_mut(4).zip(img.rgb.chunks_exact(3)) {
        d.copy_from_slice(&[s[0], s[1], s[2], 255]);
    }
    resvg::render(tree, Transform::identity(), &mut pixmap.as_mut());
    // Drawing over an opaque picture leaves it opaque, so premultiplied is straight RGB.
    for (d, s) in img.rgb.chunks_exact_mut(3).zip(pixmap.data().chunks_exact(4)) {
        d.copy_from_slice(&s[..3]);
    }
    Ok(())
}

/// Text alignment about its anchor point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anchor {
    /// The text starts at the anchor.
    Start,
    /// The text is centred on the anchor.
    Middle,
    /// The text ends at the anchor.
    End,
}

impl Anchor {
    /// The SVG `text-anchor` value.
    pub fn svg(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
}

/// `s` with the five XML special characters escaped, fit for text and attribute values;
/// characters XML 1.0 does not allow become spaces.
pub fn escape_xml(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c if c.is_control() && c != '\n' && c != '\t' => out.push(' '),
            '\u{FFFE}' | '\u{FFFF}' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// `#rrggbb`.
pub fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// A pixel coordinate in SVG: two decimals, trailing zeros dropped.
pub fn num(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

/// Shapes and text to draw over an [`Image`] with [`Image::draw`], collected as SVG elements in
/// drawing order.
#[derive(Clone, Debug)]
pub struct Layer {
    width: u32,
    height: u32,
    defs: String,
    body: String,
    clips: usize,
}

impl Layer {
    /// An empty layer for a `width`×`height` picture.
    pub fn new(width: u32, height: u32) -> Layer {
        Layer { width, height, defs: String::new(), body: String::new(), clips: 0 }
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.body.is_empty()
    }

    /// A line of text starting at `x` whose glyphs' top edge is at `top`.
    pub fn text(&mut self, x: f64, top: f64, s: &str, colour: [u8; 3]) {
        self.text_with(x, top, s, colour, Anchor::Start, false);
    }

    /// A line of text anchored at `x`, its glyphs' top edge at `top`, bold or not.
    pub fn text_with(
        &mut self,
        x: f64,
        top: f64,
        s: &str,
        colour: [u8; 3],
        anchor: Anchor,
        bold: bool,
    ) {
        let weight = if bold { " font-weight=\"bold\"" } else { "" };
        // Spaces are kept as typed (the legends align columns with them).
        let _ = writeln!(
            self.body,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"{}\" fill=\"{}\"{weight} \
             xml:space=\"preserve\">{}</text>",
            num(x),
            num(top + CAP_HEIGHT),
            anchor.svg(),
            hex(colour),
            escape_xml(s)
        );
    }

    /// A circle's outline, `width` pixels wide, drawn only inside `clip` (x, y, w, h) when given.
    pub fn circle(
        &mut self,
        (cx, cy): (f64, f64),
        r: f64,
        colour: [u8; 3],
        width: f64,
        clip: Option<(f64, f64, f64, f64)>,
    ) {
        let clip = clip.map(|c| self.clip(c));
        let _ = writeln!(
            self.body,
            "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"none\" stroke=\"{}\" \
             stroke-width=\"{}\"{}/>",
            num(cx),
            num(cy),
            num(r),
            hex(colour),
            num(width),
            clip.unwrap_or_default()
        );
    }

    /// Defines a clip rectangle; returns the attribute that applies it.
    fn clip(&mut self, (x, y, w, h): (f64, f64, f64, f64)) -> String {
        self.clips += 1;
        let id = format!("c{}", self.clips);
        let _ = writeln!(
            self.defs,
            "<clipPath id=\"{id}\"><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"/></clipPath>",
            num(x),
            num(y),
            num(w),
            num(h)
        );
        format!(" clip-path=\"url(#{id})\"")
    }

    /// The layer as a standalone SVG document of the picture's size.
    pub fn to_svg(&self) -> String {
        let (w, h) = (self.width, self.height);
        let mut out = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
             viewBox=\"0 0 {w} {h}\" font-family=\"{FONT_FAMILY}\" font-size=\"{FONT_SIZE}\">\n"
        );
        if !self.defs.is_empty() {
            let _ = write!(out, "<defs>\n{}</defs>\n", self.defs);
        }
        out.push_str(&self.body);
        out.push_str("</svg>\n");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const INK: [u8; 3] = [20, 30, 200];

    fn lit(img: &Image, (x0, y0, x1, y1): (u32, u32, u32, u32), near: [u8; 3]) -> usize {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let p = img.pixel(x, y);
                p.iter().zip(near).all(|(&a, b)| a.abs_diff(b) <= 40)
            })
            .count()
    }

    #[test]
    fn text_is_rendered_in_the_embedded_font_inside_its_box() {
        let mut img = Image::new(300, 60, [255, 255, 255]);
        let mut layer = Layer::new(300, 60);
        layer.text(10.0, 10.0, "Hello, gl 0.25", INK);
        img.draw(&layer).expect("draws");
        // 14 characters: 10..178 across, the capitals 10..24 down (descenders to ~28).
        let inside = lit(&img, (10, 8, 180, 30), INK);
        assert!(inside > 150, "{inside} text pixels");
        assert_eq!(lit(&img, (0, 0, 300, 6), INK), 0, "nothing above the text");
        assert_eq!(lit(&img, (190, 0, 300, 60), INK), 0, "nothing past its width");
        // Antialiased: edge pixels take blends between ink and paper.
        let blends = img.rgb.chunks(3).filter(|p| p[0] > 30 && p[0] < 240).count();
        assert!(blends > 20, "{blends} blended pixels");
    }

    #[test]
    fn bold_text_has_more_ink_and_anchors_align() {
        let ink = |bold, anchor, x| {
            let mut img = Image::new(300, 40, [255; 3]);
            let mut layer = Layer::new(300, 40);
            layer.text_with(x, 10.0, "MMMM", [0; 3], anchor, bold);
            img.draw(&layer).expect("draws");
            img
        };
        let count = |img: &Image| img.rgb.chunks(3).filter(|p| p[0] < 128).count();
        assert!(count(&ink(true, Anchor::Start, 10.0)) > count(&ink(false, Anchor::Start, 10.0)));
        // The same text started at 10, centred on 34 and ended at 58 lands in the same place.
        let a = ink(false, Anchor::Start, 10.0);
        for b in [ink(false, Anchor::Middle, 34.08), ink(false, Anchor::End, 58.16)] {
            let same = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x.abs_diff(**y) > 60).count();
            assert!(same < 10, "{same} differing bytes");
        }
    }

    #[test]
    fn render_svg_takes_the_documents_size_and_rejects_bad_svg() {
        let img = render_svg(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"40\" height=\"20\">\
             <rect x=\"10\" y=\"5\" width=\"20\" height=\"10\" fill=\"#ff0000\"/></svg>",
        )
        .expect("renders");
        assert_eq!((img.width, img.height), (40, 20));
        assert_eq!(img.pixel(20, 10), [255, 0, 0]);
        assert_eq!(img.pixel(5, 10), [255, 255, 255]);
        for bad in [
            "",
            "<svg",
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"0\" height=\"10\"/>",
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"100000\" height=\"100000\"/>",
        ] {
            assert!(render_svg(bad).is_err(), "{bad:?}");
        }
        // No file is read for an image, and unknown characters or families do not fail.
        let odd = "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"40\" height=\"20\">\
                   <image href=\"/etc/passwd\" width=\"40\" height=\"20\"/>\
                   <text y=\"15\" font-family=\"Nope\">\u{4e2d}\u{1F600}x</text></svg>";
        assert!(render_svg(odd).is_ok());
        let mut img = Image { width: 4, height: 4, rgb: vec![] };
        assert!(img.draw(&Layer::new(4, 4)).is_err());
    }

    #[test]
    fn clipped_circles_stay_in_their_box() {
        let mut img = Image::new(100, 100, [0; 3]);
        let mut layer = Layer::new(100, 100);
        layer.circle((50.0, 50.0), 40.0, [255; 3], 2.0, Some((0.0, 0.0, 50.0, 100.0)));
        img.draw(&layer).expect("draws");
        assert!(img.pixel(10, 50)[0] > 100, "left half drawn");
        assert_eq!(img.pixel(90, 50), [0; 3], "right half clipped");
        assert!(escape_xml("a\u{1}\u{FFFF}<").ends_with("&lt;"));
    }
}
