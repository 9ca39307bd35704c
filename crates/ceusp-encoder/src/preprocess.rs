//! The model's input contract, on the Rust side: decode → 8-bit RGB → resize the whole
//! image to S×S with PIL's bilinear resampling, bit for bit → `f32` NCHW in [0, 1].
//!
//! It mirrors `models/ceusp/data.py::load_image` (PIL `convert("RGB")`, 16-bit grey
//! scaled by 1/257 with rounding, alpha dropped, `Image.Resampling.BILINEAR`); mean/std
//! normalisation is inside the ONNX graph. `host-tests/tests/encoder_onnx.rs` measures
//! how close the two pipelines are.

use std::path::Path;

use image::{DynamicImage, RgbImage};

use super::EncoderError;
use ceusp_edge::rectify::{CameraModel, GimbalPose, GroundView, HeightGrid, RectifyError};

/// Decodes an image file (JPEG, PNG, TIFF; grey, 16-bit and alpha included).
pub fn load(path: &Path) -> Result<DynamicImage, EncoderError> {
    let bytes = std::fs::read(path).map_err(|e| EncoderError::io(path, e))?;
    decode(&bytes).map_err(|e| e.with_path(path))
}

/// Decodes an in-memory image, guessing the format from its magic bytes, and turns it
/// upright by its EXIF orientation tag when it carries one (phones and some drone
/// cameras store frames sideways with a tag instead of rotating the pixels).
///
/// A JPEG cut short is rejected: the JPEG decoder fills missing scan data with grey and
/// reports success, which would silently turn a broken frame into a wrong fix.
pub fn decode(bytes: &[u8]) -> Result<DynamicImage, EncoderError> {
    let mut img = decode_pixels(bytes)?;
    img.apply_orientation(exif_orientation(bytes));
    Ok(img)
}

/// The EXIF orientation of an encoded image (`NoTransforms` when it has none, or when the
/// metadata cannot be read: the pixels decode regardless).
pub fn exif_orientation(bytes: &[u8]) -> image::metadata::Orientation {
    use image::ImageDecoder;
    let none = image::metadata::Orientation::NoTransforms;
    let Ok(reader) = image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()
    else {
        return none;
    };
    match reader.into_decoder() {
        Ok(mut decoder) => decoder.orientation().unwrap_or(none),
        Err(_) => none,
    }
}

/// Decodes an image file, then checks that it has content ([`check_content`]): what the
/// encoder's file paths use, so a 1×1, a 1×5000 or an all-black frame is a typed
/// [`EncoderError::NoContent`], not a confident-looking fix.
pub fn load_frame(path: &Path) -> Result<DynamicImage, EncoderError> {
    let img = load(path)?;
    check_content(&img).map_err(|e| e.with_path(path))?;
    Ok(img)
}

/// Shortest image side accepted as a frame, pixels: below it there is nothing to match.
pub const MIN_SIDE_PX: u32 = 16;

/// Lowest luminance standard deviation of a frame, 8-bit grey levels: below it the
/// frame is flat (lens cap, black or white frame, fog), and every tile scores alike.
pub const MIN_LUMA_STD: f64 = 1.0;

/// Whether a decoded frame can carry content: both sides ≥ [`MIN_SIDE_PX`] and a
/// luminance spread ≥ [`MIN_LUMA_STD`] (sampled on a grid of at most 256×256 points).
pub fn check_content(img: &DynamicImage) -> Result<(), EncoderError> {
    use image::GenericImageView;
    let (w, h) = img.dimensions();
    let no = |reason: String| EncoderError::NoContent { path: None, reason };
    if w.min(h) < MIN_SIDE_PX {
        return Err(no(format!(
            "{w}×{h} px: a side under {MIN_SIDE_PX} px carries nothing to match"
        )));
    }
    let (sx, sy) = (w.div_ceil(256).max(1), h.div_ceil(256).max(1));
    let (mut n, mut sum, mut sum2) = (0f64, 0f64, 0f64);
    for y in (0..h).step_by(sy as usize) {
        for x in (0..w).step_by(sx as usize) {
            let p = img.get_pixel(x, y).0;
            let l = 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
            n += 1.0;
            sum += l;
            sum2 += l * l;
        }
    }
    let mean = sum / n;
    let std = (sum2 / n - mean * mean).max(0.0).sqrt();
    if std < MIN_LUMA_STD {
        return Err(no(format!(
            "flat image: luminance standard deviation {std:.2} < {MIN_LUMA_STD} grey levels"
        )));
    }
    Ok(())
}

