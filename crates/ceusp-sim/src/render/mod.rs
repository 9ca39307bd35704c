//! Rendering: orthographic tiles (the "satellite" orthophoto) and perspective drone views,
//! both by sampling the vector scene.
//!
//! The orthophoto is rendered per tile, lazily, into a bounded [`TileCache`]; each pixel
//! is the average of `supersample²` samples, each of which finds the top surface (roof,
//! crown, car or ground), shades it, and casts a shadow ray towards the sun through the
//! spatial grid. Satellite crops resample the orthophoto with an area filter.
//!
//! Drone views cast one ray per pixel from the camera and intersect building prisms,
//! tree crowns and the ground, so roofs shift with parallax and facades appear. A ray
//! that lands on a roof, crown or ground point takes its colour from the drone epoch's
//! orthophoto at that point (a true orthophoto holds exactly the top surface's colour
//! there); facades, which no orthophoto shows, are shaded directly.
//!
//! Oblique views ([`drone_view_with`] and a [`FarField`]) follow rays up to a horizontal
//! distance; beyond it, above the horizon and outside the world they show a flat haze
//! colour, and their tiles come from the frustum's ground intersection ([`view_rect`]).

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use rayon::prelude::*;

use super::appearance::{self, Epoch, Style, Vintage};
use super::camera::Camera;
use super::geom::{ray_ellipsoid, ray_prism, Face, V3};
use super::world::{Ground, World, CELL_M};

/// Orthophoto parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrthoSpec {
    /// Ground sample distance, metres per pixel.
    pub gsd_m: f64,
    /// Tile side, pixels.
    pub tile_px: u32,
    /// Samples per pixel side (2 → 4 samples per pixel).
    pub supersample: u32,
}

impl Default for OrthoSpec {
    fn default() -> Self {
        OrthoSpec {
            gsd_m: 0.2,
            tile_px: 256,
            supersample: 2,
        }
    }
}

/// A world with the epoch it is seen in.
#[derive(Clone, Copy, Debug)]
pub struct Scene<'a> {
    /// The scene.
    pub world: &'a World,
    /// The time of the view.
    pub epoch: &'a Epoch,
}

/// What a drone ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Hit {
    /// Ground, a roof or a crown: take the orthophoto colour at this point.
    Top(V3),
    /// A wall of building `index`.
    Facade {
        /// Hit point.
        p: V3,
        /// Building index.
        index: u32,
        /// Which wall.
        face: Face,
    },
}

