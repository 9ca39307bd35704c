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
pub fn decode(bytes: &[u8]) -> Result<DynamicImage, EncoderError> {
    image::load_from_memory(bytes).map_err(EncoderError::from_image)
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