/// Largest image accepted, in pixels (64 Mi). A header can announce gigapixels in a few
/// bytes (a decompression bomb); the size is checked from the header, before decoding.
pub const MAX_IMAGE_PIXELS: u64 = 64 << 20;

/// The announced size of an encoded image, refused when over [`MAX_IMAGE_PIXELS`].
/// Formats whose size cannot be read up front are left to the decoder.
fn check_announced_size(bytes: &[u8]) -> Result<(), EncoderError> {
    let Ok(reader) = image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()
    else {
        return Ok(());
    };
    if let Ok((w, h)) = reader.into_dimensions() {
        too_large(w as u64, h as u64)?;
    }
    Ok(())
}

fn too_large(width: u64, height: u64) -> Result<(), EncoderError> {
    if width * height > MAX_IMAGE_PIXELS {
        return Err(EncoderError::ImageTooLarge {
            path: None,
            width,
            height,
            limit: MAX_IMAGE_PIXELS,
        });
    }
    Ok(())
}

fn decode_pixels(bytes: &[u8]) -> Result<DynamicImage, EncoderError> {
    check_announced_size(bytes)?;
    if bytes.starts_with(&[0xFF, 0xD8]) && !jpeg_ends_after_last_scan(bytes) {
        return Err(EncoderError::BadImage {
            path: None,
            message: "truncated JPEG: no end-of-image marker after the last scan".into(),
        });
    }
    if bytes.starts_with(&[0xFF, 0xD8]) {
        if let Some(rgb) = decode_jpeg_libjpeg(bytes)? {
            return Ok(DynamicImage::ImageRgb8(rgb));
        }
    }
    image::load_from_memory(bytes).map_err(EncoderError::from_image)
}

/// Decodes a JPEG with libjpeg (mozjpeg, a libjpeg-turbo fork, built from source): the
/// same integer IDCT, fancy upsampling and colour conversion as the libjpeg-turbo inside
/// Pillow, so decoded pixels equal the training side's bit for bit (the pure-Rust
/// decoder differs by up to 2 levels, 1.8e-3 per descriptor component).
///
/// `Ok(None)` for colour spaces libjpeg cannot turn into RGB (CMYK, YCCK): the caller
/// falls back to the `image` crate. libjpeg reports fatal errors by unwinding out of its
/// error handler; they are caught here and become `BadImage`.
fn decode_jpeg_libjpeg(bytes: &[u8]) -> Result<Option<RgbImage>, EncoderError> {
    let bad = |message: String| EncoderError::BadImage {
        path: None,
        message,
    };
    enum Fail {
        Message(String),
        TooLarge(u64, u64),
    }
    let result = std::panic::catch_unwind(|| -> Result<Option<RgbImage>, Fail> {
        let msg = |e: std::io::Error| Fail::Message(e.to_string());
        let d = mozjpeg::Decompress::new_mem(bytes).map_err(msg)?;
        if matches!(
            d.color_space(),
            mozjpeg::ColorSpace::JCS_CMYK | mozjpeg::ColorSpace::JCS_YCCK
        ) {
            return Ok(None);
        }
        let (w, h) = (d.width() as u64, d.height() as u64);
        if w == 0 || h == 0 {
            return Err(Fail::Message(format!("JPEG of {w}×{h} pixels")));
        }
        // Checked again on libjpeg's own reading of the header.
        if w * h > MAX_IMAGE_PIXELS {
            return Err(Fail::TooLarge(w, h));
        }
        let mut started = d.rgb().map_err(msg)?;
        let (w, h) = (started.width() as u32, started.height() as u32);
        let flat: Vec<u8> = started.read_scanlines().map_err(msg)?;
        started.finish().map_err(msg)?;
        RgbImage::from_raw(w, h, flat).map(Some).ok_or_else(|| {
            Fail::Message("JPEG decoder returned fewer rows than the header".to_string())
        })
    });
    match result {
        Ok(Ok(img)) => Ok(img),
        Ok(Err(Fail::TooLarge(w, h))) => too_large(w, h).map(|()| None),
        Ok(Err(Fail::Message(message))) => Err(bad(format!("JPEG: {message}"))),
        Err(payload) => {
            let message = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "libjpeg error".into());
            Err(bad(format!("JPEG: {message}")))
        }
    }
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

