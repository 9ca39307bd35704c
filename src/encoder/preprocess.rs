//! The model's input contract, on the Rust side: decode → 8-bit RGB → resize the whole
//! image to S×S with an antialiased triangle filter → `f32` NCHW in [0, 1].
//!
//! It mirrors `models/ceusp/data.py::load_image` (PIL `convert("RGB")`, 16-bit grey
//! scaled by 1/257 with rounding, alpha dropped, `Image.Resampling.BILINEAR`); mean/std
//! normalisation is inside the ONNX graph. `host-tests/tests/encoder_onnx.rs` measures
//! how close the two pipelines are.

use std::path::Path;

use image::imageops::FilterType;
use image::{DynamicImage, RgbImage};

use super::EncoderError;

/// Decodes an image file (JPEG, PNG, TIFF; grey, 16-bit and alpha included).
pub fn load(path: &Path) -> Result<DynamicImage, EncoderError> {
    let bytes = std::fs::read(path).map_err(|e| EncoderError::io(path, e))?;
    decode(&bytes).map_err(|e| e.with_path(path))
}

/// Decodes an in-memory image, guessing the format from its magic bytes.
///
/// A JPEG cut short is rejected: the JPEG decoder fills missing scan data with grey and
/// reports success, which would silently turn a broken frame into a wrong fix.
pub fn decode(bytes: &[u8]) -> Result<DynamicImage, EncoderError> {
    if bytes.starts_with(&[0xFF, 0xD8]) && !jpeg_ends_after_last_scan(bytes) {
        return Err(EncoderError::BadImage {
            path: None,
            message: "truncated JPEG: no end-of-image marker after the last scan".into(),
        });
    }
    image::load_from_memory(bytes).map_err(EncoderError::from_image)
}

/// Whether an end-of-image marker (`FF D9`) follows the last start-of-scan (`FF DA`).
/// Neither byte pair can occur inside entropy-coded data (`FF` is stuffed as `FF 00`);
/// comparing the last of each keeps an EXIF thumbnail's own EOI from counting.
fn jpeg_ends_after_last_scan(bytes: &[u8]) -> bool {
    let last = |m: u8| bytes.windows(2).rposition(|w| w[0] == 0xFF && w[1] == m);
    match (last(0xDA), last(0xD9)) {
        (Some(sos), Some(eoi)) => eoi > sos,
        _ => false,
    }
}

/// 8-bit RGB of any decoded image, resized to `size`×`size` unless already that size.
pub fn rgb_resized(img: &DynamicImage, size: u32) -> RgbImage {
    let rgb = img.to_rgb8();
    if rgb.dimensions() == (size, size) {
        return rgb;
    }
    image::imageops::resize(&rgb, size, size, FilterType::Triangle)
}

/// Appends the NCHW `f32` planes (value / 255) of a `size`×`size` RGB image to `out`.
pub fn push_tensor(rgb: &RgbImage, out: &mut Vec<f32>) {
    let (w, h) = rgb.dimensions();
    let plane = (w * h) as usize;
    let start = out.len();
    out.resize(start + 3 * plane, 0.0);
    for (i, p) in rgb.pixels().enumerate() {
        for c in 0..3 {
            out[start + c * plane + i] = p.0[c] as f32 / 255.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg() -> Vec<u8> {
        let img = RgbImage::from_fn(32, 32, |x, y| image::Rgb([x as u8 * 8, y as u8 * 8, 128]));
        let mut out = std::io::Cursor::new(Vec::new());
        DynamicImage::ImageRgb8(img)
            .write_to(&mut out, image::ImageFormat::Jpeg)
            .unwrap();
        out.into_inner()
    }

    #[test]
    fn truncated_jpeg_is_a_bad_image() {
        let full = jpeg();
        assert!(decode(&full).is_ok());
        // Trailing bytes after the EOI are tolerated, as decoders do.
        assert!(decode(&[full.as_slice(), &[0, 0, 0]].concat()).is_ok());
        for cut in [full.len() - 2, full.len() * 2 / 3, full.len() / 3, 4] {
            let e = decode(&full[..cut]).unwrap_err();
            assert!(
                matches!(e, EncoderError::BadImage { .. }),
                "cut {cut}: {e:?}"
            );
        }
    }
}
