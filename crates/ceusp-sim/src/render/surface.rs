//! The scene's surface model (a DSM): the height of the first surface a vertical ray
//! meets, ground, roof or crown, on a north-up grid over the world.

use super::{Hit, Scene};

/// Heights on a north-up grid: cell (c, r) covers world x `c·s … (c+1)·s`, y `area −
/// (r+1)·s … area − r·s` (row 0 the northernmost) and holds the height at its centre.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceModel {
    /// Metres above the ground plane, row-major.
    pub heights: Vec<f32>,
    /// Cells per row.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Cell side, metres.
    pub spacing_m: f64,
}

impl Scene<'_> {
    /// The surface height at world (x, y): the first thing a ray from above meets.
    pub fn surface_height(&self, x: f64, y: f64) -> f64 {
        match self.cast([x, y, self.world.max_height + 10.0], [0.0, 0.0, -1.0]) {
            Hit::Top(p) | Hit::Facade { p, .. } => p[2],
        }
    }

    /// The surface model of the square world `0 … area_m` at `spacing_m` (as many whole
    /// cells as fit).
    pub fn surface_model(&self, area_m: f64, spacing_m: f64) -> SurfaceModel {
        let n = (area_m / spacing_m).floor().max(0.0) as usize;
        let mut heights = Vec::with_capacity(n * n);
        for r in 0..n {
            let y = area_m - (r as f64 + 0.5) * spacing_m;
            for c in 0..n {
                let x = (c as f64 + 0.5) * spacing_m;
                heights.push(self.surface_height(x, y) as f32);
            }
        }
        SurfaceModel {
            heights,
            cols: n,
            rows: n,
            spacing_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::appearance::Vintage;
    use crate::render::TileCache;
    use crate::world::{World, WorldConfig};

    #[test]
    fn the_model_holds_roofs_above_ground_and_nothing_above_the_tallest() {
        let world = World::generate(WorldConfig {
            seed: 3,
            size_m: 300.0,
        });
        let cache = TileCache::new(&world, crate::render::OrthoSpec::default());
        let scene = cache.scene(Vintage::Drone);
        let m = scene.surface_model(300.0, 2.0);
        assert_eq!((m.cols, m.rows, m.heights.len()), (150, 150, 150 * 150));
        let top = m.heights.iter().copied().fold(f32::MIN, f32::max);
        let ground = m.heights.iter().filter(|&&h| h.abs() < 1e-3).count();
        assert!(
            top > 3.0 && top as f64 <= world.max_height + 1e-6,
            "top {top}"
        );
        assert!(ground > m.heights.len() / 10, "{ground} ground cells");
        // Row 0 is the north edge: the cell at (c, r) is the height at its centre.
        let (c, r) = (40, 7);
        let h = scene.surface_height(2.0 * c as f64 + 1.0, 300.0 - 2.0 * r as f64 - 1.0);
        assert_eq!(m.heights[r * 150 + c], h as f32);
    }
}
