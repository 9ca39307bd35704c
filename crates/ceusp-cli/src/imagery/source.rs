//! What every imagery source provides: its georeferencing and pixel windows.

use ceusp_edge::geo::GeoPoint;

use super::{Crs, ImageryError};

/// A north-up (axis-aligned) pixel → map transform. Pixel coordinates are continuous,
/// with pixel `(i, j)` covering `[i, i+1) × [j, j+1)` (its centre at `i + 0.5`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    /// Map x of the raster's corner `(0, 0)`.
    pub x0: f64,
    /// Map y of the raster's corner `(0, 0)`.
    pub y0: f64,
    /// Map units per pixel along x (columns).
    pub sx: f64,
    /// Map units per pixel along y (rows); negative for a north-up raster.
    pub sy: f64,
}

impl Affine {
    /// Pixel → map.
    pub fn to_map(&self, px: f64, py: f64) -> (f64, f64) {
        (self.x0 + px * self.sx, self.y0 + py * self.sy)
    }

    /// Map → pixel.
    pub fn to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) / self.sx, (y - self.y0) / self.sy)
    }

    pub(crate) fn check(&self) -> Result<(), String> {
        let finite = [self.x0, self.y0, self.sx, self.sy]
            .iter()
            .all(|v| v.is_finite());
        if !finite || self.sx == 0.0 || self.sy == 0.0 {
            return Err(format!("degenerate pixel transform {self:?}"));
        }
        Ok(())
    }
}

/// Pixel ↔ map ↔ WGS-84 for one raster.
#[derive(Debug)]
pub struct Georef {
    /// Pixel → map.
    pub affine: Affine,
    /// The map's CRS.
    pub crs: Crs,
    /// The pixels that hold imagery: the raster (GeoTIFF), or the bounding box of the
    /// tiles present (XYZ, whose pixel grid is the whole world's).
    pub extent: PixelRect,
}

impl Georef {
    /// A WGS-84 point's continuous pixel coordinates (`None` where the CRS cannot
    /// project it).
    pub fn to_pixel(&self, lat_deg: f64, lon_deg: f64) -> Option<(f64, f64)> {
        let (x, y) = self.crs.from_geo(lat_deg, lon_deg)?;
        Some(self.affine.to_pixel(x, y))
    }

    /// The WGS-84 point at continuous pixel coordinates.
    pub fn to_geo(&self, px: f64, py: f64) -> Option<GeoPoint> {
        let (x, y) = self.affine.to_map(px, py);
        self.crs.to_geo(x, y)
    }

    /// Whether a continuous pixel position is at least `margin` pixels inside the extent.
    pub fn inside(&self, px: f64, py: f64, margin: f64) -> bool {
        let e = &self.extent;
        px >= e.x0 as f64 + margin
            && py >= e.y0 as f64 + margin
            && px <= e.x1 as f64 - margin
            && py <= e.y1 as f64 - margin
    }

    /// The extent's outline in WGS-84: its four corners, then a point every eighth of
    /// each side (a projected raster's edges are curves in latitude/longitude).
    pub fn outline(&self) -> Vec<GeoPoint> {
        let e = &self.extent;
        let (x0, y0, x1, y1) = (e.x0 as f64, e.y0 as f64, e.x1 as f64, e.y1 as f64);
        let mut ring = Vec::new();
        let steps = 8;
        let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            for s in 0..steps {
                let t = s as f64 / steps as f64;
                let (px, py) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                if let Some(g) = self.to_geo(px, py) {
                    ring.push(g);
                }
            }
        }
        ring
    }
}

/// A rectangle of whole pixels, `[x0, x1) × [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelRect {
    /// First column.
    pub x0: i64,
    /// First row.
    pub y0: i64,
    /// One past the last column.
    pub x1: i64,
    /// One past the last row.
    pub y1: i64,
}

impl PixelRect {
    /// Width, pixels.
    pub fn width(&self) -> usize {
        (self.x1 - self.x0).max(0) as usize
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        (self.y1 - self.y0).max(0) as usize
    }
}

/// RGB pixels of a [`PixelRect`], with a mask of the ones that hold imagery (not
/// nodata, not transparent, not a missing tile).
#[derive(Clone, Debug)]
pub struct Window {
    /// The rectangle.
    pub rect: PixelRect,
    /// Row-major RGB, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Row-major, true where the pixel holds imagery.
    pub valid: Vec<bool>,
    /// XYZ: tiles the window needed and the folder lacks.
    pub missing_tiles: Vec<std::path::PathBuf>,
}

impl Window {
    /// A window of `rect` with every pixel invalid (black).
    pub fn empty(rect: PixelRect) -> Window {
        let n = rect.width() * rect.height();
        Window {
            rect,
            rgb: vec![0; 3 * n],
            valid: vec![false; n],
            missing_tiles: Vec::new(),
        }
    }

    /// The pixel at absolute raster coordinates, if inside and valid.
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> Option<[f32; 3]> {
        let r = &self.rect;
        if x < r.x0 || y < r.y0 || x >= r.x1 || y >= r.y1 {
            return None;
        }
        let k = (y - r.y0) as usize * r.width() + (x - r.x0) as usize;
        if !self.valid[k] {
            return None;
        }
        let p = &self.rgb[3 * k..3 * k + 3];
        Some([p[0] as f32, p[1] as f32, p[2] as f32])
    }
}

/// A georeferenced raster that can be read a window at a time.
pub trait Imagery {
    /// Its georeferencing.
    fn georef(&self) -> &Georef;
    /// The pixels of `rect` (clipped pixels, outside the raster, are invalid).
    fn read(&mut self, rect: PixelRect) -> Result<Window, ImageryError>;
    /// A one-line identity for checkpoints and the summary (kind, path, size, CRS).
    fn describe(&self) -> String;
}
