//! Position-shift robustness (the CEUSP / DenseUAV "black pad" and "flip pad" tests).
//!
//! The query's content is moved right by `p` pixels and the uncovered left strip is
//! filled with black (black pad) or with the mirror image of the strip next to it (flip
//! pad); the image keeps its size. `p` is given in pixels of a 256-px input, as in the
//! paper's tables (0, 10, …, 60), and scaled to the model's input side.

use image::RgbImage;

/// How the uncovered strip is filled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PadKind {
    /// Zeros.
    Black,
    /// Mirror image of the adjacent columns.
    Flip,
}

/// A position shift applied to a query before encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub struct Shift {
    /// Fill of the uncovered strip.
    pub kind: PadKind,
    /// Shift in pixels of a 256-px input.
    pub px_at_256: u32,
}

/// The paper's shift settings: 0, 10, …, 60 px.
pub const SHIFT_PX: [u32; 7] = [0, 10, 20, 30, 40, 50, 60];

impl Shift {
    /// Applies the shift to an `S×S` model input in place.
    pub fn apply(&self, img: &mut RgbImage) {
        let w = img.width();
        let p = ((self.px_at_256 as f64 * w as f64 / 256.0).round() as u32).min(w);
        if p == 0 {
            return;
        }
        let src = img.clone();
        for y in 0..img.height() {
            for x in 0..w {
                let px = if x >= p {
                    *src.get_pixel(x - p, y)
                } else {
                    match self.kind {
                        PadKind::Black => image::Rgb([0, 0, 0]),
                        // Column p-1-x mirrors column p+x of the shifted image = source x.
                        PadKind::Flip => *src.get_pixel((p - 1 - x).min(w - 1), y),
                    }
                };
                img.put_pixel(x, y, px);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifts_and_fills() {
        let mut img = RgbImage::from_fn(8, 2, |x, _| image::Rgb([x as u8 + 1, 0, 0]));
        Shift {
            kind: PadKind::Black,
            px_at_256: 64, // 2 px at width 8
        }
        .apply(&mut img);
        let row: Vec<u8> = (0..8).map(|x| img.get_pixel(x, 0)[0]).collect();
        assert_eq!(row, [0, 0, 1, 2, 3, 4, 5, 6]);

        let mut img = RgbImage::from_fn(8, 2, |x, _| image::Rgb([x as u8 + 1, 0, 0]));
        Shift {
            kind: PadKind::Flip,
            px_at_256: 64,
        }
        .apply(&mut img);
        let row: Vec<u8> = (0..8).map(|x| img.get_pixel(x, 1)[0]).collect();
        // Mirror about the strip's edge: ... 2 1 | 1 2 3 ...
        assert_eq!(row, [2, 1, 1, 2, 3, 4, 5, 6]);

        let before = RgbImage::from_fn(8, 2, |x, y| image::Rgb([x as u8, y as u8, 3]));
        let mut img = before.clone();
        Shift {
            kind: PadKind::Flip,
            px_at_256: 0,
        }
        .apply(&mut img);
        assert_eq!(img, before);
    }
}
