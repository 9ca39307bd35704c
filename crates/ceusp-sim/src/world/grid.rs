//! The scene's spatial index: a uniform grid whose cells list the objects whose bounds
//! touch them, so that a sample or a ray only tests the objects near it (one grid per
//! object kind, see [`World`](super::World)).

/// Side of a spatial-index cell, metres.
pub const CELL_M: f64 = 16.0;

/// A uniform grid of object lists.
#[derive(Clone, Debug)]
pub struct Grid {
    nx: usize,
    ny: usize,
    lists: Vec<Vec<u32>>,
}

impl Grid {
    pub(super) fn new(size_m: f64) -> Self {
        let n = (size_m / CELL_M).ceil() as usize + 1;
        Grid {
            nx: n,
            ny: n,
            lists: vec![Vec::new(); n * n],
        }
    }

    pub(super) fn insert(&mut self, (x0, y0, x1, y1): (f64, f64, f64, f64), id: u32) {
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