/// How a posed frame is rectified: the ground footprint and the output side.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RectifyOptions {
    /// Side of the ground square, metres (default: what the same camera would see
    /// looking straight down from the same height, across its width; DenseUAV's tiles
    /// of each flight height follow the same rule).
    pub footprint_m: Option<f64>,
    /// Output side, pixels (default: the frame's shorter side).
    pub out_px: Option<u32>,
}

/// The north-up nadir view of a posed frame (before the resize to the model's input),
/// and the plan that made it (its [`GroundView::drone_position`] maps a matched ground
/// point back to the drone). `camera` is the camera spec (`hfov:…` or `pinhole:…`,
/// [`CameraModel::parse_spec`]), resolved at the frame's size.
pub fn rectified(
    img: &DynamicImage,
    pose: &GimbalPose,
    camera: &str,
    options: RectifyOptions,
) -> Result<(RgbImage, GroundView), EncoderError> {
    let (rgb, view) = plan(img, pose, camera, options)?;
    let n = view.out_px();
    let mut out = RgbImage::new(n, n);
    view.warp_rgb8(rgb.as_raw(), rgb.width(), rgb.height(), &mut out)
        .map_err(rectify_error)?;
    Ok((out, view))
}

/// [`rectified`] over a height model: `height(east_m, north_m)` is the surface height
/// (metres above the ground plane of `pose.agl_m`) at a ground point given relative to the
/// view's centre (the image-centre ground point, where a candidate tile would be placed);
/// each output pixel samples the frame where the camera sees that surface
/// ([`GroundView::warp_rgb8_over`]).
pub fn rectified_over(
    img: &DynamicImage,
    pose: &GimbalPose,
    camera: &str,
    options: RectifyOptions,
    height: &dyn Fn(f64, f64) -> f32,
) -> Result<(RgbImage, GroundView), EncoderError> {
    let (rgb, view) = plan(img, pose, camera, options)?;
    let n = view.out_px();
    let (ce, cn) = view.centre_offset_m();
    let mut heights = Vec::with_capacity(n as usize * n as usize);
    for j in 0..n {
        for i in 0..n {
            let (e, nn) = view.ground_of_output(i, j).map_err(rectify_error)?;
            heights.push(height(e - ce, nn - cn));
        }
    }
    let mut out = RgbImage::new(n, n);
    view.warp_rgb8_over(rgb.as_raw(), rgb.width(), rgb.height(), &heights, &mut out)
        .map_err(rectify_error)?;
    Ok((out, view))
}

/// Below this percentile of a height model's values around a place lies the bare ground
/// that the pose's height above ground is measured from.
pub const GROUND_PERCENTILE: f64 = 5.0;

/// Output pixels per side that share one line-of-sight test ([`HeightGrid::visibility`]).
pub const VISIBILITY_STRIDE: u32 = 2;

/// Most height-grid nodes per side: a finer model is sampled coarser.
const MAX_GRID_SIDE: usize = 2048;

/// A frame rectified over a surface model ([`rectified_over_surface`]).
pub struct SurfaceView {
    /// The north-up nadir view, hidden surface in the mean colour of the seen.
    pub rgb: RgbImage,
    /// The plan.
    pub view: GroundView,
    /// Share of the view's pixels the camera could not see.
    pub hidden: f64,
    /// Per output pixel (row-major), whether the camera saw it.
    pub seen: Vec<bool>,
}

