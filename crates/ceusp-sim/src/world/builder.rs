//! How the scene is put together: the world under construction ([`Builder`]) with the
//! placement rules every generator step goes through (inside the world, clear of the river
//! and the curved avenues, colours drawn per building), and [`World::generate`], which
//! runs the steps in order (streets, blocks, riverside trees) and indexes the result.

use super::blocks::fill_block;
use super::streets::{add_curves, add_grid};
use super::{
    Building, CarSlot, Grid, Patch, PatchKind, Road, RoadKind, RoofStyle, Shape, Tree, World,
    WorldConfig,
};
use crate::geom::{segment_distance, Obb};
use crate::rng::Rng;

const WALLS: [[f32; 3]; 6] = [
    [0.80, 0.75, 0.64],
    [0.86, 0.86, 0.83],
    [0.62, 0.62, 0.63],
    [0.62, 0.40, 0.32],
    [0.74, 0.68, 0.58],
    [0.55, 0.58, 0.62],
];
const FLAT_ROOFS: [[f32; 3]; 7] = [
    [0.66, 0.65, 0.62],
    [0.52, 0.52, 0.52],
    [0.78, 0.78, 0.76],
    [0.42, 0.43, 0.45],
    [0.58, 0.55, 0.50],
    [0.40, 0.55, 0.52],
    [0.70, 0.66, 0.58],
];
const TILE_ROOFS: [[f32; 3]; 4] = [
    [0.58, 0.30, 0.22],
    [0.45, 0.28, 0.22],
    [0.35, 0.36, 0.40],
    [0.62, 0.45, 0.30],
];
const METAL_ROOFS: [[f32; 3]; 4] = [
    [0.38, 0.52, 0.70],
    [0.75, 0.76, 0.78],
    [0.55, 0.33, 0.28],
    [0.45, 0.60, 0.55],
];

/// A curved obstacle (river, avenue) as a polyline with a keep-out half width.
pub(super) struct Curve {
    pub(super) points: Vec<(f64, f64)>,
    pub(super) keep_out: f64,
}

impl Curve {
    fn distance(&self, p: (f64, f64)) -> f64 {
        self.points
            .windows(2)
            .map(|w| segment_distance(p, w[0], w[1]).0)
            .fold(f64::INFINITY, f64::min)
    }
}

pub(super) struct Builder {
    pub(super) seed: u64,
    pub(super) size: f64,
    buildings: Vec<Building>,
    trees: Vec<Tree>,
    cars: Vec<CarSlot>,
    patches: Vec<Patch>,
    pub(super) roads: Vec<Road>,
    pub(super) curves: Vec<Curve>,
    next_group: u32,
}

impl Builder {
    pub(super) fn inside_world(&self, r: &Obb, margin: f64) -> bool {
        let (x0, y0, x1, y1) = r.bounds();
        x1 > -margin && y1 > -margin && x0 < self.size + margin && y0 < self.size + margin
    }

    fn clear_of_curves(&self, r: &Obb, margin: f64) -> bool {
        let radius = (r.hu * r.hu + r.hv * r.hv).sqrt();
        self.curves
            .iter()
            .all(|c| c.distance((r.cx, r.cy)) > radius + c.keep_out + margin)
    }

    pub(super) fn patch(&mut self, shape: Shape, kind: PatchKind) {
        if self.inside_world(shape.rect(), 0.0) {
            let id = self.patches.len() as u32;
            self.patches.push(Patch { shape, kind, id });
        }
    }

    pub(super) fn tree(&mut self, rng: &mut Rng, x: f64, y: f64, scale: f64) {
        let r = rng.range(2.0, 4.2) * scale;
        let probe = Obb::new(x, y, r, r, 0.0);
        if !self.inside_world(&probe, 5.0) || !self.clear_of_curves(&probe, 0.5) {
            return;
        }
        let trunk = rng.range(2.0, 5.0) * scale.sqrt();
        let rz = r * rng.range(0.7, 1.0);
        self.trees.push(Tree {
            x,
            y,
            r,
            crown_z: trunk + rz,
            rz,
            evergreen: rng.chance(0.3),
            tint: rng.f64() as f32,
        });
    }

    /// Adds a building group (one or more parts); returns false if it was rejected.
    pub(super) fn building(
        &mut self,
        rng: &mut Rng,
        parts: &[(Obb, f64)],
        style: RoofStyle,
    ) -> bool {
        if parts
            .iter()
            .any(|(r, _)| !self.inside_world(r, 30.0) || !self.clear_of_curves(r, 2.0))
        {
            return false;
        }
        let group = self.next_group;
        self.next_group += 1;
        let roof_rgb = match style {
            RoofStyle::Flat | RoofStyle::Solar => FLAT_ROOFS[rng.below(FLAT_ROOFS.len())],
            RoofStyle::Gable => TILE_ROOFS[rng.below(TILE_ROOFS.len())],
            RoofStyle::Metal => METAL_ROOFS[rng.below(METAL_ROOFS.len())],
        };
        let wall_rgb = WALLS[rng.below(WALLS.len())];
        let floor_h = rng.range(3.0, 3.6);
        for &(footprint, height) in parts {
            self.buildings.push(Building {
                footprint,
                height,
                group,
                roof: style,
                roof_rgb: jitter(rng, roof_rgb, 0.05),
                wall_rgb,
                floor_h,
            });
        }
        true
    }

