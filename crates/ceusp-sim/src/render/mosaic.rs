//! Reading the orthophoto across tile borders: a [`Mosaic`] indexes one vintage's
//! resident tiles densely, for bilinear samples (drone views) and row copies
//! (satellite crops) without hashing per texel.

use super::{OrthoSpec, Tile, TileCache};
use crate::appearance::Vintage;

/// Samples one vintage's orthophoto across tile borders (a dense index over the
/// resident tiles, so a texel costs no hashing).
pub struct Mosaic<'a> {
    pub(super) spec: OrthoSpec,
    pub(super) size_m: f64,
    tx0: i64,
    ty0: i64,
    ntx: i64,
    nty: i64,
    tiles: Vec<Option<&'a Tile>>,
}

impl<'a> Mosaic<'a> {
    pub(super) fn new(cache: &'a TileCache<'a>, vintage: Vintage) -> Self {
        let keys = cache.tiles.keys().filter(|k| k.0 == vintage);
        let (mut tx0, mut ty0, mut tx1, mut ty1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for &(_, tx, ty) in keys {
            tx0 = tx0.min(tx as i64);
            ty0 = ty0.min(ty as i64);
            tx1 = tx1.max(tx as i64);
            ty1 = ty1.max(ty as i64);
        }
        let (ntx, nty) = if tx1 >= tx0 {
            (tx1 - tx0 + 1, ty1 - ty0 + 1)
        } else {
            (0, 0)
        };
        let mut tiles = vec![None; (ntx * nty) as usize];
        for (&(v, tx, ty), t) in &cache.tiles {
            if v == vintage {
                tiles[((ty as i64 - ty0) * ntx + (tx as i64 - tx0)) as usize] = Some(t.as_ref());
            }
        }
        Mosaic {
            spec: cache.spec,
            size_m: cache.world.config.size_m,
            tx0,
            ty0,
            ntx,
            nty,
            tiles,
        }
    }

    #[inline]
    fn texel(&self, ix: i64, iy: i64) -> [f32; 3] {
        let n = self.spec.tile_px as i64;
        let (tx, ty) = (ix.div_euclid(n) - self.tx0, iy.div_euclid(n) - self.ty0);
        if tx < 0 || ty < 0 || tx >= self.ntx || ty >= self.nty {
            return [128.0; 3];
        }
        match self.tiles[(ty * self.ntx + tx) as usize] {
            Some(t) => {
                let o = ((iy.rem_euclid(n) * n + ix.rem_euclid(n)) * 3) as usize;
                [t[o] as f32, t[o + 1] as f32, t[o + 2] as f32]
            }
            None => [128.0; 3],
        }
    }

    /// Copies texels `ix0..ix0 + out.len()` of row `iy` (tile by tile, no per-texel lookup).
    pub(super) fn row_into(&self, iy: i64, ix0: i64, out: &mut [[f32; 3]]) {
        let n = self.spec.tile_px as i64;
        let (ty, ly) = (iy.div_euclid(n) - self.ty0, iy.rem_euclid(n));
        let mut k = 0usize;
        while k < out.len() {
            let ix = ix0 + k as i64;
            let (tx, lx) = (ix.div_euclid(n) - self.tx0, ix.rem_euclid(n));
            let run = ((n - lx) as usize).min(out.len() - k);
            let tile = if tx >= 0 && ty >= 0 && tx < self.ntx && ty < self.nty {
                self.tiles[(ty * self.ntx + tx) as usize]
            } else {
                None
            };
            match tile {
                Some(t) => {
                    let start = ((ly * n + lx) * 3) as usize;
                    for (o, p) in out[k..k + run]
                        .iter_mut()
                        .zip(t[start..start + run * 3].chunks_exact(3))
                    {
                        *o = [p[0] as f32, p[1] as f32, p[2] as f32];
                    }
                }
                None => out[k..k + run].iter_mut().for_each(|o| *o = [128.0; 3]),
            }
            k += run;
        }
    }

    /// Bilinear sample at continuous global pixel coordinates (texel centres at `i + 0.5`).
    #[inline]
    pub fn sample_px(&self, gx: f64, gy: f64) -> [f32; 3] {
        let (fx, fy) = (gx - 0.5, gy - 0.5);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (ax, ay) = ((fx - x0) as f32, (fy - y0) as f32);
        let (ix, iy) = (x0 as i64, y0 as i64);
        let a = self.texel(ix, iy);
        let b = self.texel(ix + 1, iy);
        let c = self.texel(ix, iy + 1);
        let d = self.texel(ix + 1, iy + 1);
        let mut o = [0.0f32; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * ax;
            let bot = c[k] + (d[k] - c[k]) * ax;
            o[k] = top + (bot - top) * ay;
        }
        o
    }

    /// Bilinear sample at a world point, 0–255 per channel.
    #[inline]
    pub fn sample_world(&self, x: f64, y: f64) -> [f32; 3] {
        let g = self.spec.gsd_m;
        self.sample_px(x / g, (self.size_m - y) / g)
    }
}
