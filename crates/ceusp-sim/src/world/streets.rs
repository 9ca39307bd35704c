//! The street network, generated first: the river and the curved avenues (everything
//! else keeps clear of them), then the rotated street grid, whose gaps are the blocks,
//! each drawn a land use by district (downtown, a noise field).

use super::blocks::{Block, LandUse};
use super::builder::{Builder, Curve};
use super::RoadKind;
use crate::geom::Obb;
use crate::noise;
use crate::rng::Rng;

/// The river and the curved avenues: generated first, everything else keeps clear of them.
pub(super) fn add_curves(b: &mut Builder, rng: &mut Rng) {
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

/// The rotated street grid with irregular spacing and a few missing segments.
pub(super) fn add_grid(b: &mut Builder, rng: &mut Rng) -> Vec<Block> {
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
