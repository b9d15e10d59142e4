//! The RGB picture every renderer draws into, and its PNG encoding.
//!
//! Pixel and rectangle drawing here is exact (no antialiasing, no blending): a scan's points and
//! a legend's swatches keep their class colour to the byte. Antialiased shapes and text go
//! through [`Image::draw_svg`](crate::svg).

use crate::PlotError;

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
    /// A `width`×`height` picture filled with `fill`.
    pub fn new(width: u32, height: u32, fill: [u8; 3]) -> Image {
        Image { width, height, rgb: fill.repeat(width as usize * height as usize) }
    }

    /// The colour at `(x, y)`, or `None` outside the picture.
    pub fn get(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.rgb.get(i..i + 3).map(|p| [p[0], p[1], p[2]])
    }

    /// The colour at `(x, y)`; black outside the picture (use [`Image::get`] to tell).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        self.get(x, y).unwrap_or([0, 0, 0])
    }

    /// Paints the pixel `(x, y)` when it lies inside the picture.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height) {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            if let Some(p) = self.rgb.get_mut(i..i + 3) {
                p.copy_from_slice(&c);
            }
        }
    }

    /// Paints the `w`×`h` rectangle with its top-left at `(x, y)`, clipped to the picture.
    pub fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
        let (x0, x1) = (x.max(0), x.saturating_add(w).min(i64::from(self.width)));
        let (y0, y1) = (y.max(0), y.saturating_add(h).min(i64::from(self.height)));
        for yy in y0..y1 {
            for xx in x0..x1 {
                self.put(xx, yy, c);
            }
        }
    }

    /// Checks that the buffer holds `width × height × 3` bytes.
    pub fn check(&self) -> Result<(), PlotError> {
        let needed = self.width as usize * self.height as usize * 3;
        if self.rgb.len() == needed {
            Ok(())
        } else {
            let (width, height, actual) = (self.width, self.height, self.rgb.len());
            Err(PlotError::Buffer { width, height, needed, actual })
        }
    }

    /// Encodes the picture as an 8-bit RGB PNG.
    pub fn to_png(&self) -> Result<Vec<u8>, PlotError> {
        self.check()?;
        let bad = |e: png::EncodingError| PlotError::Png(e.to_string());
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(bad)?;
        writer.write_image_data(&self.rgb).map_err(bad)?;
        writer.finish().map_err(bad)?;
        Ok(out)
    }

    /// Decodes an 8-bit RGB or RGBA PNG (alpha is dropped), such as [`Image::to_png`] writes.
    pub fn from_png(bytes: &[u8]) -> Result<Image, PlotError> {
        let bad = |e: png::DecodingError| PlotError::Png(e.to_string());
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().map_err(bad)?;
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| PlotError::Png("the picture is too large".into()))?;
        let mut buf = vec![0; size];
        let info = reader.next_frame(&mut buf).map_err(bad)?;
        buf.truncate(info.buffer_size());
        let rgb = match (info.color_type, info.bit_depth) {
            (png::ColorType::Rgb, png::BitDepth::Eight) => buf,
            (png::ColorType::Rgba, png::BitDepth::Eight) => {
                buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
            }
            (c, d) => return Err(PlotError::Png(format!("{c:?} at {d:?} is not 8-bit RGB"))),
        };
        let img = Image { width: info.width, height: info.height, rgb };
        img.check()?;
        Ok(img)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawing_clips_and_png_round_trips() {
        let mut img = Image::new(8, 4, [1, 2, 3]);
        img.rect(-2, -2, 4, 4, [9, 9, 9]);
        img.rect(6, 3, 100, 100, [7, 7, 7]);
        img.put(-1, 0, [0, 0, 0]);
        img.put(8, 0, [0, 0, 0]);
        assert_eq!(img.pixel(1, 1), [9, 9, 9]);
        assert_eq!(img.pixel(2, 2), [1, 2, 3]);
        assert_eq!(img.pixel(7, 3), [7, 7, 7]);
        assert_eq!(img.get(8, 0), None);
        let png = img.to_png().expect("encodes");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(Image::from_png(&png).expect("decodes"), img);
    }

    #[test]
    fn bad_buffers_and_bytes_are_errors() {
        let img = Image { width: 4, height: 4, rgb: vec![0; 5] };
        assert!(matches!(img.to_png(), Err(PlotError::Buffer { needed: 48, actual: 5, .. })));
        assert!(Image::new(0, 0, [0; 3]).to_png().is_err());
        assert!(Image::from_png(b"not a png").is_err());
        let png = Image::new(3, 3, [5; 3]).to_png().expect("encodes");
        assert!(Image::from_png(&png[..png.len() / 2]).is_err());
    }
}
