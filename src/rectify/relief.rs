//! Relief: a surface height model (a DSM cut to a local grid) under a frame's view, and
//! the line-of-sight test that says which surface points the camera saw.
//!
//! Flat-ground rectification puts every roof beside its footprint and shows façades as
//! ground. Over the surface heights, each output pixel samples the frame where the camera
//! saw that surface point ([`GroundView::warp_rgb8_over`]); a point behind a taller one
//! was never seen, and [`HeightGrid::visibility`] marks it so the caller can mask it
//! instead of painting it with the occluder.
//!
//! Coordinates are metres east/north of the view's centre (the image-centre ground point,
//! where a candidate tile is placed), heights metres above the pose's ground plane.

use super::{GroundView, RectifyError};

/// Points are hidden only when the surface rises this far above the line of sight,
/// metres: bilinear heights at a roof edge must not hide the edge itself.
pub const OCCLUSION_TOLERANCE_M: f64 = 0.25;

/// Bound on the line-of-sight samples per point (a grid far finer than the line is long).
const MAX_MARCH_STEPS: f64 = 65_536.0;

/// Nodes per side of the blocks whose maxima let the line-of-sight march skip ahead
/// ([`HeightGrid::with_block_maxima`]).
pub const BLOCK_NODES: usize = 8;

/// Bilinear interpolation of a row-major `cols`×`rows` grid at node coordinates (x, y)
/// (node (c, r) at x = c, y = r): `None` outside the grid, for a grid under 2 × 2 or a
/// short `values`, or where a non-finite node has weight.
pub fn bilinear(values: &[f32], cols: usize, rows: usize, x: f64, y: f64) -> Option<f64> {
    if cols < 2 || rows < 2 {
        return None;
    }
    let (xmax, ymax) = ((cols - 1) as f64, (rows - 1) as f64);
    if !(x >= 0.0 && x <= xmax && y >= 0.0 && y <= ymax) {
        return None;
    }
    // In range, so the casts are exact.
    let c = (x as usize).min(cols - 2);
    let r = (y as usize).min(rows - 2);
    let (fx, fy) = (x - c as f64, y - r as f64);
    let mut h = 0.0;
    for (dc, dr, w) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        if w > 0.0 {
            h += w * *values.get((r + dr) * cols + c + dc)? as f64;
        }
    }
    h.is_finite().then_some(h)
}

/// A north-up grid of surface heights: node (c, r) is at east `west_m + c·spacing_m`,
/// north `north_m − r·spacing_m`, its height `heights[r·cols + c]` (NaN: unknown).
#[derive(Clone, Copy, Debug)]
pub struct HeightGrid<'a> {
    heights: &'a [f32],
    cols: usize,
    rows: usize,
    west_m: f64,
    north_m: f64,
    spacing_m: f64,
    /// The highest known height (the line-of-sight march stops above it).
    top: f64,
    /// Per block of `BLOCK_NODES`², the highest height within reach of a march step that
    /// starts in it ([`HeightGrid::block_maxima`]).
    maxima: Option<&'a [f32]>,
}