/// Calls `f(cx, cy, t_in, t_out)` for the grid cells that the ray's ground projection
/// crosses for `t ∈ [t0, t1]`, in order, until `f` returns `false`.
fn walk_cells(o: V3, d: V3, t0: f64, t1: f64, mut f: impl FnMut(i64, i64, f64, f64) -> bool) {
    let p = [o[0] + d[0] * t0, o[1] + d[1] * t0];
    let (mut cx, mut cy) = (
        (p[0] / CELL_M).floor() as i64,
        (p[1] / CELL_M).floor() as i64,
    );
    let axis = |o: f64, d: f64, c: i64| -> (i64, f64, f64) {
        if d > 1e-12 {
            (1, ((c + 1) as f64 * CELL_M - o) / d, CELL_M / d)
        } else if d < -1e-12 {
            (-1, (c as f64 * CELL_M - o) / d, -CELL_M / d)
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    };
    let (sx, mut tx, dx) = axis(o[0], d[0], cx);
    let (sy, mut ty, dy) = axis(o[1], d[1], cy);
    let mut t_in = t0;
    for _ in 0..4096 {
        let t_out = tx.min(ty).min(t1);
        if !f(cx, cy, t_in, t_out) || t_out >= t1 {
            return;
        }
        t_in = t_out;
        if tx < ty {
            cx += sx;
            tx += dx;
        } else {
            cy += sy;
            ty += dy;
        }
    }
}

enum Top {
    Ground,
    Site,
    Roof(u32),
    Tree(u32),
    Car([f32; 3], f64, f64),
}

impl Scene<'_> {
    /// Light arriving at a surface with normal `n` and sun visibility `vis`.
    #[inline]
    fn light(&self, n: V3, vis: f32) -> [f32; 3] {
        let s = self.epoch.sun;
        let direct = ((n[0] * s[0] + n[1] * s[1] + n[2] * s[2]).max(0.0) as f32) * vis;
        let sky = 0.55 + 0.45 * n[2] as f32;
        let (a, b) = (self.epoch.sky_rgb, self.epoch.sun_rgb);
        [
            a[0] * sky + b[0] * direct,
            a[1] * sky + b[1] * direct,
            a[2] * sky + b[2] * direct,
        ]
    }

    /// Fraction of sunlight reaching point `p` (0 in a building's shadow, partial under trees).
    pub fn sun_visibility(&self, p: V3) -> f32 {
        let s = self.epoch.sun;
        if s[2] <= 0.02 {
            return 0.0;
        }
        let w = self.world;
        let t_max = (w.max_height - p[2]) / s[2];
        if t_max <= 0.0 {
            return 1.0;
        }
        let mut vis = 1.0f32;
        walk_cells(p, s, 0.0, t_max, |cx, cy, t_in, t_out| {
            for &bi in w.building_grid.cell(cx, cy) {
                let b = &w.buildings[bi as usize];
                if b.height <= p[2] || !self.epoch.has_building(b) {
                    continue;
                }
                if ray_prism(p, s, &b.footprint, b.height).is_some() {
                    vis = 0.0;
                    return false;
                }
            }
            for &ti in w.tree_grid.cell(cx, cy) {
                let t = &w.trees[ti as usize];
                if t.crown_z + t.rz <= p[2] || !self.epoch.has_tree(ti) {
                    continue;
                }
                if let Some(th) = ray_ellipsoid(p, s, [t.x, t.y, t.crown_z], t.r, t.rz) {
                    if th >= t_in && th < t_out {
                        vis *= 0.3;
                    }
                }
            }
            vis > 0.02
        });
        vis
    }

    fn top(&self, x: f64, y: f64) -> (f64, Top) {
        let w = self.world;
        let (mut z, mut top) = (0.0, Top::Ground);
        for &bi in w.building_grid.at(x, y) {
            let b = &w.buildings[bi as usize];
            if b.height > z && b.footprint.contains(x, y) {
                if self.epoch.has_building(b) {
                    z = b.height;
                    top = Top::Roof(bi);
                } else if matches!(top, Top::Ground) {
                    top = Top::Site;
                }
            }
        }
        for &ti in w.tree_grid.at(x, y) {
            let t = &w.trees[ti as usize];
            let d2 = (x - t.x).powi(2) + (y - t.y).powi(2);
            if d2 < t.r * t.r && self.epoch.has_tree(ti) {
                let tz = t.crown_z + t.rz * (1.0 - d2 / (t.r * t.r)).sqrt();
                if tz > z {
                    z = tz;
                    top = Top::Tree(ti);
                }
            }
        }
        if z < 1.5 {
            for &ci in w.car_grid.at(x, y) {
                let c = &w.cars[ci as usize];
                if c.rect.contains(x, y) {
                    if let Some(colour) = self.epoch.car(c) {
                        let (u, _) = c.rect.local(x, y);
                        z = 1.5;
                        top = Top::Car(colour, u, c.rect.hu);
                        break;
                    }
                }
            }
        }
        (z, top)
    }

    /// The top surface seen straight down at `(x, y)`: albedo, normal, height and an id
    /// of the object (so neighbouring samples on the same object can share a shadow ray).
    fn surface(&self, x: f64, y: f64) -> ([f32; 3], V3, f64, u64) {
        let w = self.world;
        let (z, top) = self.top(x, y);
        let up = [0.0, 0.0, 1.0];
        match top {
            Top::Ground => (
                appearance::ground_albedo(w, self.epoch, w.ground_at(x, y), x, y),
                up,
                z,
                0,
            ),
            Top::Site => {
                // The footprint of a building not yet built: a construction site.
                let g = w.ground_at(x, y);
                let a = if matches!(g, Ground::Road { .. }) {
                    appearance::ground_albedo(w, self.epoch, g, x, y)
                } else {
                    site_albedo(w, self.epoch, x, y)
                };
                (a, up, z, 0)
            }
            Top::Roof(bi) => {
                let (a, n) = appearance::roof(w, self.epoch, &w.buildings[bi as usize], x, y);
                (a, n, z, 1 << 32 | bi as u64)
            }
            Top::Tree(ti) => {
                let t = &w.trees[ti as usize];
                let (dx, dy) = ((x - t.x) / t.r, (y - t.y) / t.r);
                let nz = (1.0 - dx * dx - dy * dy).max(0.0).sqrt();
                let n = [dx * 0.8, dy * 0.8, nz.max(0.25)];
                (
                    appearance::tree_albedo(w, self.epoch, t, x, y),
                    n,
                    z,
                    2 << 32 | ti as u64,
                )
            }
            Top::Car(colour, u, hu) => (appearance::car_albedo(colour, u, hu), up, z, 3 << 32),
        }
    }

    fn shadow_at(&self, x: f64, y: f64, n: V3, z: f64) -> f32 {
        self.sun_visibility([x + n[0] * 0.05, y + n[1] * 0.05, z + 0.03])
    }

    #[inline]
    fn lit(&self, albedo: [f32; 3], n: V3, vis: f32) -> [f32; 3] {
        let l = self.light(n, vis);
        [albedo[0] * l[0], albedo[1] * l[1], albedo[2] * l[2]]
    }

    /// Linear radiance of the top surface seen straight down at `(x, y)`.
    pub fn ortho_radiance(&self, x: f64, y: f64) -> [f32; 3] {
        let (albedo, n, z, _) = self.surface(x, y);
        self.lit(albedo, n, self.shadow_at(x, y, n, z))
    }

    /// Display colour of the top surface at `(x, y)` (radiance graded by the epoch).
    pub fn ortho_colour(&self, x: f64, y: f64) -> [f32; 3] {
        self.epoch.grade(self.ortho_radiance(x, y))
    }

    /// The nearest surface along a ray from a camera above the scene.
    pub fn cast(&self, o: V3, d: V3) -> Hit {
        if d[2] >= -1e-6 {
            return Hit::Top([o[0] + d[0] * 1e4, o[1] + d[1] * 1e4, 0.0]);
        }
        self.cast_within(o, d, f64::INFINITY).unwrap_or(Hit::Top([
            o[0] + d[0] * 1e4,
            o[1] + d[1] * 1e4,
            0.0,
        ]))
    }

    /// The nearest surface along a ray up to ray parameter `t_max`, or `None` if the ray
    /// meets nothing (nor the ground) before it.
    pub fn cast_within(&self, o: V3, d: V3, t_max: f64) -> Option<Hit> {
        let w = self.world;
        if d[2] >= -1e-6 && o[2] > w.max_height + 0.1 {
            return None;
        }
        let zmax = w.max_height + 0.1;
        let t0 = if o[2] > zmax {
            (o[2] - zmax) / -d[2]
        } else {
            0.0
        };
        // A ray that never comes down ends at `t_max` (it can still meet a wall).
        let tg = if d[2] < -1e-12 {
            o[2] / -d[2]
        } else {
            f64::INFINITY
        };
        let mut best_t = tg;
        let mut best: Option<(u32, Face)> = None;
        walk_cells(o, d, t0, tg.min(t_max), |cx, cy, _t_in, t_out| {
            // The ray is lowest where it leaves the cell: objects below that are missed.
            let z_low = o[2] + d[2] * t_out;
            for &bi in w.building_grid.cell(cx, cy) {
                let b = &w.buildings[bi as usize];
                if b.height < z_low || !self.epoch.has_building(b) {
                    continue;
                }
                if let Some((t, face)) = ray_prism(o, d, &b.footprint, b.height) {
                    if t < best_t {
                        best_t = t;
                        best = Some((bi, face));
                    }
                }
            }
            for &ti in w.tree_grid.cell(cx, cy) {
                let t = &w.trees[ti as usize];
                if t.crown_z + t.rz < z_low || !self.epoch.has_tree(ti) {
                    continue;
                }
                if let Some(th) = ray_ellipsoid(o, d, [t.x, t.y, t.crown_z], t.r, t.rz) {
                    if th < best_t {
                        best_t = th;
                        best = None;
                    }
                }
            }
            best_t > t_out
        });
        if best_t > t_max || !best_t.is_finite() {
            return None;
        }
        let p = [
            o[0] + d[0] * best_t,
            o[1] + d[1] * best_t,
            o[2] + d[2] * best_t,
        ];
        Some(match best {
            Some((index, face @ Face::Side { .. })) => Hit::Facade { p, index, face },
            _ => Hit::Top(p),
        })
    }

    /// Display colour of a facade point.
    pub fn facade_colour(&self, index: u32, face: Face, p: V3) -> [f32; 3] {
        let b = &self.world.buildings[index as usize];
        let Face::Side { nx, ny, along } = face else {
            return [0.5; 3];
        };
        let a = appearance::facade_albedo(self.epoch, b, along, p[2]);
        let l = self.light([nx, ny, 0.0], 1.0);
        self.epoch.grade([a[0] * l[0], a[1] * l[1], a[2] * l[2]])
    }
}

