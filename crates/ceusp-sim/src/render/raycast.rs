//! Rays through the scene: the walk over the spatial grid's cells along a ray's ground
//! projection (shared by shadow rays and view rays), and the nearest surface a drone
//! ray meets ([`Hit`]): a top surface or a building wall.

use super::Scene;
use crate::geom::{ray_ellipsoid, ray_prism, Face, V3};
use crate::world::CELL_M;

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
pub(super) fn walk_cells(
    o: V3,
    d: V3,
    t0: f64,
    t1: f64,
    mut f: impl FnMut(i64, i64, f64, f64) -> bool,
) {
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

impl Scene<'_> {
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
}
