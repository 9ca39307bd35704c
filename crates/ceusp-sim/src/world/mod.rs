//! The procedural city as a vector scene: roads, blocks and their contents, indexed by a
//! uniform spatial grid.
//!
//! Nothing is rasterised here. A view samples the scene per output pixel (see
//! [`super::render`]), so any area at any resolution can be rendered with bounded
//! memory: the scene itself is a few MB for a few square kilometres.

use super::geom::{segment_distance, Obb};
use super::noise;
use super::rng::Rng;

/// Side of a spatial-index cell, metres.
pub const CELL_M: f64 = 16.0;

/// How a roof is drawn (the geometry is always a flat-topped prism).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RoofStyle {
    /// Flat concrete/bitumen with a parapet and rooftop equipment.
    Flat,
    /// Pitched tiles, drawn as two shaded halves and a ridge.
    Gable,
    /// Corrugated metal sheets (warehouses).
    Metal,
    /// A flat roof covered by rows of solar panels.
    Solar,
}

/// A building part: a vertical prism. Parts of one building share a `group`.
#[derive(Clone, Debug)]
pub struct Building {
    /// Footprint.
    pub footprint: Obb,
    /// Roof height above ground, metres.
    pub height: f64,
    /// Building id shared by its parts (appearance changes apply per group).
    pub group: u32,
    /// Roof drawing style.
    pub roof: RoofStyle,
    /// Roof albedo.
    pub roof_rgb: [f32; 3],
    /// Wall albedo.
    pub wall_rgb: [f32; 3],
    /// Storey height, metres (window rows on facades).
    pub floor_h: f64,
}

/// A tree: an ellipsoidal crown on a trunk.
#[derive(Clone, Debug)]
pub struct Tree {
    /// Trunk position, metres east.
    pub x: f64,
    /// Trunk position, metres north.
    pub y: f64,
    /// Crown horizontal radius, metres.
    pub r: f64,
    /// Crown centre height, metres.
    pub crown_z: f64,
    /// Crown vertical semi-axis, metres.
    pub rz: f64,
    /// Evergreens keep their colour through the seasons.
    pub evergreen: bool,
    /// Per-tree colour variation in `[0, 1)`.
    pub tint: f32,
}

/// A parking place; whether a car stands there depends on the epoch.
#[derive(Clone, Debug)]
pub struct CarSlot {
    /// Vehicle footprint when occupied.
    pub rect: Obb,
    /// Slot id (keys the per-epoch occupancy and colour).
    pub id: u32,
    /// Probability the slot is occupied in any epoch.
    pub occupancy: f32,
}

/// Road class: width, markings, surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RoadKind {
    /// Arterial with lane markings and a double centre line.
    Major,
    /// Local street with a dashed centre line.
    Minor,
    /// Curved avenue.
    Curve,
    /// Footpath (light paving, no markings).
    Path,
    /// River reach (not a road: water).
    River,
}

/// A straight road (or river) piece.
#[derive(Clone, Debug)]
pub struct Road {
    /// Start point.
    pub a: (f64, f64),
    /// End point.
    pub b: (f64, f64),
    /// Half the carriageway width, metres.
    pub half_w: f64,
    /// Sidewalk width on each side, metres.
    pub walk: f64,
    /// Class.
    pub kind: RoadKind,
    /// Arc length at `a` along the whole polyline (keeps dashes continuous).
    pub s0: f64,
}

/// Ground cover of an area inside a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PatchKind {
    /// Grass.
    Lawn,
    /// Paved plaza.
    Plaza,
    /// Asphalt parking lot with stall lines.
    Parking,
    /// Football pitch with mowing stripes and lines.
    Pitch,
    /// Running track (red, with lanes).
    Track,
    /// Tennis/basketball court.
    Court,
    /// Pond.
    Pond,
    /// Bare soil (construction site, fields).
    Soil,
    /// Concrete yard.
    Yard,
}

/// The outline of a patch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Rectangle.
    Rect(Obb),
    /// Ellipse inscribed in the rectangle.
    Ellipse(Obb),
    /// Stadium (rectangle with semicircular ends along `u`) inscribed in the rectangle.
    Stadium(Obb),
}

impl Shape {
    /// The bounding rectangle.
    pub fn rect(&self) -> &Obb {
        match self {
            Shape::Rect(r) | Shape::Ellipse(r) | Shape::Stadium(r) => r,
        }
    }

    /// Whether the point is inside; also returns the local `(u, v)`.
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let r = self.rect();
        let (u, v) = r.local(x, y);
        if u.abs() > r.hu || v.abs() > r.hv {
            return None;
        }
        let inside = match self {
            Shape::Rect(_) => true,
            Shape::Ellipse(_) => (u / r.hu).powi(2) + (v / r.hv).powi(2) <= 1.0,
            Shape::Stadium(_) => {
                let cu = (r.hu - r.hv).max(0.0);
                let du = (u.abs() - cu).max(0.0);
                du * du + v * v <= r.hv * r.hv
            }
        };
        inside.then_some((u, v))
    }
}