impl<'a> HeightGrid<'a> {
    /// A grid over `heights` (`cols`×`rows`, row 0 the northernmost), its north-west node
    /// at (`west_m`, `north_m`). Fails with [`RectifyError::BufferSize`] when the length is
    /// not `cols·rows` or a side is under 2 nodes, [`RectifyError::NonFinite`] on a
    /// non-finite corner or spacing, [`RectifyError::BadFootprint`] on a spacing ≤ 0.
    pub fn new(
        heights: &'a [f32],
        cols: usize,
        rows: usize,
        (west_m, north_m): (f64, f64),
        spacing_m: f64,
    ) -> Result<Self, RectifyError> {
        if cols < 2 || rows < 2 || cols.checked_mul(rows) != Some(heights.len()) {
            return Err(RectifyError::BufferSize);
        }
        if !(west_m.is_finite() && north_m.is_finite() && spacing_m.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        if spacing_m <= 0.0 {
            return Err(RectifyError::BadFootprint);
        }
        let top = heights
            .iter()
            .filter(|h| h.is_finite())
            .fold(f64::NEG_INFINITY, |m, &h| m.max(h as f64));
        Ok(HeightGrid {
            heights,
            cols,
            rows,
            west_m,
            north_m,
            spacing_m,
            top,
            maxima: None,
        })
    }

    /// Blocks across and down ([`block_maxima`](Self::block_maxima)'s layout).
    pub fn blocks(&self) -> (usize, usize) {
        (
            self.cols.div_ceil(BLOCK_NODES),
            self.rows.div_ceil(BLOCK_NODES),
        )
    }

    /// Fills `out` (`blocks().0 × blocks().1`, row-major) with, per block, the highest
    /// known height of its nodes, the next node beyond on each side and the blocks around
    /// it: everything a march step of `BLOCK_NODES` nodes starting in it can reach
    /// (−∞ where nothing is known).
    pub fn block_maxima(&self, out: &mut [f32]) -> Result<(), RectifyError> {
        let (bc, br) = self.blocks();
        if bc.checked_mul(br) != Some(out.len()) {
            return Err(RectifyError::BufferSize);
        }
        let b = BLOCK_NODES;
        // Own nodes plus one beyond, then the 3 × 3 blocks around.
        let own = |x: usize, y: usize| -> f32 {
            let mut m = f32::NEG_INFINITY;
            for r in y * b..((y + 1) * b + 1).min(self.rows) {
                for c in x * b..((x + 1) * b + 1).min(self.cols) {
                    if let Some(&h) = self.heights.get(r * self.cols + c) {
                        if h > m {
                            m = h;
                        }
                    }
                }
            }
            m
        };
        for (k, o) in out.iter_mut().enumerate() {
            *o = own(k % bc, k / bc);
        }
        // 3 × 3 maximum in place, separably: along rows, then along columns; each pass
        // keeps the one overwritten neighbour it still needs.
        for row in out.chunks_exact_mut(bc) {
            let mut left = f32::NEG_INFINITY;
            for c in 0..bc {
                let right = row.get(c + 1).copied().unwrap_or(f32::NEG_INFINITY);
                let cur = row[c];
                row[c] = cur.max(left).max(right);
                left = cur;
            }
        }
        for c in 0..bc {
            let mut up = f32::NEG_INFINITY;
            for r in 0..br {
                let down = out
                    .get((r + 1) * bc + c)
                    .copied()
                    .unwrap_or(f32::NEG_INFINITY);
                let cur = out[r * bc + c];
                out[r * bc + c] = cur.max(up).max(down);
                up = cur;
            }
        }
        Ok(())
    }

    /// The grid with block maxima from [`block_maxima`](Self::block_maxima): the march
    /// then steps over blocks its line clears, with the same answers.
    pub fn with_block_maxima(self, maxima: &'a [f32]) -> Result<Self, RectifyError> {
        let (bc, br) = self.blocks();
        if bc.checked_mul(br) != Some(maxima.len()) {
            return Err(RectifyError::BufferSize);
        }
        Ok(HeightGrid {
            maxima: Some(maxima),
            ..self
        })
    }

    /// The block maximum for a march step starting at (east, north), when the grid has
    /// maxima and the point lies on the grid.
    fn block_max_at(&self, east_m: f64, north_m: f64) -> Option<f64> {
        let m = self.maxima?;
        let x = (east_m - self.west_m) / self.spacing_m;
        let y = (self.north_m - north_m) / self.spacing_m;
        if !(x >= 0.0 && x < self.cols as f64 && y >= 0.0 && y < self.rows as f64) {
            return None;
        }
        let (bx, by) = (x as usize / BLOCK_NODES, y as usize / BLOCK_NODES);
        m.get(by * self.blocks().0 + bx).map(|&h| h as f64)
    }

    /// Node spacing, metres.
    pub fn spacing_m(&self) -> f64 {
        self.spacing_m
    }

    /// Bilinear height at (east, north); `None` outside the grid or where an unknown node
    /// has weight.
    pub fn height_at(&self, east_m: f64, north_m: f64) -> Option<f64> {
        let x = (east_m - self.west_m) / self.spacing_m;
        let y = (self.north_m - north_m) / self.spacing_m;
        bilinear(self.heights, self.cols, self.rows, x, y)
    }

    /// Whether the straight line from the surface point `p` to the camera at `camera`
    /// (east, north, height) clears the surface everywhere in between. Marched a node
    /// spacing at a time from one spacing away from `p` (its own slope is not an occluder)
    /// until the line rises above the highest height; unknown heights do not occlude.
    pub fn sees(&self, camera: [f64; 3], p: [f64; 3]) -> bool {
        let d = [camera[0] - p[0], camera[1] - p[1], camera[2] - p[2]];
        let run = libm::hypot(d[0], d[1]);
        if !(run.is_finite() && d[2].is_finite()) || d[2] <= 0.0 {
            return true;
        }
        // The line is above every surface once its height passes `top`.
        let t_end = if camera[2] > self.top {
            ((self.top - p[2]) / d[2]).clamp(0.0, 1.0)
        } else {
            1.0
        };
        // One node per step (an occluder is wider than that), at most `MAX_MARCH_STEPS`;
        // sample k at t0 + k·step, so skipping a block lands on the same samples.
        let step = (self.spacing_m / run.max(1e-9)).max(t_end / MAX_MARCH_STEPS);
        let t0 = (self.spacing_m / run.max(1e-9)).min(t_end);
        let block = BLOCK_NODES as u64;
        // Block skips assume a step of at most one node.
        let skip = step <= self.spacing_m / run.max(1e-9);
        let mut k: u64 = 0;
        loop {
            let t = t0 + k as f64 * step;
            if t >= t_end {
                return true;
            }
            let (x, y, z) = (p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]);
            // The line only rises: above its block's maximum here, it clears the next
            // `BLOCK_NODES` samples.
            if skip && k.is_multiple_of(block) {
                if let Some(m) = self.block_max_at(x, y) {
                    if m <= z + OCCLUSION_TOLERANCE_M {
                        k += block;
                        continue;
                    }
                }
            }
            if let Some(h) = self.height_at(x, y) {
                if h > z + OCCLUSION_TOLERANCE_M {
                    return false;
                }
            }
            k += 1;
        }
    }