/// [`rectified`] with the frame's centre placed on a surface model: `surface(east_m,
/// north_m)` is the model's height (metres, any datum; `None` where it has none) that many
/// metres east/north of that place. The model is sampled every `spacing_m` over the view
/// and the camera's ground position; the ground the pose's height is measured from is its
/// [`GROUND_PERCENTILE`]th percentile there. Each output pixel samples the frame where the
/// camera saw that surface point ([`GroundView::warp_rgb8_over`]), and points behind a
/// taller surface ([`HeightGrid::visibility`]) take the mean colour of the seen ones: the
/// encoder sees no occluder painted over the ground it hid. Without model values there,
/// this is [`rectified`].
pub fn rectified_over_surface(
    img: &DynamicImage,
    pose: &GimbalPose,
    camera: &str,
    options: RectifyOptions,
    surface: &dyn Fn(f64, f64) -> Option<f32>,
    spacing_m: f64,
) -> Result<SurfaceView, EncoderError> {
    if !(spacing_m.is_finite() && spacing_m > 0.0) {
        return Err(rectify_error(RectifyError::BadFootprint));
    }
    let (rgb, view) = plan(img, pose, camera, options)?;
    // The footprint and the camera's ground point, relative to the view centre.
    let (ce, cn) = view.centre_offset_m();
    let half = view.footprint_m() / 2.0;
    let west = (-half).min(-ce) - spacing_m;
    let east = half.max(-ce) + spacing_m;
    let south = (-half).min(-cn) - spacing_m;
    let north = half.max(-cn) + spacing_m;
    let spacing = spacing_m.max((east - west).max(north - south) / (MAX_GRID_SIDE - 1) as f64);
    let cols = ((east - west) / spacing).ceil() as usize + 1;
    let rows = ((north - south) / spacing).ceil() as usize + 1;
    let mut heights = Vec::with_capacity(cols * rows);
    for r in 0..rows {
        for c in 0..cols {
            let h = surface(west + c as f64 * spacing, north - r as f64 * spacing);
            heights.push(h.filter(|h| h.is_finite()).unwrap_or(f32::NAN));
        }
    }
    let mut known: Vec<f32> = heights.iter().copied().filter(|h| h.is_finite()).collect();
    if !known.is_empty() {
        known.sort_by(f32::total_cmp);
        let k = ((known.len() - 1) as f64 * GROUND_PERCENTILE / 100.0).round() as usize;
        let ground = known[k];
        for h in &mut heights {
            *h -= ground;
        }
    }
    let grid =
        HeightGrid::new(&heights, cols, rows, (west, north), spacing).map_err(rectify_error)?;
    let (bc, br) = grid.blocks();
    let mut maxima = vec![0f32; bc * br];
    grid.block_maxima(&mut maxima).map_err(rectify_error)?;
    let grid = grid.with_block_maxima(&maxima).map_err(rectify_error)?;
    let n = view.out_px() as usize;
    let mut over = vec![0f32; n * n];
    grid.heights_for(&view, &mut over).map_err(rectify_error)?;
    let mut seen = vec![true; n * n];
    grid.visibility(&view, &over, VISIBILITY_STRIDE, &mut seen)
        .map_err(rectify_error)?;
    let mut out = RgbImage::new(n as u32, n as u32);
    view.warp_rgb8_over(rgb.as_raw(), rgb.width(), rgb.height(), &over, &mut out)
        .map_err(rectify_error)?;
    let hidden = fill_unseen(&mut out, &seen);
    Ok(SurfaceView {
        rgb: out,
        view,
        hidden,
        seen,
    })
}

/// Paints the pixels not `seen` (row-major, one per pixel) in the mean colour of the seen
/// ones, and returns their share: a neutral patch carries no colour of what hid the ground.
pub fn fill_unseen(rgb: &mut RgbImage, seen: &[bool]) -> f64 {
    let shown = rgb.pixels().zip(seen).filter(|(_, &s)| s).count();
    let mut sum = [0u64; 3];
    for (px, _) in rgb.pixels().zip(seen).filter(|(_, &s)| s) {
        for (acc, &v) in sum.iter_mut().zip(&px.0) {
            *acc += v as u64;
        }
    }
    let fill = image::Rgb(sum.map(|v| (v as f64 / shown.max(1) as f64).round() as u8));
    let mut hidden = 0usize;
    for (px, &s) in rgb.pixels_mut().zip(seen) {
        if !s {
            *px = fill;
            hidden += 1;
        }
    }
    hidden as f64 / (rgb.width() as f64 * rgb.height() as f64).max(1.0)
}