/// A ground-cover area; later patches lie on top of earlier ones.
#[derive(Clone, Debug)]
pub struct Patch {
    /// Outline.
    pub shape: Shape,
    /// Cover.
    pub kind: PatchKind,
    /// Patch id (texture seed).
    pub id: u32,
}

/// What covers the ground at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ground {
    /// River water; distance to the bank, metres.
    River(f64),
    /// Carriageway: road index, distance from the centre line, arc length.
    Road {
        /// Index into [`World::roads`].
        road: u32,
        /// Signed distance from the centre line, metres.
        across: f64,
        /// Arc length along the road, metres.
        along: f64,
        /// Inside another road's carriageway too (no markings).
        junction: bool,
    },
    /// Sidewalk next to a road.
    Sidewalk,
    /// A patch, with the point in its local frame.
    Patch {
        /// Index into [`World::patches`].
        patch: u32,
        /// Local `u`.
        u: f64,
        /// Local `v`.
        v: f64,
    },
    /// Nothing specific: grass verge.
    Verge,
}

/// A uniform grid of object lists.
#[derive(Clone, Debug)]
pub struct Grid {
    nx: usize,
    ny: usize,
    lists: Vec<Vec<u32>>,
}

impl Grid {
    fn new(size_m: f64) -> Self {
        let n = (size_m / CELL_M).ceil() as usize + 1;
        Grid {
            nx: n,
            ny: n,
            lists: vec![Vec::new(); n * n],
        }
    }

    fn insert(&mut self, (x0, y0, x1, y1): (f64, f64, f64, f64), id: u32) {
        let clamp = |v: f64, n: usize| ((v / CELL_M).floor().max(0.0) as usize).min(n - 1);
        for cy in clamp(y0, self.ny)..=clamp(y1, self.ny) {
            for cx in clamp(x0, self.nx)..=clamp(x1, self.nx) {
                self.lists[cy * self.nx + cx].push(id);
            }
        }
    }

    /// The objects whose bounds touch the cell containing `(x, y)`.
    #[inline]
    pub fn at(&self, x: f64, y: f64) -> &[u32] {
        if !(x >= 0.0 && y >= 0.0) {
            return &[];
        }
        let (cx, cy) = ((x / CELL_M) as usize, (y / CELL_M) as usize);
        if cx >= self.nx || cy >= self.ny {
            return &[];
        }
        &self.lists[cy * self.nx + cx]
    }

    /// The objects of cell `(cx, cy)` (empty outside the grid).
    #[inline]
    pub fn cell(&self, cx: i64, cy: i64) -> &[u32] {
        if cx < 0 || cy < 0 || cx as usize >= self.nx || cy as usize >= self.ny {
            return &[];
        }
        &self.lists[cy as usize * self.nx + cx as usize]
    }
}

/// Parameters of a world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldConfig {
    /// Master seed.
    pub seed: u64,
    /// Side of the square world, metres.
    pub size_m: f64,
}

/// The generated scene.
#[derive(Debug)]
pub struct World {
    /// The parameters it was generated from.
    pub config: WorldConfig,
    /// Building parts.
    pub buildings: Vec<Building>,
    /// Trees.
    pub trees: Vec<Tree>,
    /// Parking places.
    pub cars: Vec<CarSlot>,
    /// Ground-cover patches (later on top).
    pub patches: Vec<Patch>,
    /// Roads and river reaches.
    pub roads: Vec<Road>,
    /// Tallest object, metres (bounds ray marching).
    pub max_height: f64,
    /// Index of buildings.
    pub building_grid: Grid,
    /// Index of trees.
    pub tree_grid: Grid,
    /// Index of car slots.
    pub car_grid: Grid,
    /// Index of patches.
    pub patch_grid: Grid,
    /// Index of roads (with sidewalks).
    pub road_grid: Grid,
}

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

/// Land use of a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum LandUse {
    Residential,
    Villas,
    Office,
    Campus,
    Industrial,
    Park,
    Parking,
    Sports,
    Lake,
}

/// A curved obstacle (river, avenue) as a polyline with a keep-out half width.
struct Curve {
    points: Vec<(f64, f64)>,
    keep_out: f64,
}

impl Curve {
    fn distance(&self, p: (f64, f64)) -> f64 {
        self.points
            .windows(2)
            .map(|w| segment_distance(p, w[0], w[1]).0)
            .fold(f64::INFINITY, f64::min)
    }
}

struct Builder {
    seed: u64,
    size: f64,
    buildings: Vec<Building>,
    trees: Vec<Tree>,
    cars: Vec<CarSlot>,
    patches: Vec<Patch>,
    roads: Vec<Road>,
    curves: Vec<Curve>,
    next_group: u32,
}

