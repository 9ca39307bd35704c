//! Shading the scene: what the orthophoto sees straight down at a point (roof, crown,
//! car or ground, with its albedo and normal), the light it gets (sun through the shadow
//! ray, sky), and the colour of facades, which only drone views show.

use super::raycast::walk_cells;
use super::Scene;
use crate::appearance::{self, Epoch};
use crate::geom::{ray_ellipsoid, ray_prism, Face, V3};
use crate::world::{Ground, World};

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
    pub(super) fn surface(&self, x: f64, y: f64) -> ([f32; 3], V3, f64, u64) {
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

    pub(super) fn shadow_at(&self, x: f64, y: f64, n: V3, z: f64) -> f32 {
        self.sun_visibility([x + n[0] * 0.05, y + n[1] * 0.05, z + 0.03])
    }

    #[inline]
    pub(super) fn lit(&self, albedo: [f32; 3], n: V3, vis: f32) -> [f32; 3] {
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
    let k = 0.85 + 0.3 * crate::noise::fbm(w.config.seed ^ 0x517e, x, y, 5.0, 3);
    let s = epoch.materials.site;
    [s[0] * k, s[1] * k, s[2] * k]
}