    pub(super) fn car_slot(&mut self, rect: Obb, occupancy: f32) {
        if self.inside_world(&rect, 0.0) && self.clear_of_curves(&rect, 0.5) {
            let id = self.cars.len() as u32;
            self.cars.push(CarSlot {
                rect,
                id,
                occupancy,
            });
        }
    }

    pub(super) fn polyline(&mut self, pts: &[(f64, f64)], half_w: f64, walk: f64, kind: RoadKind) {
        let mut s = 0.0;
        for w in pts.windows(2) {
            self.roads.push(Road {
                a: w[0],
                b: w[1],
                half_w,
                walk,
                kind,
                s0: s,
            });
            s += ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
        }
    }
}

fn jitter(rng: &mut Rng, c: [f32; 3], amount: f64) -> [f32; 3] {
    let k = 1.0 + rng.range(-amount, amount) as f32;
    c.map(|v| (v * k + rng.range(-amount, amount) as f32 * 0.3).clamp(0.0, 1.0))
}

impl World {
    /// Generates the scene for a configuration (deterministic in `config`).
    pub fn generate(config: WorldConfig) -> World {
        let size = config.size_m;
        let mut b = Builder {
            seed: config.seed,
            size,
            buildings: Vec::new(),
            trees: Vec::new(),
            cars: Vec::new(),
            patches: Vec::new(),
            roads: Vec::new(),
            curves: Vec::new(),
            next_group: 0,
        };
        let mut rng = Rng::keyed(config.seed, &[1]);
        add_curves(&mut b, &mut rng);
        let blocks = add_grid(&mut b, &mut rng);
        for (i, block) in blocks.iter().enumerate() {
            let mut r = Rng::keyed(config.seed, &[2, i as u64]);
            fill_block(&mut b, &mut r, block);
        }
        // Riverside trees.
        let river: Vec<(f64, f64)> = b.curves[0].points.clone();
        let keep = b.curves[0].keep_out;
        let mut r = Rng::keyed(config.seed, &[3]);
        for w in river.windows(2) {
            let (dx, dy) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
            let len = (dx * dx + dy * dy).sqrt().max(1e-9);
            let (nx, ny) = (-dy / len, dx / len);
            for side in [-1.0, 1.0] {
                if r.chance(0.6) {
                    let off = keep + r.range(1.0, 6.0);
                    let (x, y) = (w[0].0 + side * nx * off, w[0].1 + side * ny * off);
                    b.tree(&mut r, x, y, 1.0);
                }
            }
        }

        let mut building_grid = Grid::new(size);
        let mut tree_grid = Grid::new(size);
        let mut car_grid = Grid::new(size);
        let mut patch_grid = Grid::new(size);
        let mut road_grid = Grid::new(size);
        let mut max_height: f64 = 1.0;
        for (i, bl) in b.buildings.iter().enumerate() {
            building_grid.insert(bl.footprint.bounds(), i as u32);
            max_height = max_height.max(bl.height);
        }
        for (i, t) in b.trees.iter().enumerate() {
            tree_grid.insert((t.x - t.r, t.y - t.r, t.x + t.r, t.y + t.r), i as u32);
            max_height = max_height.max(t.crown_z + t.rz);
        }
        for (i, c) in b.cars.iter().enumerate() {
            car_grid.insert(c.rect.bounds(), i as u32);
        }
        for (i, p) in b.patches.iter().enumerate() {
            patch_grid.insert(p.shape.rect().bounds(), i as u32);
        }
        for (i, r) in b.roads.iter().enumerate() {
            let e = r.half_w + r.walk;
            let (x0, x1) = (r.a.0.min(r.b.0) - e, r.a.0.max(r.b.0) + e);
            let (y0, y1) = (r.a.1.min(r.b.1) - e, r.a.1.max(r.b.1) + e);
            road_grid.insert((x0, y0, x1, y1), i as u32);
        }
        World {
            config,
            buildings: b.buildings,
            trees: b.trees,
            cars: b.cars,
            patches: b.patches,
            roads: b.roads,
            max_height,
            building_grid,
            tree_grid,
            car_grid,
            patch_grid,
            road_grid,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic_and_populated() {
        let cfg = WorldConfig {
            seed: 5,
            size_m: 600.0,
        };
        let a = World::generate(cfg);
        let b = World::generate(cfg);
        assert_eq!(a.buildings.len(), b.buildings.len());
        assert_eq!(a.trees.len(), b.trees.len());
        assert!(a.buildings.len() > 20, "{}", a.buildings.len());
        assert!(a.trees.len() > 100);
        assert!(a.roads.len() > 10);
        assert_eq!(a.buildings[7].footprint, b.buildings[7].footprint);
    }
}