fn rectify_error(error: RectifyError) -> EncoderError {
    EncoderError::Rectify { path: None, error }
}

/// The frame as RGB8 and the rectification plan for it: the camera spec resolved at the
/// frame's size, the default footprint and output side filled in.
fn plan(
    img: &DynamicImage,
    pose: &GimbalPose,
    camera: &str,
    options: RectifyOptions,
) -> Result<(RgbImage, GroundView), EncoderError> {
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Ok((rgb, view_of_frame(w, h, pose, camera, options)?))
}

/// The rectification plan [`rectified`] makes for a `width`×`height` frame (no pixels
/// needed: e.g. to check [`GroundView::frame_px_per_cell`] from an image header).
pub fn view_of_frame(
    width: u32,
    height: u32,
    pose: &GimbalPose,
    camera: &str,
    options: RectifyOptions,
) -> Result<GroundView, EncoderError> {
    let camera = CameraModel::parse_spec(camera, width, height).map_err(rectify_error)?;
    let footprint = options
        .footprint_m
        .unwrap_or(width as f64 * pose.agl_m / camera.fx);
    let out_px = options.out_px.unwrap_or(width.min(height));
    GroundView::new(&camera, pose, footprint, out_px).map_err(rectify_error)
}

/// 8-bit RGB of any decoded image, resized to `size`×`size` unless already that size.
pub fn rgb_resized(img: &DynamicImage, size: u32) -> RgbImage {
    let rgb = img.to_rgb8();
    if rgb.dimensions() == (size, size) {
        return rgb;
    }
    resize_bilinear_pil(&rgb, size, size)
}

