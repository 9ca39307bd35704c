//! What covers the ground at a point: the [`Ground`] classification and
//! [`World::ground_at`], which resolves river, carriageways, sidewalks and patches in that
//! order. Kept apart from the object types because it is the one scene query the shading
//! of every ground sample goes through.

use super::{RoadKind, World};
use crate::geom::segment_distance;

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

impl World {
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
                    let across = if crate::geom::side((x, y), r.a, r.b) >= 0.0 {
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