fn site_albedo(w: &World, epoch: &Epoch, x: f64, y: f64) -> [f32; 3] {
    let k = 0.85 + 0.3 * super::noise::fbm(w.config.seed ^ 0x517e, x, y, 5.0, 3);
    let s = epoch.materials.site;
    [s[0] * k, s[1] * k, s[2] * k]
}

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

/// A world-space rectangle `(min_x, min_y, max_x, max_y)`, metres.
pub type Rect = (f64, f64, f64, f64);

/// A bounded cache of orthophoto tiles for the three vintages.
pub struct TileCache<'a> {
    world: &'a World,
    epochs: [Epoch; 3],
    spec: OrthoSpec,
    tiles: HashMap<TileKey, Arc<Tile>>,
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

/// Samples one vintage's orthophoto across tile borders (a dense index over the
/// resident tiles, so a texel costs no hashing).
pub struct Mosaic<'a> {
    spec: OrthoSpec,
    size_m: f64,
    tx0: i64,
    ty0: i64,
    ntx: i64,
    nty: i64,
    tiles: Vec<Option<&'a Tile>>,
}

impl<'a> Mosaic<'a> {
    fn new(cache: &'a TileCache<'a>, vintage: Vintage) -> Self {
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
    fn row_into(&self, iy: i64, ix0: i64, out: &mut [[f32; 3]]) {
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

/// Area-resampling weights: for each output index, `(first source index, weights)`.
fn area_weights(src0: f64, scale: f64, out: u32) -> Vec<(i64, Vec<f32>)> {
    (0..out)
        .map(|i| {
            let (a, b) = (src0 + i as f64 * scale, src0 + (i + 1) as f64 * scale);
            let first = a.floor() as i64;
            let mut w = Vec::new();
            let mut k = first;
            while (k as f64) < b {
                let overlap = (b.min((k + 1) as f64) - a.max(k as f64)).max(0.0);
                w.push((overlap / scale) as f32);
                k += 1;
            }
            (first, w)
        })
        .collect()
}

/// A north-up satellite crop: `crop_px` orthophoto pixels square around `(cx, cy)`,
/// resampled to `out_px` with an exact area (box) filter, separably.
pub fn satellite_view(m: &Mosaic<'_>, cx: f64, cy: f64, crop_px: u32, out_px: u32) -> Vec<u8> {
    let g = m.spec.gsd_m;
    let (cgx, cgy) = (cx / g, (m.size_m - cy) / g);
    let scale = crop_px as f64 / out_px as f64;
    let (sx0, sy0) = (cgx - crop_px as f64 / 2.0, cgy - crop_px as f64 / 2.0);
    let wx = area_weights(sx0, scale, out_px);
    let wy = area_weights(sy0, scale, out_px);
    let ix0 = wx[0].0;
    let ix1 = wx.last().map_or(ix0, |(f, w)| f + w.len() as i64);
    let width = (ix1 - ix0) as usize;
    // Horizontal pass over the source rows the vertical pass needs.
    let iy0 = wy[0].0;
    let iy1 = wy.last().map_or(iy0, |(f, w)| f + w.len() as i64);
    let mut rows = vec![[0.0f32; 3]; (iy1 - iy0) as usize * out_px as usize];
    let mut line = vec![[0.0f32; 3]; width];
    for (r, iy) in (iy0..iy1).enumerate() {
        m.row_into(iy, ix0, &mut line);
        for (i, (first, w)) in wx.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (t, wt) in w.iter().enumerate() {
                let p = line[(first - ix0) as usize + t];
                acc[0] += p[0] * wt;
                acc[1] += p[1] * wt;
                acc[2] += p[2] * wt;
            }
            rows[r * out_px as usize + i] = acc;
        }
    }
    let mut out = vec![0u8; (out_px * out_px * 3) as usize];
    for (j, (first, w)) in wy.iter().enumerate() {
        for i in 0..out_px as usize {
            let mut acc = [0.0f32; 3];
            for (t, wt) in w.iter().enumerate() {
                let p = rows[((first - iy0) as usize + t) * out_px as usize + i];
                acc[0] += p[0] * wt;
                acc[1] += p[1] * wt;
                acc[2] += p[2] * wt;
            }
            let o = (j * out_px as usize + i) * 3;
            for c in 0..3 {
                out[o + c] = (acc[c] + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// The world rectangle a satellite crop reads (with a filter margin).
pub fn satellite_rect(spec: &OrthoSpec, cx: f64, cy: f64, crop_px: u32) -> Rect {
    let h = crop_px as f64 * spec.gsd_m / 2.0 + 2.0 * spec.gsd_m;
    (cx - h, cy - h, cx + h, cy + h)
}

/// The world rectangle a drone view may sample (ground footprint and margin).
pub fn drone_rect(cam: &Camera) -> Rect {
    let f = cam.ground_footprint();
    let (mut x0, mut y0, mut x1, mut y1) = (cam.pose.x, cam.pose.y, cam.pose.x, cam.pose.y);
    for (x, y) in f {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (x0 - 2.0, y0 - 2.0, x1 + 2.0, y1 + 2.0)
}

/// How an oblique view ends: rays are followed up to a horizontal distance from the
/// camera; what lies farther, above the horizon or outside the world is a flat haze
/// colour (the epoch's `far_rgb`), blended in linearly from `fog_start_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FarField {
    /// Horizontal distance from the camera beyond which nothing is rendered, metres.
    pub max_dist_m: f64,
    /// Horizontal distance where the haze starts, metres.
    pub fog_start_m: f64,
}

impl FarField {
    /// The rule for a camera at height `alt`: haze from 3× to 4× the height.
    pub fn for_altitude(alt: f64) -> FarField {
        FarField {
            max_dist_m: 4.0 * alt,
            fog_start_m: 3.0 * alt,
        }
    }
}

/// The world rectangle an oblique view samples: where the frustum meets the ground within
/// the far distance (the image border sampled densely, rays clamped at `max_dist_m`),
/// with the camera's own position (roofs between it and the ground hits), a margin, and
/// clipped to the world.
pub fn view_rect(cam: &Camera, far: &FarField, world_size_m: f64) -> Rect {
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    let (cx, cy, alt) = (cam.pose.x, cam.pose.y, cam.pose.alt);
    let (mut x0, mut y0, mut x1, mut y1) = (cx, cy, cx, cy);
    const N: usize = 32;
    let mut add = |px: f64, py: f64| {
        let d = cam.ray(px, py);
        let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let t = if d[2] < -1e-9 && alt / -d[2] * hn <= far.max_dist_m {
            alt / -d[2]
        } else if hn > 1e-12 {
            far.max_dist_m / hn
        } else {
            return;
        };
        let (x, y) = (cx + d[0] * t, cy + d[1] * t);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    };
    for k in 0..=N {
        let f = k as f64 / N as f64;
        add(f * w, 0.0);
        add(f * w, h);
        add(0.0, f * h);
        add(w, f * h);
    }
    // Between border samples the clamped edge is an arc: cover its bulge.
    let m = 2.0 + 0.01 * far.max_dist_m;
    let clip = |v: f64| v.clamp(-1.0, world_size_m + 1.0);
    (clip(x0 - m), clip(y0 - m), clip(x1 + m), clip(y1 + m))
}

/// Renders a drone view (display values 0–255 as `f32`, before the sensor model).
pub fn drone_view(scene: &Scene<'_>, ortho: &Mosaic<'_>, cam: &Camera) -> Vec<[f32; 3]> {
    drone_view_with(scene, ortho, cam, None)
}

/// [`drone_view`], with a far-field rule for oblique views (`None`: the nadir renderer).
pub fn drone_view_with(
    scene: &Scene<'_>,
    ortho: &Mosaic<'_>,
    cam: &Camera,
    far: Option<&FarField>,
) -> Vec<[f32; 3]> {
    let Some(far) = far else {
        return nadir_view(scene, ortho, cam);
    };
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let o = cam.centre();
    let size = scene.world.config.size_m;
    let sky = scene.epoch.far_rgb.map(|v| v * 255.0);
    let span = (far.max_dist_m - far.fog_start_m).max(1e-9);
    let mut out = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
            let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
            let t_max = if hn > 1e-12 {
                far.max_dist_m / hn
            } else {
                f64::INFINITY
            };
            let hit = scene.cast_within(o, d, t_max);
            let (c, p) = match hit {
                Some(Hit::Top(p)) => (ortho.sample_world(p[0], p[1]), p),
                Some(Hit::Facade { p, index, face }) => {
                    (scene.facade_colour(index, face, p).map(|v| v * 255.0), p)
                }
                None => {
                    out.push(sky);
                    continue;
                }
            };
            if !(0.0..=size).contains(&p[0]) || !(0.0..=size).contains(&p[1]) {
                out.push(sky);
                continue;
            }
            let dist = ((p[0] - o[0]).powi(2) + (p[1] - o[1]).powi(2)).sqrt();
            let f = (((dist - far.fog_start_m) / span).clamp(0.0, 1.0)) as f32;
            out.push(appearance::lerp3(c, sky, f));
        }
    }
    out
}

fn nadir_view(scene: &Scene<'_>, ortho: &Mosaic<'_>, cam: &Camera) -> Vec<[f32; 3]> {
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let o = cam.centre();
    let mut out = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
            let c = match scene.cast(o, d) {
                Hit::Top(p) => ortho.sample_world(p[0], p[1]),
                Hit::Facade { p, index, face } => {
                    scene.facade_colour(index, face, p).map(|v| v * 255.0)
                }
            };
            out.push(c);
        }
    }
    out
}