    /// The surface height at each of `view`'s output pixels (row-major, `out_px²`
    /// values; 0, the ground plane, where the grid has none).
    pub fn heights_for(&self, view: &GroundView, out: &mut [f32]) -> Result<(), RectifyError> {
        let n = view.out_px() as usize;
        if n.checked_mul(n) != Some(out.len()) {
            return Err(RectifyError::BufferSize);
        }
        let (ce, cn) = view.centre_offset_m();
        for (k, h) in out.iter_mut().enumerate() {
            let (e, nn) = view.ground_of_output((k % n) as u32, (k / n) as u32)?;
            *h = self.height_at(e - ce, nn - cn).unwrap_or(0.0) as f32;
        }
        Ok(())
    }

    /// Which of `view`'s output pixels the camera saw, their surface at `heights`
    /// ([`heights_for`](Self::heights_for)): `seen[k]` for pixel k, row-major. With
    /// `stride` s > 1 only every s-th pixel of every s-th row is tested, and its s × s
    /// block takes its answer (the line-of-sight march is the costly part; an encoder
    /// that downsamples the view cannot tell). A `stride` of 0 is taken as 1.
    pub fn visibility(
        &self,
        view: &GroundView,
        heights: &[f32],
        stride: u32,
        seen: &mut [bool],
    ) -> Result<(), RectifyError> {
        let n = view.out_px() as usize;
        if n.checked_mul(n) != Some(seen.len()) || heights.len() != seen.len() {
            return Err(RectifyError::BufferSize);
        }
        let s = (stride.max(1) as usize).min(n);
        let (ce, cn) = view.centre_offset_m();
        let camera = [-ce, -cn, view.pose().agl_m];
        for j in (0..n).step_by(s) {
            for i in (0..n).step_by(s) {
                let (e, nn) = view.ground_of_output(i as u32, j as u32)?;
                let h = heights.get(j * n + i).copied().unwrap_or(0.0);
                let v = self.sees(camera, [e - ce, nn - cn, h as f64]);
                for row in seen.chunks_exact_mut(n).skip(j).take(s) {
                    for x in row.iter_mut().skip(i).take(s) {
                        *x = v;
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{cam, pose};
    use super::*;

    /// A 41 × 41 grid at 1 m, centred on the view centre: flat ground with one block
    /// `height` m tall over east −4..4, north 6..10 m.
    fn block(height: f32) -> [f32; 41 * 41] {
        let mut g = [0f32; 41 * 41];
        for r in 0..41 {
            for c in 0..41 {
                let (e, n) = (c as f64 - 20.0, 20.0 - r as f64);
                if (-4.0..=4.0).contains(&e) && (6.0..=10.0).contains(&n) {
                    g[r * 41 + c] = height;
                }
            }
        }
        g
    }

    #[test]
    fn heights_are_bilinear_and_none_outside_or_unknown() {
        let mut h = [0f32; 9];
        h[4] = 4.0;
        h[8] = f32::NAN;
        let g = HeightGrid::new(&h, 3, 3, (-1.0, 1.0), 1.0).unwrap();
        assert_eq!(g.height_at(0.0, 0.0), Some(4.0));
        assert_eq!(g.height_at(-0.5, 0.5), Some(1.0));
        assert_eq!(g.height_at(-1.0, 1.0), Some(0.0));
        assert_eq!(g.height_at(-1.01, 0.0), None);
        assert_eq!(g.height_at(0.5, -0.5), None, "next to the unknown node");
        assert_eq!(g.height_at(f64::NAN, 0.0), None);
    }

    #[test]
    fn bad_grids_are_typed_errors() {
        let h = [0f32; 6];
        assert_eq!(
            HeightGrid::new(&h, 4, 2, (0.0, 0.0), 1.0).unwrap_err(),
            RectifyError::BufferSize
        );
        assert_eq!(
            HeightGrid::new(&h, 6, 1, (0.0, 0.0), 1.0).unwrap_err(),
            RectifyError::BufferSize
        );
        assert_eq!(
            HeightGrid::new(&h, 3, 2, (0.0, f64::NAN), 1.0).unwrap_err(),
            RectifyError::NonFinite
        );
        assert_eq!(
            HeightGrid::new(&h, 3, 2, (0.0, 0.0), 0.0).unwrap_err(),
            RectifyError::BadFootprint
        );
        assert_eq!(
            HeightGrid::new(&h, usize::MAX, 2, (0.0, 0.0), 1.0).unwrap_err(),
            RectifyError::BufferSize
        );
    }

    #[test]
    fn a_block_hides_the_ground_behind_it_and_nothing_else() {
        let h = block(10.0);
        let g = HeightGrid::new(&h, 41, 41, (-20.0, 20.0), 1.0).unwrap();
        // Camera 30 m up, 20 m south of the view centre: the block is between it and the
        // ground north of the block.
        let camera = [0.0, -20.0, 30.0];
        assert!(g.sees(camera, [0.0, 0.0, 0.0]), "in front of the block");
        assert!(g.sees(camera, [0.0, 8.0, 10.0]), "the roof");
        assert!(!g.sees(camera, [0.0, 12.0, 0.0]), "right behind the block");
        // Over the block's north edge the line to (0, n) is 30·(n − 10)/(n + 20) m high:
        // the shadow ends at n = 25.
        assert!(!g.sees(camera, [0.0, 19.0, 0.0]), "still in the shadow");
        assert!(g.sees(camera, [10.0, 12.0, 0.0]), "beside the block");
    }

    #[test]
    fn block_maxima_skip_ahead_with_the_same_answers() {
        // A rough 61 × 53 surface: blocks of every height, some unknown nodes.
        let (cols, rows) = (61, 53);
        let mut h = [0f32; 61 * 53];
        let mut seed = 12345u32;
        for v in h.iter_mut() {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let r = (seed >> 8) as f32 / (1u32 << 24) as f32;
            *v = if r < 0.02 {
                f32::NAN
            } else if r < 0.3 {
                25.0 * r
            } else {
                0.0
            };
        }
        let g = HeightGrid::new(&h, cols, rows, (-30.0, 26.0), 1.0).unwrap();
        let (bc, br) = g.blocks();
        assert_eq!((bc, br), (8, 7));
        let mut m = [0f32; 8 * 7];
        g.block_maxima(&mut m).unwrap();
        assert!(g.block_maxima(&mut m[1..]).is_err());
        let fast = g.with_block_maxima(&m).unwrap();
        let (mut hidden, mut n) = (0, 0);
        for camera in [[0.0, -60.0, 50.0], [40.0, 40.0, 20.0], [-5.0, 3.0, 100.0]] {
            for y in -26..26 {
                for x in -30..30 {
                    let (e, nn) = (x as f64 + 0.3, y as f64 - 0.2);
                    let p = [e, nn, g.height_at(e, nn).unwrap_or(0.0)];
                    let seen = g.sees(camera, p);
                    assert_eq!(fast.sees(camera, p), seen, "camera {camera:?}, point {p:?}");
                    hidden += !seen as usize;
                    n += 1;
                }
            }
        }
        assert!(hidden > n / 20 && hidden < n / 2, "{hidden} of {n} hidden");
    }

    #[test]
    fn visibility_over_a_flat_grid_sees_everything_and_a_block_hides_some() {
        let c = cam();
        let p = pose(-45.0, 0.0, 0.0, 40.0);
        let view = GroundView::new(&c, &p, 30.0, 24).unwrap();
        let flat = [0f32; 41 * 41];
        let g = HeightGrid::new(&flat, 41, 41, (-20.0, 20.0), 1.0).unwrap();
        let mut heights = [1f32; 24 * 24];
        let mut seen = [false; 24 * 24];
        g.heights_for(&view, &mut heights).unwrap();
        assert!(heights.iter().all(|&h| h == 0.0));
        g.visibility(&view, &heights, 1, &mut seen).unwrap();
        assert!(seen.iter().all(|&s| s));

        let b = block(12.0);
        let g = HeightGrid::new(&b, 41, 41, (-20.0, 20.0), 1.0).unwrap();
        g.heights_for(&view, &mut heights).unwrap();
        g.visibility(&view, &heights, 1, &mut seen).unwrap();
        let hidden = seen.iter().filter(|&&s| !s).count();
        assert!(hidden > 10 && hidden < 24 * 24 / 2, "{hidden} hidden");
        // Of the ground, only what lies beyond the block's north face (seen from the south)
        // hides; the roof shows. (Pixels on the bilinear skirt between are walls.)
        for (k, &s) in seen.iter().enumerate() {
            let north = 15.0 - (k / 24) as f64 * 1.25 - 0.625;
            assert!(
                s || heights[k] > 0.0 || north > 10.0,
                "ground pixel {k} at north {north} hidden"
            );
            assert!(s || heights[k] < 12.0, "roof pixel {k} hidden");
        }
        // Strided: each 2 × 2 block takes its top-left pixel's answer.
        let mut coarse = [false; 24 * 24];
        g.visibility(&view, &heights, 2, &mut coarse).unwrap();
        for (k, &c) in coarse.iter().enumerate() {
            let (i, j) = (k % 24, k / 24);
            assert_eq!(c, seen[(j & !1) * 24 + (i & !1)], "pixel {k}");
        }
        g.visibility(&view, &heights, 0, &mut coarse).unwrap();
        assert_eq!(coarse, seen, "stride 0 is stride 1");
        assert!(matches!(
            g.visibility(&view, &heights[1..], 1, &mut seen[1..]),
            Err(RectifyError::BufferSize)
        ));
    }
}
