//! One crop: a north-up `tile_m` square of ground about a centre, resampled to the
//! model's input.
//!
//! Output pixel `(u, v)` of an `S`-pixel crop covers the ground square east
//! `(u/S − ½)·tile_m … ((u+1)/S − ½)·tile_m` and north the other way round, in the crop
//! centre's local frame. The ground → source-pixel map is exact (through the CRS) on a
//! 9 × 9 mesh and bilinear in between: over a crop the projection is smooth enough that
//! the two differ by far less than a pixel. Each output pixel averages `s × s` bilinear
//! samples, `s` the source pixels per output pixel (rounded up, at most 8): an area
//! filter when downsampling, plain bilinear when not.

use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use image::RgbImage;

use super::source::{Imagery, PixelRect};
use super::ImageryError;

/// Mesh nodes per side of the exact ground → pixel map.
const MESH: usize = 9;
/// Most samples per output pixel and axis.
const MAX_SUPERSAMPLE: usize = 8;

/// A cut crop, or why there is none.
#[derive(Clone, Debug)]
pub enum Crop {
    /// The resampled crop.
    Image(RgbImage),
    /// Part of the footprint has no imagery (outside, nodata, transparent, or missing
    /// XYZ tiles, listed).
    NoImagery {
        /// XYZ tiles the crop needed and the folder lacks.
        missing_tiles: Vec<std::path::PathBuf>,
    },
}

/// Cuts the crop of `tile_m` metres about `centre` from `src`, `out_px` pixels square.
pub fn cut_crop(
    src: &mut dyn Imagery,
    centre: GeoPoint,
    tile_m: f64,
    out_px: u32,
) -> Result<Crop, ImageryError> {
    if out_px == 0 || !(tile_m.is_finite() && tile_m > 0.0) {
        return Err(ImageryError::BadParameter(format!(
            "a crop of {tile_m} m at {out_px} px"
        )));
    }
    let frame = LocalFrame::new(centre);
    let h = tile_m / 2.0;
    let step = tile_m / (MESH - 1) as f64;
    let mut mesh = [(0.0f64, 0.0f64); MESH * MESH];
    let no = || Crop::NoImagery {
        missing_tiles: Vec::new(),
    };
    for b in 0..MESH {
        for a in 0..MESH {
            let g = frame.to_geo(LocalPoint {
                east_m: -h + a as f64 * step,
                north_m: h - b as f64 * step,
            });
            match src.georef().to_pixel(g.lat_deg(), g.lon_deg()) {
                Some(p) => mesh[b * MESH + a] = p,
                None => return Ok(no()),
            }
        }
    }
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in &mesh {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if !(src.georef().inside(x0, y0, 0.0) && src.georef().inside(x1, y1, 0.0)) {
        return Ok(no());
    }
    let rect = PixelRect {
        x0: x0.floor() as i64 - 1,
        y0: y0.floor() as i64 - 1,
        x1: x1.ceil() as i64 + 2,
        y1: y1.ceil() as i64 + 2,
    };
    let win = src.read(rect)?;
    if !win.missing_tiles.is_empty() {
        return Ok(Crop::NoImagery {
            missing_tiles: win.missing_tiles,
        });
    }
    let n = out_px as usize;
    let per_px = ((x1 - x0).max(y1 - y0) / n as f64).ceil();
    let s = (per_px as usize).clamp(1, MAX_SUPERSAMPLE);
    let mut out = RgbImage::new(out_px, out_px);
    let inv = 1.0 / (s * s) as f32;
    let scale = (MESH - 1) as f64 / n as f64;
    for v in 0..n {
        for u in 0..n {
            let mut acc = [0.0f32; 3];
            for q in 0..s {
                let fv = (v as f64 + (q as f64 + 0.5) / s as f64) * scale;
                for p in 0..s {
                    let fu = (u as f64 + (p as f64 + 0.5) / s as f64) * scale;
                    let (x, y) = mesh_at(&mesh, fu, fv);
                    let Some(c) = bilinear(&win, x, y) else {
                        return Ok(no());
                    };
                    acc[0] += c[0];
                    acc[1] += c[1];
                    acc[2] += c[2];
                }
            }
            let px = out.get_pixel_mut(u as u32, v as u32);
            for (o, a) in px.0.iter_mut().zip(acc) {
                *o = (a * inv + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(Crop::Image(out))
}

/// The mesh's bilinear interpolation at mesh coordinates `(fu, fv)` ∈ [0, MESH−1]².
#[inline]
fn mesh_at(mesh: &[(f64, f64); MESH * MESH], fu: f64, fv: f64) -> (f64, f64) {
    let (a, b) = ((fu as usize).min(MESH - 2), (fv as usize).min(MESH - 2));
    let (tu, tv) = (fu - a as f64, fv - b as f64);
    let n = |a: usize, b: usize| mesh[b * MESH + a];
    let (p00, p10, p01, p11) = (n(a, b), n(a + 1, b), n(a, b + 1), n(a + 1, b + 1));
    let lerp = |p: f64, q: f64, t: f64| p + (q - p) * t;
    (
        lerp(lerp(p00.0, p10.0, tu), lerp(p01.0, p11.0, tu), tv),
        lerp(lerp(p00.1, p10.1, tu), lerp(p01.1, p11.1, tu), tv),
    )
}

/// Bilinear sample at continuous pixel coordinates (texel centres at `i + 0.5`); `None`
/// when a texel it needs holds no imagery.
#[inline]
fn bilinear(win: &super::source::Window, x: f64, y: f64) -> Option<[f32; 3]> {
    let (fx, fy) = (x - 0.5, y - 0.5);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (ax, ay) = ((fx - ix) as f32, (fy - iy) as f32);
    let (ix, iy) = (ix as i64, iy as i64);
    let a = win.get(ix, iy)?;
    let b = win.get(ix + 1, iy)?;
    let c = win.get(ix, iy + 1)?;
    let d = win.get(ix + 1, iy + 1)?;
    let mut o = [0.0f32; 3];
    for k in 0..3 {
        let top = a[k] + (b[k] - a[k]) * ax;
        let bot = c[k] + (d[k] - c[k]) * ax;
        o[k] = top + (bot - top) * ay;
    }
    Some(o)
}
