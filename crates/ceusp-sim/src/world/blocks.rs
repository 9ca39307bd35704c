//! What a block holds: its [`LandUse`] decides the layout (slab blocks, villas, offices,
//! a campus, halls, a park, parking, sports grounds or a lake), and the shared fillers
//! (street trees, scattered trees, parking lots) fill in around the buildings.

use super::builder::Builder;
use super::{PatchKind, RoadKind, RoofStyle, Shape};
use crate::geom::Obb;
use crate::rng::Rng;

/// Land use of a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum LandUse {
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

/// A block: its rectangle (inside the sidewalks) and land use.
pub(super) struct Block {
    pub(super) rect: Obb,
    pub(super) land: LandUse,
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

pub(super) fn fill_block(b: &mut Builder, rng: &mut Rng, block: &Block) {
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
