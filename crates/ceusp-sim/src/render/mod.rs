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
//!
//! Split by concept: the orthophoto parameters and [`Scene`] (here), shading, ray casting,
//! the tile cache ([`TileCache`]) and its [`Mosaic`], satellite crops and drone views.

mod drone;
mod mosaic;
mod raycast;
mod satellite;
mod shading;
mod surface;
mod tiles;

use super::appearance::Epoch;
use super::world::World;

pub use drone::{drone_rect, drone_view, drone_view_with, view_rect, FarField};
pub use mosaic::Mosaic;
pub use raycast::Hit;
pub use satellite::{satellite_rect, satellite_view};
pub use surface::SurfaceModel;
pub use tiles::{render_tile, Tile, TileCache, TileKey};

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

/// What a drone frame's rays meet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Relief {
    /// Roofs, crowns and façades where they stand.
    #[default]
    Scene,
    /// The orthophoto draped on flat ground: no relief displacement, no façades. An
    /// ablation: what a flat-ground rectification of oblique frames could recover at best.
    Flat,
}

/// A world-space rectangle `(min_x, min_y, max_x, max_y)`, metres.
pub type Rect = (f64, f64, f64, f64);