impl Builder {
    fn inside_world(&self, r: &Obb, margin: f64) -> bool {
        let (x0, y0, x1, y1) = r.bounds();
        x1 > -margin && y1 > -margin && x0 < self.size + margin && y0 < self.size + margin
    }

    fn clear_of_curves(&self, r: &Obb, margin: f64) -> bool {
        let radius = (r.hu * r.hu + r.hv * r.hv).sqrt();
        self.curves
            .iter()
            .all(|c| c.distance((r.cx, r.cy)) > radius + c.keep_out + margin)
    }

    fn patch(&mut self, shape: Shape, kind: PatchKind) {
        if self.inside_world(shape.rect(), 0.0) {
            let id = self.patches.len() as u32;
            self.patches.push(Patch { shape, kind, id });
        }
    }

    fn tree(&mut self, rng: &mut Rng, x: f64, y: f64, scale: f64) {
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
    fn building(&mut self, rng: &mut Rng, parts: &[(Obb, f64)], style: RoofStyle) -> bool {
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

    fn car_slot(&mut self, rect: Obb, occupancy: f32) {
        if self.inside_world(&rect, 0.0) && self.clear_of_curves(&rect, 0.5) {
            let id = self.cars.len() as u32;
            self.cars.push(CarSlot {
                rect,
                id,
                occupancy,
            });
        }
    }

    fn polyline(&mut self, pts: &[(f64, f64)], half_w: f64, walk: f64, kind: RoadKind) {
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

    /// Adds a building to a generated scene (landmarks for tests and demos) and indexes it.
    pub fn insert_building(&mut self, b: Building) {
        let i = self.buildings.len() as u32;
        self.building_grid.insert(b.footprint.bounds(), i);
        self.max_height = self.max_height.max(b.height);
        self.buildings.push(b);
    }

    /// The ground cover at a point (ignores buildings, trees and cars on top).
    pub fn ground_at(&self, x: f64, y: f64) -> Ground {
        let mut best: Option<(f64, u32, f64, f64)> = None; // (normalised distance, road, across, along)
        let mut on_walk = false;
        let mut carriageways = 0;
        let mut river: Option<f64> = None;
        for &ri in self.road_grid.at(x, y) {
            let r = &self.roads[ri as usize];
            let (d, t) = segment_distance((x, y), r.a, r.b);
            if r.kind == RoadKind::River {
                if d <= r.half_w {
                    let bank = r.half_w - d;
                    river = Some(river.map_or(bank, |b: f64| b.max(bank)));
                }
                continue;
            }
            if d <= r.half_w {
                carriageways += 1;
                let n = d / r.half_w;
                if best.is_none_or(|(bn, ..)| n < bn) {
                    let across = if super::geom::side((x, y), r.a, r.b) >= 0.0 {
                        d
                    } else {
                        -d
                    };
                    best = Some((n, ri, across, r.s0 + t));
                }
            } else if d <= r.half_w + r.walk {
                on_walk = true;
            }
        }
        if let Some((_, road, across, along)) = best {
            if river.is_some() && self.roads[road as usize].kind == RoadKind::Path {
                return Ground::River(river.unwrap_or(0.0));
            }
            return Ground::Road {
                road,
                across,
                along,
                junction: carriageways > 1,
            };
        }
        if let Some(bank) = river {
            return Ground::River(bank);
        }
        if on_walk {
            return Ground::Sidewalk;
        }
        let mut top: Option<(u32, f64, f64)> = None;
        for &pi in self.patch_grid.at(x, y) {
            let p = &self.patches[pi as usize];
            if let Some((u, v)) = p.shape.contains(x, y) {
                if top.is_none_or(|(t, ..)| pi > t) {
                    top = Some((pi, u, v));
                }
            }
        }
        match top {
            Some((patch, u, v)) => Ground::Patch { patch, u, v },
            None => Ground::Verge,
        }
    }
}

/// The river and the curved avenues: generated first, everything else keeps clear of them.
fn add_curves(b: &mut Builder, rng: &mut Rng) {
    let s = b.size;
    // River: a meander roughly east–west through the middle third.
    let y0 = s * rng.range(0.35, 0.65);
    let (amp, wl, ph) = (
        s * rng.range(0.05, 0.12),
        s * rng.range(0.6, 1.1),
        rng.range(0.0, 6.3),
    );
    let half_w = rng.range(14.0, 22.0);
    let pts: Vec<(f64, f64)> = (0..=((s + 200.0) / 8.0) as usize)
        .map(|i| {
            let x = -100.0 + i as f64 * 8.0;
            (x, y0 + amp * (core::f64::consts::TAU * x / wl + ph).sin())
        })
        .collect();
    b.polyline(&pts, half_w, 0.0, RoadKind::River);
    b.curves.push(Curve {
        points: pts,
        keep_out: half_w + 4.0,
    });
    // A curved avenue roughly north–south.
    let x0 = s * rng.range(0.25, 0.75);
    let (amp, wl, ph) = (
        s * rng.range(0.06, 0.14),
        s * rng.range(0.8, 1.4),
        rng.range(0.0, 6.3),
    );
    let pts: Vec<(f64, f64)> = (0..=((s + 200.0) / 6.0) as usize)
        .map(|i| {
            let y = -100.0 + i as f64 * 6.0;
            (x0 + amp * (core::f64::consts::TAU * y / wl + ph).sin(), y)
        })
        .collect();
    b.polyline(&pts, 7.5, 3.0, RoadKind::Curve);
    b.curves.push(Curve {
        points: pts,
        keep_out: 10.5,
    });
    // A ring-road arc.
    let (cx, cy) = (s * rng.range(0.2, 0.8), s * rng.range(0.2, 0.8));
    let rad = s * rng.range(0.25, 0.4);
    let a0 = rng.range(0.0, 6.3);
    let pts: Vec<(f64, f64)> = (0..=60)
        .map(|i| {
            let a = a0 + i as f64 * 0.04;
            (cx + rad * a.cos(), cy + rad * a.sin())
        })
        .collect();
    b.polyline(&pts, 6.0, 2.5, RoadKind::Curve);
    b.curves.push(Curve {
        points: pts,
        keep_out: 8.5,
    });
}

/// A block: its rectangle (inside the sidewalks) and land use.
struct Block {
    rect: Obb,
    land: LandUse,
}

/// The rotated street grid with irregular spacing and a few missing segments.
fn add_grid(b: &mut Builder, rng: &mut Rng) -> Vec<Block> {
    let s = b.size;
    let angle = rng.range(-0.35, 0.35);
    let centre = Obb::new(s / 2.0, s / 2.0, 1.0, 1.0, angle);
    let extent = s * 0.75;
    let lines = |rng: &mut Rng| {
        let mut v = Vec::new();
        let mut x = -extent;
        let mut k = rng.below(3);
        while x < extent {
            let major = k.is_multiple_of(4);
            let half_w = if major {
                rng.range(9.0, 12.0)
            } else {
                rng.range(4.0, 5.5)
            };
            v.push((x, half_w, major));
            x += rng.range(80.0, 150.0);
            k += 1;
        }
        v
    };
    let us = lines(rng);
    let vs = lines(rng);
    let walk = 3.0;
    for (i, &(u, hw, major)) in us.iter().enumerate() {
        for j in 0..vs.len() - 1 {
            if !major && rng.chance(0.15) {
                continue;
            }
            let a = centre.world(u, vs[j].0);
            let bb = centre.world(u, vs[j + 1].0);
            let kind = if major {
                RoadKind::Major
            } else {
                RoadKind::Minor
            };
            let _ = i;
            b.polyline(&[a, bb], hw, walk, kind);
        }
    }
    for &(v, hw, major) in vs.iter() {
        for i in 0..us.len() - 1 {
            if !major && rng.chance(0.15) {
                continue;
            }
            let a = centre.world(us[i].0, v);
            let bb = centre.world(us[i + 1].0, v);
            let kind = if major {
                RoadKind::Major
            } else {
                RoadKind::Minor
            };
            b.polyline(&[a, bb], hw, walk, kind);
        }
    }
    // Keep only roads near the world.
    let size = b.size;
    b.roads.retain(|r| {
        let near = |p: (f64, f64)| {
            p.0 > -300.0 && p.1 > -300.0 && p.0 < size + 300.0 && p.1 < size + 300.0
        };
        near(r.a) || near(r.b)
    });
    let mut blocks = Vec::new();
    for i in 0..us.len() - 1 {
        for j in 0..vs.len() - 1 {
            let u0 = us[i].0 + us[i].1 + walk;
            let u1 = us[i + 1].0 - us[i + 1].1 - walk;
            let v0 = vs[j].0 + vs[j].1 + walk;
            let v1 = vs[j + 1].0 - vs[j + 1].1 - walk;
            let rect = centre.child(
                (u0 + u1) / 2.0,
                (v0 + v1) / 2.0,
                (u1 - u0) / 2.0,
                (v1 - v0) / 2.0,
                0.0,
            );
            if !b.inside_world(&rect, 0.0) {
                continue;
            }
            let (cx, cy) = (rect.cx, rect.cy);
            let district = noise::fbm(b.seed ^ 0xd157, cx, cy, 700.0, 2) as f64;
            let downtown = ((cx - s / 2.0).powi(2) + (cy - s / 2.0).powi(2)).sqrt() < s * 0.22;
            let w = if downtown || district > 0.62 {
                [2.0, 0.3, 4.0, 1.0, 0.2, 0.8, 1.0, 0.4, 0.2]
            } else if district < 0.38 {
                [1.5, 2.0, 0.4, 1.5, 1.5, 1.2, 0.6, 0.8, 0.4]
            } else {
                [3.0, 1.0, 1.0, 2.5, 0.5, 1.2, 0.8, 1.0, 0.3]
            };
            let land = [
                LandUse::Residential,
                LandUse::Villas,
                LandUse::Office,
                LandUse::Campus,
                LandUse::Industrial,
                LandUse::Park,
                LandUse::Parking,
                LandUse::Sports,
                LandUse::Lake,
            ][rng.weighted(&w)];
            blocks.push(Block { rect, land });
        }
    }
    blocks
}

/// Street trees along the inner edge of a block.
fn edge_trees(b: &mut Builder, rng: &mut Rng, r: &Obb) {
    let spacing = rng.range(7.0, 10.0);
    let inset = 1.8;
    let mut edges = Vec::new();
    for sgn in [-1.0, 1.0] {
        edges.push((true, sgn));
        edges.push((false, sgn));
    }
    for (along_u, sgn) in edges {
        if rng.chance(0.35) {
            continue;
        }
        let len = if along_u { r.hu } else { r.hv };
        let n = (2.0 * len / spacing) as i64;
        for k in 0..=n {
            if rng.chance(0.12) {
                continue;
            }
            let t = -len + k as f64 * spacing;
            let (u, v) = if along_u {
                (t, sgn * (r.hv - inset))
            } else {
                (sgn * (r.hu - inset), t)
            };
            let (x, y) = r.world(u, v);
            b.tree(rng, x, y, 0.9);
        }
    }
}

fn scatter_trees(b: &mut Builder, rng: &mut Rng, r: &Obb, count: usize, avoid: &[Obb]) {
    for _ in 0..count {
        let (u, v) = (rng.range(-r.hu, r.hu), rng.range(-r.hv, r.hv));
        let (x, y) = r.world(u, v);
        let probe = Obb::new(x, y, 3.0, 3.0, 0.0);
        if avoid.iter().any(|a| a.overlaps(&probe, 1.0)) {
            continue;
        }
        let scale = rng.range(0.8, 1.3);
        b.tree(rng, x, y, scale);
    }
}

fn parking_lot(b: &mut Builder, rng: &mut Rng, lot: &Obb) {
    b.patch(Shape::Rect(*lot), PatchKind::Parking);
    let occupancy = rng.range(0.35, 0.9) as f32;
    // Rows of stalls along u: stall 2.5 m wide, 5 m deep, aisles 6.5 m.
    let (sw, sd, aisle) = (2.5, 5.0, 6.5);
    let mut v = -lot.hv + 1.0;
    let mut facing = 1.0;
    while v + sd <= lot.hv - 1.0 {
        let n = ((2.0 * lot.hu - 2.0) / sw) as i64;
        for k in 0..n {
            let u = -lot.hu + 1.0 + (k as f64 + 0.5) * sw;
            // The car's long axis (its local u) runs along the stall depth (the lot's v).
            let rect = lot.child(
                u,
                v + sd / 2.0,
                2.25 + rng.range(-0.15, 0.2),
                0.9 + rng.range(-0.05, 0.1),
                core::f64::consts::FRAC_PI_2 * facing + rng.range(-0.04, 0.04),
            );
            b.car_slot(rect, occupancy);
        }
        v += sd;
        facing = -facing;
        if facing > 0.0 {
            v += aisle;
        }
    }
}

fn fill_block(b: &mut Builder, rng: &mut Rng, block: &Block) {
    let r = block.rect;
    if r.hu < 12.0 || r.hv < 12.0 {
        b.patch(Shape::Rect(r), PatchKind::Lawn);
        scatter_trees(b, rng, &r, 4, &[]);
        return;
    }
    let base = match block.land {
        LandUse::Industrial => PatchKind::Yard,
        _ => PatchKind::Lawn,
    };
    b.patch(Shape::Rect(r), base);
    let inner = Obb {
        hu: r.hu - 4.0,
        hv: r.hv - 4.0,
        ..r
    };
    match block.land {
        LandUse::Residential => fill_residential(b, rng, r, inner),
        LandUse::Villas => fill_villas(b, rng, r, inner),
        LandUse::Office => fill_office(b, rng, r, inner),
        LandUse::Campus => fill_campus(b, rng, r, inner),
        LandUse::Industrial => fill_industrial(b, rng, r, inner),
        LandUse::Park => fill_park(b, rng, r, inner),
        LandUse::Parking => fill_parking(b, rng, r, inner),
        LandUse::Sports => fill_sports(b, rng, r, inner),
        LandUse::Lake => fill_lake(b, rng, r, inner),
    }
}

/// Slab blocks in rows with a row of parked cars in front of each.
fn fill_residential(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let depth = rng.range(11.0, 15.0);
    let gap = rng.range(16.0, 26.0);
    let h0 = rng.range(15.0, 33.0);
    let mut v = -inner.hv + depth / 2.0;
    while v + depth / 2.0 <= inner.hv {
        let mut u = -inner.hu;
        while u < inner.hu - 20.0 {
            let len = rng.range(28.0, 60.0).min(inner.hu - u);
            if len < 18.0 {
                break;
            }
            let rect = inner.child(u + len / 2.0, v, len / 2.0, depth / 2.0, 0.0);
            let h = (h0 + rng.range(-3.0, 3.0)).max(9.0);
            let style = if rng.chance(0.2) {
                RoofStyle::Solar
            } else {
                RoofStyle::Flat
            };
            if b.building(rng, &[(rect, h)], style) {
                placed.push(rect);
            }
            u += len + rng.range(8.0, 15.0);
        }
        // A row of parked cars in front (south) of the slabs.
        let cv = v - depth / 2.0 - 4.0;
        if cv > -inner.hv && rng.chance(0.7) {
            let lot = inner.child(0.0, cv - 2.5, inner.hu - 2.0, 2.6, 0.0);
            b.patch(Shape::Rect(lot), PatchKind::Parking);
            let occ = rng.range(0.3, 0.8) as f32;
            let n = ((2.0 * lot.hu) / 2.6) as i64;
            for k in 0..n {
                let u = -lot.hu + (k as f64 + 0.5) * 2.6;
                let c = lot.child(u, 0.0, 2.25, 0.9, core::f64::consts::FRAC_PI_2);
                b.car_slot(c, occ);
            }
        }
        v += depth + gap;
    }
    scatter_trees(
        b,
        rng,
        &inner,
        (inner.hu * inner.hv / 120.0) as usize,
        &placed,
    );
    edge_trees(b, rng, &r);
}

/// Houses (gable or flat roofs) on plots, with a parked car each.
fn fill_villas(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let (w, d) = (rng.range(9.0, 13.0), rng.range(10.0, 14.0));
    let (pu, pv) = (w + rng.range(6.0, 10.0), d + rng.range(7.0, 11.0));
    let nu = ((2.0 * inner.hu) / pu) as i64;
    let nv = ((2.0 * inner.hv) / pv) as i64;
    for i in 0..nu {
        for j in 0..nv {
            if rng.chance(0.08) {
                continue;
            }
            let u = -inner.hu + (i as f64 + 0.5) * pu;
            let v = -inner.hv + (j as f64 + 0.5) * pv;
            let rect = inner.child(
                u,
                v,
                w / 2.0 * rng.range(0.85, 1.1),
                d / 2.0 * rng.range(0.85, 1.1),
                rng.range(-0.03, 0.03),
            );
            let h = rng.range(6.5, 10.5);
            let style = if rng.chance(0.75) {
                RoofStyle::Gable
            } else {
                RoofStyle::Flat
            };
            if b.building(rng, &[(rect, h)], style) {
                placed.push(rect);
            }
            if rng.chance(0.5) {
                let (x, y) = inner.world(u + w / 2.0 + 2.5, v + rng.range(-d / 2.0, d / 2.0));
                b.tree(rng, x, y, 0.8);
            }
            if rng.chance(0.4) {
                let c = inner.child(
                    u - w / 2.0 - 1.6,
                    v + d / 2.0 - 2.5,
                    2.2,
                    0.9,
                    core::f64::consts::FRAC_PI_2,
                );
                b.car_slot(c, 0.6);
            }
        }
    }
    edge_trees(b, rng, &r);
}

/// Office buildings (podium and tower, L-shape or courtyard ring; smaller towers where
/// those do not fit), a plaza and a parking strip.
fn fill_office(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let style = if rng.chance(0.15) {
        RoofStyle::Solar
    } else {
        RoofStyle::Flat
    };
    match rng.below(3) {
        0 => {
            // Podium and tower.
            let pu = inner.hu * rng.range(0.5, 0.8);
            let pv = inner.hv * rng.range(0.4, 0.7);
            let podium = inner.child(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), pu, pv, 0.0);
            let tower = podium.child(
                rng.range(-pu * 0.3, pu * 0.3),
                0.0,
                pu.min(pv) * rng.range(0.45, 0.7),
                pv * rng.range(0.5, 0.75),
                rng.range(-0.2, 0.2) * f64::from(u8::from(rng.chance(0.3))),
            );
            let hp = rng.range(10.0, 18.0);
            let ht = rng.range(40.0, 75.0);
            if b.building(rng, &[(podium, hp), (tower, ht)], style) {
                placed.push(podium);
            }
        }
        1 => {
            // L-shape.
            let (a, t) = (inner.hu * rng.range(0.6, 0.9), rng.range(9.0, 14.0));
            let (c, t2) = (inner.hv * rng.range(0.6, 0.9), rng.range(9.0, 14.0));
            let h = rng.range(18.0, 45.0);
            let p1 = inner.child(0.0, -c + t, a, t, 0.0);
            let p2 = inner.child(-a + t2, 0.0, t2, c, 0.0);
            if b.building(rng, &[(p1, h), (p2, h)], style) {
                placed.push(p1);
                placed.push(p2);
            }
        }
        _ => {
            // Courtyard ring.
            let (a, c, t) = (
                inner.hu * rng.range(0.6, 0.85),
                inner.hv * rng.range(0.6, 0.85),
                rng.range(9.0, 13.0),
            );
            let h = rng.range(15.0, 30.0);
            let parts = [
                (inner.child(0.0, c - t, a, t, 0.0), h),
                (inner.child(0.0, -c + t, a, t, 0.0), h),
                (inner.child(a - t, 0.0, t, c - 2.0 * t, 0.0), h),
                (inner.child(-a + t, 0.0, t, c - 2.0 * t, 0.0), h),
            ];
            if b.building(rng, &parts, style) {
                placed.extend(parts.iter().map(|p| p.0));
                let court = inner.child(0.0, 0.0, a - 2.0 * t, c - 2.0 * t, 0.0);
                b.patch(Shape::Rect(court), PatchKind::Lawn);
                scatter_trees(b, rng, &court, 4, &[]);
            }
        }
    }
    // Near a river or avenue the big layouts may not fit: try smaller towers.
    for _ in 0..6 {
        if !placed.is_empty() {
            break;
        }
        let (hu, hv) = (rng.range(10.0, 22.0), rng.range(10.0, 18.0));
        if hu >= inner.hu || hv >= inner.hv {
            break;
        }
        let rect = inner.child(
            rng.range(-inner.hu + hu, inner.hu - hu),
            rng.range(-inner.hv + hv, inner.hv - hv),
            hu,
            hv,
            0.0,
        );
        let h = rng.range(20.0, 50.0);
        if b.building(rng, &[(rect, h)], style) {
            placed.push(rect);
        }
    }
    for p in placed.clone() {
        let plaza = Obb {
            hu: p.hu + 7.0,
            hv: p.hv + 7.0,
            ..p
        };
        b.patch(Shape::Rect(plaza), PatchKind::Plaza);
    }
    scatter_trees(
        b,
        rng,
        &inner,
        (inner.hu * inner.hv / 400.0) as usize,
        &placed
            .iter()
            .map(|p| Obb {
                hu: p.hu + 7.0,
                hv: p.hv + 7.0,
                ..*p
            })
            .collect::<Vec<_>>(),
    );
    // A parking strip along one side.
    let lot = inner.child(0.0, inner.hv - 9.0, inner.hu * 0.8, 8.5, 0.0);
    if !placed.iter().any(|p| p.overlaps(&lot, 0.5)) {
        parking_lot(b, rng, &lot);
    }
    edge_trees(b, rng, &r);
}

/// Campus buildings with wings (L or T) and plazas, among trees.
fn fill_campus(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let n = 2 + rng.below(3);
    for _ in 0..n * 3 {
        if placed.len() >= n {
            break;
        }
        let (hu, hv) = (rng.range(12.0, 35.0), rng.range(8.0, 16.0));
        let rot = if rng.chance(0.5) {
            0.0
        } else {
            core::f64::consts::FRAC_PI_2
        };
        let (eu, ev) = if rot == 0.0 { (hu, hv) } else { (hv, hu) };
        if eu >= inner.hu || ev >= inner.hv {
            continue;
        }
        let u = rng.range(-inner.hu + eu, inner.hu - eu);
        let v = rng.range(-inner.hv + ev, inner.hv - ev);
        let rect = inner.child(u, v, hu, hv, rot);
        if placed.iter().any(|p| p.overlaps(&rect, 10.0)) {
            continue;
        }
        let h = rng.range(12.0, 26.0);
        let mut parts = vec![(rect, h)];
        if rng.chance(0.5) {
            // A wing, making an L or T.
            let wing = rect.child(
                rng.range(-hu * 0.6, hu * 0.6),
                hv + 6.0,
                rng.range(6.0, 9.0),
                6.0,
                0.0,
            );
            parts.push((wing, h));
        }
        let style = if rng.chance(0.25) {
            RoofStyle::Gable
        } else {
            RoofStyle::Flat
        };
        if b.building(rng, &parts, style) {
            placed.extend(parts.iter().map(|p| p.0));
            let plaza = rect.child(0.0, -hv - 6.0, hu * 0.7, 5.0, 0.0);
            b.patch(Shape::Rect(plaza), PatchKind::Plaza);
        }
    }
    scatter_trees(
        b,
        rng,
        &inner,
        (inner.hu * inner.hv / 180.0) as usize,
        &placed,
    );
    edge_trees(b, rng, &r);
}

/// Metal-roofed halls on a yard, with lorries.
fn fill_industrial(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let n = 1 + rng.below(2);
    let share = inner.hu / n as f64;
    for k in 0..n {
        let hu = share * rng.range(0.6, 0.85);
        let hv = inner.hv * rng.range(0.45, 0.75);
        let rect = inner.child(
            -inner.hu + share * (2 * k + 1) as f64,
            rng.range(-5.0, 5.0),
            hu,
            hv,
            0.0,
        );
        let h = rng.range(8.0, 14.0);
        if b.building(rng, &[(rect, h)], RoofStyle::Metal) {
            placed.push(rect);
        }
    }
    // Lorries in the yard.
    for k in 0..rng.below(6) {
        let c = inner.child(
            -inner.hu + 6.0 + k as f64 * 5.0,
            -inner.hv + 7.0,
            5.5,
            1.3,
            core::f64::consts::FRAC_PI_2,
        );
        b.car_slot(c, 0.6);
    }
    edge_trees(b, rng, &r);
}

/// A park: a pond and clumps of trees.
fn fill_park(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    if rng.chance(0.6) {
        let pond = inner.child(
            rng.range(-0.3, 0.3) * inner.hu,
            rng.range(-0.3, 0.3) * inner.hv,
            inner.hu * rng.range(0.25, 0.5),
            inner.hv * rng.range(0.25, 0.5),
            rng.range(0.0, 3.0),
        );
        b.patch(Shape::Ellipse(pond), PatchKind::Pond);
        placed.push(pond);
    }
    for _ in 0..2 {
        let a = rng.range(0.0, 3.1);
        let path = inner.child(0.0, 0.0, inner.hu.max(inner.hv) * 1.2, 1.5, a);
        let (p0, p1) = (path.world(-path.hu, 0.0), path.world(path.hu, 0.0));
        let clip = |p: (f64, f64)| {
            let (u, v) = inner.local(p.0, p.1);
            inner.world(u.clamp(-inner.hu, inner.hu), v.clamp(-inner.hv, inner.hv))
        };
        b.polyline(&[clip(p0), clip(p1)], 1.5, 0.0, RoadKind::Path);
    }
    let clusters = 3 + rng.below(5);
    for _ in 0..clusters {
        let (cu, cv) = (
            rng.range(-inner.hu, inner.hu),
            rng.range(-inner.hv, inner.hv),
        );
        let c = inner.child(cu, cv, rng.range(8.0, 20.0), rng.range(8.0, 20.0), 0.0);
        let count = 6 + rng.below(12);
        scatter_trees(b, rng, &c, count, &placed);
    }
    edge_trees(b, rng, &r);
}

/// A parking lot.
fn fill_parking(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    parking_lot(b, rng, &inner);
    edge_trees(b, rng, &r);
}

/// A running track around a pitch, or a grid of courts.
fn fill_sports(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let mut placed: Vec<Obb> = Vec::new();
    let (lu, lv, rot) = if inner.hu >= inner.hv {
        (inner.hu, inner.hv, 0.0)
    } else {
        (inner.hv, inner.hu, core::f64::consts::FRAC_PI_2)
    };
    if lu >= 60.0 && lv >= 35.0 {
        let hu = lu.min(88.0);
        let hv = lv.min(46.0).min(hu * 0.6);
        let track = inner.child(0.0, 0.0, hu, hv, rot);
        b.patch(Shape::Stadium(track), PatchKind::Track);
        let pitch = track.child(0.0, 0.0, (hu - hv) * 0.95 + hv * 0.2, hv * 0.78, 0.0);
        b.patch(Shape::Rect(pitch), PatchKind::Pitch);
        placed.push(track);
    } else {
        let (cu, cv) = (18.0, 9.0);
        let nu = ((2.0 * inner.hu) / (2.0 * cu + 2.0)) as i64;
        let nv = ((2.0 * inner.hv) / (2.0 * cv + 2.0)) as i64;
        for i in 0..nu {
            for j in 0..nv {
                let u = -inner.hu + (i as f64 + 0.5) * (2.0 * cu + 2.0);
                let v = -inner.hv + (j as f64 + 0.5) * (2.0 * cv + 2.0);
                b.patch(
                    Shape::Rect(inner.child(u, v, cu, cv, 0.0)),
                    PatchKind::Court,
                );
            }
        }
        placed.push(inner);
    }
    edge_trees(b, rng, &r);
}

/// A pond with trees around it.
fn fill_lake(b: &mut Builder, rng: &mut Rng, r: Obb, inner: Obb) {
    let pond = inner.child(
        0.0,
        0.0,
        inner.hu * rng.range(0.7, 0.95),
        inner.hv * rng.range(0.7, 0.95),
        0.0,
    );
    b.patch(Shape::Ellipse(pond), PatchKind::Pond);
    scatter_trees(
        b,
        rng,
        &r,
        25,
        &[Obb {
            hu: pond.hu * 0.8,
            hv: pond.hv * 0.8,
            ..pond
        }],
    );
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
