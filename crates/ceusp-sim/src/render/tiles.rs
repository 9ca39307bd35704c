//! The orthophoto: tiles rendered lazily per vintage (each pixel averaging
//! `supersample²` shaded samples) into a bounded [`TileCache`] that holds exactly the
//! tiles the next views need.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use rayon::prelude::*;

use super::{Mosaic, OrthoSpec, Rect, Scene};
use crate::appearance::{Epoch, Style, Vintage};
use crate::world::World;

/// One rendered orthophoto tile: RGB8, row 0 at the north edge.
pub type Tile = Vec<u8>;

/// Key of a tile: vintage and tile column/row (row 0 at the world's north edge).
pub type TileKey = (Vintage, i32, i32);

/// Renders one orthophoto tile.
pub fn render_tile(scene: &Scene<'_>, spec: &OrthoSpec, tx: i32, ty: i32) -> Tile {
    let n = spec.tile_px as usize;
    let ss = spec.supersample.max(1);
    let size = scene.world.config.size_m;
    let mut out = vec![0u8; n * n * 3];
    let inv = 1.0 / (ss * ss) as f32;
    for j in 0..n {
        let gy = ty as f64 * n as f64 + j as f64;
        for i in 0..n {
            let gx = tx as f64 * n as f64 + i as f64;
            let mut acc = [0.0f32; 3];
            // One shadow ray per object per pixel: sub-samples on the object of the
            // first sub-sample share its sun visibility (shadow edges on one surface are
            // pixel-sharp; roof and crown edges keep their own rays).
            let mut first: Option<(u64, f32)> = None;
            for sj in 0..ss {
                for si in 0..ss {
                    let fx = (si as f64 + 0.5) / ss as f64;
                    let fy = (sj as f64 + 0.5) / ss as f64;
                    let x = (gx + fx) * spec.gsd_m;
                    let y = size - (gy + fy) * spec.gsd_m;
                    let (albedo, nrm, z, id) = scene.surface(x, y);
                    let vis = match first {
                        Some((fid, v)) if fid == id && id >> 32 != 2 => v,
                        _ => {
                            let v = scene.shadow_at(x, y, nrm, z);
                            first.get_or_insert((id, v));
                            v
                        }
                    };
                    let c = scene.lit(albedo, nrm, vis);
                    acc[0] += c[0];
                    acc[1] += c[1];
                    acc[2] += c[2];
                }
            }
            // The sensor integrates radiance over the pixel, then applies its response.
            let c = scene
                .epoch
                .grade([acc[0] * inv, acc[1] * inv, acc[2] * inv]);
            let o = (j * n + i) * 3;
            for k in 0..3 {
                out[o + k] = (c[k] * 255.0 + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// A bounded cache of orthophoto tiles for the three vintages.
pub struct TileCache<'a> {
    pub(super) world: &'a World,
    epochs: [Epoch; 3],
    pub(super) spec: OrthoSpec,
    pub(super) tiles: HashMap<TileKey, Arc<Tile>>,
    rendered: usize,
}

impl<'a> TileCache<'a> {
    /// An empty cache (style 0).
    pub fn new(world: &'a World, spec: OrthoSpec) -> Self {
        Self::with_style(world, spec, &Style::temperate())
    }

    /// An empty cache whose vintages are seen in `style`.
    pub fn with_style(world: &'a World, spec: OrthoSpec, style: &Style) -> Self {
        let epochs = Vintage::ALL.map(|v| Epoch::styled(v, world.config.seed, style));
        TileCache {
            world,
            epochs,
            spec,
            tiles: HashMap::new(),
            rendered: 0,
        }
    }

    /// The epoch of a vintage.
    pub fn epoch(&self, v: Vintage) -> &Epoch {
        &self.epochs[v as usize]
    }

    /// The scene seen at a vintage.
    pub fn scene(&self, v: Vintage) -> Scene<'_> {
        Scene {
            world: self.world,
            epoch: &self.epochs[v as usize],
        }
    }

    /// The orthophoto parameters.
    pub fn spec(&self) -> &OrthoSpec {
        &self.spec
    }

    /// Tiles rendered so far (cache misses).
    pub fn rendered(&self) -> usize {
        self.rendered
    }

    /// Tiles held now.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// Whether no tile is held.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// The tile keys covering a world rectangle at a vintage.
    pub fn keys_for(&self, v: Vintage, r: Rect) -> impl Iterator<Item = TileKey> {
        let (g, n, s) = (
            self.spec.gsd_m,
            self.spec.tile_px as f64,
            self.world.config.size_m,
        );
        let tx0 = (r.0 / g / n).floor() as i32;
        let tx1 = (r.2 / g / n).floor() as i32;
        let ty0 = ((s - r.3) / g / n).floor() as i32;
        let ty1 = ((s - r.1) / g / n).floor() as i32;
        (ty0..=ty1).flat_map(move |ty| (tx0..=tx1).map(move |tx| (v, tx, ty)))
    }

    /// Makes exactly `keys` resident: renders the missing ones in parallel, drops the rest.
    pub fn retain_exactly(&mut self, keys: &BTreeSet<TileKey>) {
        self.tiles.retain(|k, _| keys.contains(k));
        let missing: Vec<TileKey> = keys
            .iter()
            .filter(|k| !self.tiles.contains_key(k))
            .copied()
            .collect();
        let (world, epochs, spec) = (self.world, &self.epochs, &self.spec);
        let rendered: Vec<(TileKey, Tile)> = missing
            .par_iter()
            .map(|&(v, tx, ty)| {
                let scene = Scene {
                    world,
                    epoch: &epochs[v as usize],
                };
                ((v, tx, ty), render_tile(&scene, spec, tx, ty))
            })
            .collect();
        self.rendered += rendered.len();
        for (k, t) in rendered {
            self.tiles.insert(k, Arc::new(t));
        }
    }

    /// A read-only view of the resident tiles of one vintage.
    pub fn mosaic(&self, v: Vintage) -> Mosaic<'_> {
        Mosaic::new(self, v)
    }
}
