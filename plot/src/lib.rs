//! Every picture of the sweep tool comes out of this crate, through one path: an RGB [`Image`],
//! shapes and text drawn as SVG and rendered onto it by `resvg` (usvg + tiny-skia, antialiased),
//! and one PNG encoder ([`Image::to_png`]).
//!
//! - [`image`]: the RGB picture, exact-colour pixel and rectangle drawing (scan points, swatches,
//!   bars), PNG encoding and decoding.
//! - [`svg`]: SVG to pixels ([`render_svg`], [`Image::draw_svg`]) with the one embedded font,
//!   and [`Layer`], a small SVG builder for text and antialiased strokes drawn over an image.
//! - [`bev`]: a bird's-eye picture of a scan coloured by class, and the map panel it is built
//!   from (also used by the paper's Fig. 3 in `evaluator`).
//! - [`chart`]: the report's line and bar charts, laid out once as shapes, written as SVG text and
//!   rendered from that SVG to PNG, so the PNG is the SVG's picture.
//!
//! Text is set in DejaVu Sans Mono (regular and bold), embedded from the `dejavu` crate (fonts
//! under the Bitstream Vera licence; DejaVu's changes are public domain) and loaded into usvg's
//! font database explicitly: no system font is ever looked up, so a picture is the same on every
//! machine. Nothing here reads or writes files.

pub mod bev;
pub mod chart;
pub mod image;
pub mod svg;

pub use image::Image;
pub use svg::{Anchor, FONT_FAMILY, Layer, render_svg};

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The SVG text could not be parsed (not XML, no size, too many elements).
    #[error("SVG: {0}")]
    Svg(String),
    /// A picture with no pixels or too many to hold.
    #[error("a {width}×{height} picture cannot be drawn")]
    Size {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The pixel buffer does not hold `width × height × 3` bytes.
    #[error("{width}×{height} RGB needs {needed} bytes, the buffer has {actual}")]
    Buffer {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// `width * height * 3`.
        needed: usize,
        /// What the buffer holds.
        actual: usize,
    },
    /// PNG encoding or decoding failed.
    #[error("PNG: {0}")]
    Png(String),
}
