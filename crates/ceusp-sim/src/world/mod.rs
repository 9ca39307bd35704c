//! The procedural city as a vector scene: roads, blocks and their contents, indexed by a
//! uniform spatial grid.
//!
//! Nothing is rasterised here. A view samples the scene per output pixel (see
//! [`super::render`]), so any area at any resolution can be rendered with bounded
//! memory: the scene itself is a few MB for a few square kilometres.
//!
//! Split by concept: the object types and [`World`] (here), the spatial index ([`Grid`]),
//! the ground-cover query ([`World::ground_at`]), the builder behind [`World::generate`],
//! the street network that cuts the world into blocks, and what each land use puts in a
//! block.

mod blocks;
mod builder;
mod grid;
mod ground;
mod streets;

use super::geom::Obb;

pub use grid::{Grid, CELL_M};
pub use ground::Ground;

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

impl World {
    /// Adds a building to a generated scene (landmarks for tests and demos) and indexes it.
    pub fn insert_building(&mut self, b: Building) {
        let i = self.buildings.len() as u32;
        self.building_grid.insert(b.footprint.bounds(), i);
        self.max_height = self.max_height.max(b.height);
        self.buildings.push(b);
    }
}