/// Fixed-point precision of PIL's 8-bit resampling coefficients.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// PIL's coefficients for one axis: per output index, the first input index and the
/// fixed-point weights (`precompute_coeffs` + `normalize_coeffs_8bpc` of Pillow's
/// Resample.c, bilinear filter, support 1 scaled by the downscale factor).
fn pil_coeffs(in_size: u32, out_size: u32) -> Vec<(usize, Vec<i32>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filterscale;
    let ss = 1.0 / filterscale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let w: Vec<f64> = (xmin..xmax.max(xmin))
                .map(|x| {
                    let t = ((x as f64 - center + 0.5) * ss).abs();
                    if t < 1.0 {
                        1.0 - t
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = w.iter().sum();
            let fixed = w
                .iter()
                .map(|&k| {
                    let k = if total != 0.0 { k / total } else { k };
                    let v = k * (1u32 << PRECISION_BITS) as f64;
                    (if v < 0.0 { v - 0.5 } else { v + 0.5 }) as i32
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// `Image.resize((w, h), Image.Resampling.BILINEAR)` of Pillow, bit for bit: a horizontal
/// pass into an 8-bit intermediate image, then a vertical pass, both in fixed point. The
/// training side resizes with PIL, so matching its rounding (not just its filter) keeps
/// the descriptors within the model card's tolerance.
pub fn resize_bilinear_pil(src: &RgbImage, w: u32, h: u32) -> RgbImage {
    let (sw, sh) = src.dimensions();
    if sw == 0 || sh == 0 || w == 0 || h == 0 {
        return RgbImage::new(w, h);
    }
    let horiz = pil_coeffs(sw, w);
    let vert = pil_coeffs(sh, h);
    let half = 1i64 << (PRECISION_BITS - 1);
    let raw = src.as_raw();
    // Horizontal pass (only when the width changes), over the rows the vertical pass uses.
    let (tmp, tw, row0) = if sw != w {
        let first = vert.first().map_or(0, |v| v.0);
        let last = vert.last().map_or(0, |v| v.0 + v.1.len());
        let rows = last - first;
        let mut out = vec![0u8; rows * w as usize * 3];
        for y in 0..rows {
            let line = &raw[(first + y) * sw as usize * 3..(first + y + 1) * sw as usize * 3];
            for (xx, (xmin, k)) in horiz.iter().enumerate() {
                for c in 0..3 {
                    let mut acc = half;
                    for (i, &kv) in k.iter().enumerate() {
                        acc += line[(xmin + i) * 3 + c] as i64 * kv as i64;
                    }
                    out[(y * w as usize + xx) * 3 + c] = clip8(acc);
                }
            }
        }
        (out, w as usize, first)
    } else {
        (raw.to_vec(), sw as usize, 0)
    };
    if sh == h {
        return RgbImage::from_raw(w, h, tmp).unwrap_or_else(|| RgbImage::new(w, h));
    }
    let mut out = vec![0u8; w as usize * h as usize * 3];
    for (yy, (ymin, k)) in vert.iter().enumerate() {
        for x in 0..tw {
            for c in 0..3 {
                let mut acc = half;
                for (i, &kv) in k.iter().enumerate() {
                    acc += tmp[((ymin - row0 + i) * tw + x) * 3 + c] as i64 * kv as i64;
                }
                out[(yy * tw + x) * 3 + c] = clip8(acc);
            }
        }
    }
    RgbImage::from_raw(w, h, out).unwrap_or_else(|| RgbImage::new(w, h))
}

/// Appends the NCHW `f32` planes (value / 255) of a `size`×`size` RGB image to `out`.
pub fn push_tensor(rgb: &RgbImage, out: &mut Vec<f32>) {
    let plane = rgb.width() as usize * rgb.height() as usize;
    let start = out.len();
    out.resize(start + 3 * plane, 0.0);
    // Zipped slices, not indices: no bounds check per value, and the loop vectorises.
    let (r, gb) = out[start..].split_at_mut(plane);
    let (g, b) = gb.split_at_mut(plane);
    for (((p, r), g), b) in rgb.as_raw().chunks_exact(3).zip(r).zip(g).zip(b) {
        *r = p[0] as f32 / 255.0;
        *g = p[1] as f32 / 255.0;
        *b = p[2] as f32 / 255.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_are_channel_planes_of_value_over_255_appended() {
        let img = RgbImage::from_fn(5, 3, |x, y| image::Rgb([x as u8 * 50, y as u8 * 100, 255]));
        let mut out = vec![7.0];
        push_tensor(&img, &mut out);
        assert_eq!(out.len(), 1 + 3 * 15);
        assert_eq!(out[0], 7.0);
        for (i, p) in img.pixels().enumerate() {
            for c in 0..3 {
                assert_eq!(
                    out[1 + c * 15 + i].to_bits(),
                    (p.0[c] as f32 / 255.0).to_bits()
                );
            }
        }
    }

    fn jpeg() -> Vec<u8> {
        let img = RgbImage::from_fn(32, 32, |x, y| image::Rgb([x as u8 * 8, y as u8 * 8, 128]));
        let mut out = std::io::Cursor::new(Vec::new());
        DynamicImage::ImageRgb8(img)
            .write_to(&mut out, image::ImageFormat::Jpeg)
            .unwrap();
        out.into_inner()
    }

    #[test]
    fn over_a_flat_or_absent_surface_the_view_is_the_ground_plane_one() {
        let img = DynamicImage::ImageRgb8(RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x + y) * 2) as u8])
        }));
        let pose = GimbalPose {
            pitch_deg: -60.0,
            roll_deg: 0.0,
            yaw_deg: 0.0,
            agl_m: 50.0,
        };
        let opts = RectifyOptions::default();
        let (plain, _) = rectified(&img, &pose, "hfov:60", opts).unwrap();
        let level = |_: f64, _: f64| Some(12.5f32);
        let none = |_: f64, _: f64| None;
        for surface in [&level as &dyn Fn(f64, f64) -> Option<f32>, &none] {
            let v = rectified_over_surface(&img, &pose, "hfov:60", opts, surface, 0.5).unwrap();
            assert_eq!(v.rgb, plain);
            assert_eq!(v.hidden, 0.0);
            assert!(v.seen.iter().all(|&s| s));
        }
        // A 20 m block between the camera (29 m south of the view centre) and the centre
        // hides the ground just north of it.
        let block = |e: f64, n: f64| {
            Some(if e.abs() < 5.0 && (-6.0..-2.0).contains(&n) {
                20.0
            } else {
                0.0
            })
        };
        let v = rectified_over_surface(&img, &pose, "hfov:60", opts, &block, 0.5).unwrap();
        assert!(v.hidden > 0.01 && v.hidden < 0.5, "{}", v.hidden);
        assert_ne!(v.rgb, plain);
        assert_eq!(v.seen.len(), (plain.width() * plain.height()) as usize);
        for bad in [0.0, -1.0, f64::NAN] {
            assert!(matches!(
                rectified_over_surface(&img, &pose, "hfov:60", opts, &block, bad),
                Err(EncoderError::Rectify { .. })
            ));
        }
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

    /// Index of the first byte of marker `FF m`.
    fn marker(bytes: &[u8], m: u8) -> usize {
        bytes.windows(2).position(|w| w == [0xFF, m]).unwrap()
    }

    #[test]
    fn libjpeg_errors_are_bad_images_not_panics() {
        let full = jpeg();
        // A frame header announcing 0 × 0 pixels (SOF0 height and width fields).
        let mut zero = full.clone();
        let sof = marker(&zero, 0xC0);
        zero[sof + 5..sof + 9].copy_from_slice(&[0, 0, 0, 0]);
        // A frame header announcing 65535 × 65535 pixels (over MAX_IMAGE_PIXELS): refused
        // from the header as too large, not decoded.
        let mut huge = full.clone();
        huge[sof + 5..sof + 9].copy_from_slice(&[0xFF; 4]);
        match decode(&huge) {
            Err(EncoderError::ImageTooLarge {
                width: 65535,
                height: 65535,
                limit: MAX_IMAGE_PIXELS,
                ..
            }) => {}
            other => panic!("huge: {other:?}"),
        }
        // An unsupported precision (libjpeg fails inside its error handler).
        let mut precision = full.clone();
        precision[sof + 4] = 3;
        // A Huffman table marker cut to nothing.
        let mut dht = full.clone();
        let d = marker(&dht, 0xC4);
        dht[d + 2..d + 4].copy_from_slice(&[0, 1]);
        for (name, bytes) in [("zero", zero), ("precision", precision), ("dht", dht)] {
            match decode(&bytes) {
                Err(EncoderError::BadImage { message, .. }) => {
                    assert!(message.starts_with("JPEG: "), "{name}: {message}")
                }
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    #[test]
    fn jpeg_pixels_come_from_libjpeg() {
        // Grey JPEGs decode to RGB with equal channels, the size of the header.
        let grey = image::GrayImage::from_fn(24, 16, |x, y| image::Luma([(x * 10 + y) as u8]));
        let mut out = std::io::Cursor::new(Vec::new());
        DynamicImage::ImageLuma8(grey)
            .write_to(&mut out, image::ImageFormat::Jpeg)
            .unwrap();
        let img = decode(&out.into_inner()).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (24, 16));
        assert!(img.pixels().all(|p| p.0[0] == p.0[1] && p.0[1] == p.0[2]));
    }

    /// `jpeg` with an EXIF APP1 segment carrying only the orientation tag (0x0112).
    fn with_orientation(jpeg: &[u8], orientation: u16) -> Vec<u8> {
        let mut tiff = b"II*\0".to_vec();
        tiff.extend(8u32.to_le_bytes()); // first IFD right after the header
        tiff.extend(1u16.to_le_bytes()); // one entry
        tiff.extend(0x0112u16.to_le_bytes()); // Orientation
        tiff.extend(3u16.to_le_bytes()); // SHORT
        tiff.extend(1u32.to_le_bytes()); // one value
        tiff.extend(orientation.to_le_bytes());
        tiff.extend([0, 0]); // value padding
        tiff.extend(0u32.to_le_bytes()); // no next IFD
        let payload = [b"Exif\0\0".as_slice(), &tiff].concat();
        let len = (payload.len() + 2) as u16;
        [
            &jpeg[..2],
            &[0xFF, 0xE1],
            &len.to_be_bytes(),
            &payload,
            &jpeg[2..],
        ]
        .concat()
    }

    /// The pixels a camera stores for an upright view `d` under EXIF `orientation`,
    /// from the tag's definition (where stored row 0 and column 0 are shown), written
    /// independently of the `image` crate's transforms.
    fn stored_for(d: &RgbImage, orientation: u16) -> RgbImage {
        let (w, h) = d.dimensions();
        let px = |x: u32, y: u32| *d.get_pixel(x, y);
        match orientation {
            1 => d.clone(),
            2 => RgbImage::from_fn(w, h, |x, y| px(w - 1 - x, y)),
            3 => RgbImage::from_fn(w, h, |x, y| px(w - 1 - x, h - 1 - y)),
            4 => RgbImage::from_fn(w, h, |x, y| px(x, h - 1 - y)),
            // Stored is h wide and w tall: stored (c, r) is shown at…
            5 => RgbImage::from_fn(h, w, |c, r| px(r, c)), // row 0 left, column 0 top
            6 => RgbImage::from_fn(h, w, |c, r| px(w - 1 - r, c)), // row 0 right, column 0 top
            7 => RgbImage::from_fn(h, w, |c, r| px(w - 1 - r, h - 1 - c)), // right, bottom
            8 => RgbImage::from_fn(h, w, |c, r| px(r, h - 1 - c)), // left, bottom
            _ => unreachable!(),
        }
    }

    #[test]
    fn exif_orientation_turns_all_eight_upright() {
        // Not square, and no symmetry: a red left third, a green top quarter, a blue
        // ramp left to right. Any wrong flip or turn moves a block.
        let (w, h) = (64, 40);
        let upright = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                if x < w / 3 { 255 } else { 0 },
                if y < h / 4 { 255 } else { 0 },
                (x * 255 / (w - 1)) as u8,
            ])
        });
        for orientation in 1..=8u16 {
            let mut out = std::io::Cursor::new(Vec::new());
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 100)
                .encode_image(&stored_for(&upright, orientation))
                .unwrap();
            let bytes = with_orientation(&out.into_inner(), orientation);
            let got = decode(&bytes).unwrap().to_rgb8();
            assert_eq!(got.dimensions(), (w, h), "orientation {orientation}");
            let diff: f64 = got
                .as_raw()
                .iter()
                .zip(upright.as_raw())
                .map(|(&a, &b)| (a as f64 - b as f64).abs())
                .sum::<f64>()
                / got.as_raw().len() as f64;
            // JPEG at quality 100 differs by a level or two; a wrong transform by ~80.
            assert!(diff < 4.0, "orientation {orientation}: mean |Δ| {diff:.1}");
        }
    }

    #[test]
    fn content_free_frames_are_refused() {
        let flat = DynamicImage::ImageRgb8(RgbImage::from_pixel(64, 64, image::Rgb([0, 0, 0])));
        let thin = DynamicImage::ImageRgb8(RgbImage::from_fn(1, 5000, |_, y| {
            image::Rgb([(y % 256) as u8, 0, 0])
        }));
        let dot = DynamicImage::ImageRgb8(RgbImage::new(1, 1));
        for (name, img) in [("flat", flat), ("thin", thin), ("dot", dot)] {
            assert!(
                matches!(check_content(&img), Err(EncoderError::NoContent { .. })),
                "{name}"
            );
        }
        // A faint texture (±2 levels) and a 16 px frame pass.
        let faint = DynamicImage::ImageRgb8(RgbImage::from_fn(300, 200, |x, y| {
            let v = 128 + ((x / 3 + y / 5) % 5) as u8 - 2;
            image::Rgb([v, v, v])
        }));
        check_content(&faint).unwrap();
        let small = DynamicImage::ImageRgb8(RgbImage::from_fn(16, 16, |x, _| {
            image::Rgb([(x * 16) as u8, 0, 0])
        }));
        check_content(&small).unwrap();
    }
}
