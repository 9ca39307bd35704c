//! Surface colours: the albedo of the ground (roads and their markings, paving, lawns,
//! pitches, water), of roofs (with their normals), tree crowns, cars and facades at a
//! point, from the epoch's materials and procedural noise.

use super::Epoch;
use crate::geom::V3;
use crate::noise::{cell, fbm, frac, value2, wrap};
use crate::rng::{hash_keys, unit_f64};
use crate::world::{Building, Ground, PatchKind, RoadKind, RoofStyle, Tree, World};

/// Mixes two colours.
#[inline]
pub fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale3(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

fn asphalt(seed: u64, x: f64, y: f64, base: [f32; 3]) -> [f32; 3] {
    let n = fbm(seed ^ 0xa5, x, y, 6.0, 3) - 0.5;
    let g = cell(seed ^ 0xa6, x * 4.0, y * 4.0) - 0.5;
    let repair = (value2(seed ^ 0xa7, x / 14.0, y / 14.0) > 0.78) as u8 as f32;
    scale3(base, 1.0 + 0.16 * n + 0.06 * g - 0.12 * repair)
}

fn grass(seed: u64, epoch: &Epoch, x: f64, y: f64) -> [f32; 3] {
    let season = &epoch.season;
    let n = fbm(seed ^ 0x61, x, y, 9.0, 3);
    let fine = cell(seed ^ 0x62, x * 3.0, y * 3.0) - 0.5;
    let worn = ((value2(seed ^ 0x63, x / 25.0, y / 25.0) - 0.7).max(0.0) * 2.5).min(1.0);
    let g = scale3(season.grass, 0.82 + 0.36 * n + 0.06 * fine);
    lerp3(g, epoch.materials.soil, worn * 0.6)
}

/// Ground albedo at a point.
pub fn ground_albedo(world: &World, epoch: &Epoch, g: Ground, x: f64, y: f64) -> [f32; 3] {
    let seed = world.config.seed;
    let m = &epoch.materials;
    match g {
        Ground::River(bank) => {
            if bank < 1.5 {
                return lerp3(m.bank, m.water, (bank / 1.5) as f32);
            }
            let n = fbm(seed ^ 0x3a, x, y, 20.0, 2);
            scale3(m.water, 0.85 + 0.3 * n)
        }
        Ground::Road {
            road,
            across,
            along,
            junction,
        } => {
            let r = &world.roads[road as usize];
            if r.kind == RoadKind::Path {
                return scale3(m.path, 0.92 + 0.16 * fbm(seed ^ 0x9a, x, y, 3.0, 2));
            }
            let base = asphalt(seed, x, y, m.asphalt);
            if junction {
                return base;
            }
            let a = across.abs();
            let edge = r.half_w - 0.6;
            let paint = match r.kind {
                RoadKind::Major => {
                    if (0.15..0.45).contains(&a) {
                        Some(m.paint_yellow)
                    } else if ((a - r.half_w / 2.0).abs() < 0.12 && wrap(along, 9.0) < 3.0)
                        || (a - edge).abs() < 0.12
                    {
                        // Dashed lane lines and solid edge lines.
                        Some(m.paint_white)
                    } else {
                        None
                    }
                }
                RoadKind::Minor | RoadKind::Curve => {
                    if (a < 0.12 && wrap(along, 6.0) < 3.0) || (a - edge).abs() < 0.1 {
                        Some(m.paint_white)
                    } else {
                        None
                    }
                }
                _ => None,
            };
            match paint {
                // Paint wears: blend with the asphalt by a noise.
                Some(p) => lerp3(base, p, 0.55 + 0.4 * value2(seed ^ 0x77, x / 3.0, y / 3.0)),
                None => base,
            }
        }
        Ground::Sidewalk => {
            let joint = (wrap(x, 1.0) < 0.06) || (wrap(y, 1.0) < 0.06);
            let n = fbm(seed ^ 0x5d, x, y, 8.0, 2);
            scale3(
                m.sidewalk,
                (0.9 + 0.15 * n) * if joint { 0.92 } else { 1.0 },
            )
        }
        Ground::Verge => grass(seed, epoch, x, y),
        Ground::Patch { patch, u, v } => {
            let p = &world.patches[patch as usize];
            let r = *p.shape.rect();
            let pseed = seed ^ (p.id as u64).wrapping_mul(0x9e37_79b9);
            match p.kind {
                PatchKind::Lawn => grass(seed, epoch, x, y),
                PatchKind::Plaza => {
                    let big = ((wrap(u, 6.0) < 3.0) ^ (wrap(v, 6.0) < 3.0)) as u8 as f32;
                    let joint = wrap(u, 1.5) < 0.06 || wrap(v, 1.5) < 0.06;
                    let n = fbm(pseed, x, y, 10.0, 2);
                    scale3(
                        m.plaza,
                        (0.9 + 0.04 * big + 0.14 * n) * if joint { 0.95 } else { 1.0 },
                    )
                }
                PatchKind::Parking => {
                    let base = asphalt(seed, x, y, m.parking);
                    if r.hv > 6.0 {
                        let vv = v + r.hv - 1.0;
                        let in_rows = vv >= 0.0 && wrap(vv, 16.5) < 10.0;
                        let line = wrap(u + r.hu - 1.0, 2.5) < 0.12;
                        if in_rows && line && vv < 2.0 * r.hv - 2.0 {
                            return lerp3(base, m.paint_white, 0.7);
                        }
                    }
                    base
                }
                PatchKind::Pitch => {
                    let stripe = crate::noise::ifloor(u / 5.0).rem_euclid(2) as f32;
                    let turf = scale3(m.turf, 0.94 + 0.08 * stripe);
                    let (au, av) = (u.abs(), v.abs());
                    let (bu, bv) = (r.hu - 1.5, r.hv - 1.5);
                    let on = |d: f64| d.abs() < 0.12;
                    let circle = on((u * u + v * v).sqrt() - 9.15);
                    let boxes = (on(au - (bu - 16.5)) && av < 20.0)
                        || (on(av - 20.0) && au > bu - 16.5 && au < bu);
                    let line =
                        (on(au - bu) && av <= bv) || (on(av - bv) && au <= bu) || on(u) && av <= bv;
                    if line || circle || boxes {
                        m.paint_white
                    } else {
                        turf
                    }
                }
                PatchKind::Track => {
                    let cu = (r.hu - r.hv).max(0.0);
                    let du = (u.abs() - cu).max(0.0);
                    let d = r.hv - (du * du + v * v).sqrt();
                    if d < 9.8 {
                        let lane = frac(d / 1.22);
                        let red = scale3(m.track, 0.95 + 0.1 * fbm(pseed, x, y, 4.0, 2));
                        if lane < 0.08 && d > 0.4 {
                            lerp3(red, m.paint_white, 0.8)
                        } else {
                            red
                        }
                    } else {
                        grass(seed, epoch, x, y)
                    }
                }
                PatchKind::Court => {
                    let colours = [[0.25, 0.45, 0.33], [0.22, 0.36, 0.55], [0.58, 0.33, 0.25]];
                    let c = colours[(p.id % 3) as usize];
                    let (au, av) = (u.abs(), v.abs());
                    let on = |d: f64| d.abs() < 0.1;
                    let line = (on(au - (r.hu - 3.0)) && av <= r.hv - 2.0)
                        || (on(av - (r.hv - 2.0)) && au <= r.hu - 3.0)
                        || (on(u) && av <= r.hv - 2.0)
                        || (on(av - (r.hv - 3.5)) && au <= r.hu - 3.0);
                    if line {
                        m.paint_white
                    } else {
                        c
                    }
                }
                PatchKind::Pond => {
                    let rr = ((u / r.hu).powi(2) + (v / r.hv).powi(2)).sqrt();
                    if rr > 0.96 {
                        m.pond_rim
                    } else {
                        let n = fbm(pseed, x, y, 15.0, 2);
                        scale3(m.water, 0.8 + 0.25 * n + 0.15 * rr as f32)
                    }
                }
                PatchKind::Soil => scale3(m.soil, 0.85 + 0.3 * fbm(pseed, x, y, 5.0, 3)),
                PatchKind::Yard => {
                    let joint = wrap(u, 5.0) < 0.08 || wrap(v, 5.0) < 0.08;
                    let n = fbm(pseed, x, y, 7.0, 3);
                    scale3(m.yard, (0.86 + 0.2 * n) * if joint { 0.9 } else { 1.0 })
                }
            }
        }
    }
}

/// Roof albedo and surface normal at a point of a building's roof.
pub fn roof(world: &World, epoch: &Epoch, b: &Building, x: f64, y: f64) -> ([f32; 3], V3) {
    let seed = world.config.seed ^ (b.group as u64).wrapping_mul(0x2545_f491);
    let base = epoch.roof_rgb(b);
    let r = &b.footprint;
    let (u, v) = r.local(x, y);
    let up = [0.0, 0.0, 1.0];
    let edge = (r.hu - u.abs()).min(r.hv - v.abs());
    match b.roof {
        RoofStyle::Flat | RoofStyle::Solar => {
            if edge < 0.5 {
                return (scale3(base, 1.15), up);
            }
            if b.roof == RoofStyle::Solar && edge > 1.5 {
                let row = wrap(v + r.hv, 3.2);
                let col = wrap(u + r.hu, 1.05);
                if row < 2.0 && col > 0.06 {
                    let n = value2(seed, u / 4.0, v / 4.0);
                    return ([0.10 + 0.05 * n, 0.13 + 0.05 * n, 0.24 + 0.06 * n], up);
                }
            }
            // Rooftop equipment on a 5 m lattice.
            let (cu, cv) = (
                crate::noise::ifloor(u / 5.0) as f64,
                crate::noise::ifloor(v / 5.0) as f64,
            );
            let h = hash_keys(seed, &[cu as i64 as u64, cv as i64 as u64]);
            if edge > 2.0 && unit_f64(h) < 0.1 {
                let (lu, lv) = (u - cu * 5.0, v - cv * 5.0);
                if (1.2..3.6).contains(&lu) && (1.2..3.4).contains(&lv) {
                    let k = if lu < 1.6 || lv < 1.6 { 0.55 } else { 1.25 };
                    return (scale3([0.70, 0.70, 0.70], k), up);
                }
            }
            let n = fbm(seed, x, y, 4.0, 3);
            (scale3(base, 0.88 + 0.2 * n), up)
        }
        RoofStyle::Gable => {
            // Ridge along the long axis; each half tilted 30° away from it.
            let (long_u, across) = if r.hu >= r.hv { (true, v) } else { (false, u) };
            let s = if across >= 0.0 { 1.0 } else { -1.0 };
            let (t, c) = (0.5f64, 0.866f64);
            let nl = if long_u { [0.0, s * t] } else { [s * t, 0.0] };
            let n = [
                nl[0] * r.cos - nl[1] * r.sin,
                nl[0] * r.sin + nl[1] * r.cos,
                c,
            ];
            let ridge = across.abs() < 0.25;
            let rows = frac(across.abs() / 0.4) < 0.15;
            let k = 0.9 + 0.15 * fbm(seed, x, y, 3.0, 2) - if rows { 0.06 } else { 0.0 };
            let col = if ridge {
                scale3(base, 0.7)
            } else {
                scale3(base, k)
            };
            (col, n)
        }
        RoofStyle::Metal => {
            let (along, across) = if r.hu >= r.hv { (u, v) } else { (v, u) };
            let rib = frac(across / 0.9).abs();
            let k = if rib < 0.2 { 1.1 } else { 0.95 };
            let skylight = wrap(along, 12.0) < 1.2 && edge > 1.0;
            let col = if skylight {
                [0.75, 0.78, 0.80]
            } else {
                scale3(base, k)
            };
            (col, up)
        }
    }
}

/// Crown albedo of a tree at a point.
pub fn tree_albedo(world: &World, epoch: &Epoch, t: &Tree, x: f64, y: f64) -> [f32; 3] {
    let base = if t.evergreen {
        epoch.materials.evergreen
    } else {
        lerp3(epoch.season.leaves, epoch.season.leaves_alt, t.tint)
    };
    let n = fbm(world.config.seed ^ 0x7ee, x, y, 1.2, 2);
    scale3(base, 0.7 + 0.6 * n)
}

/// Albedo of a car body at local `(u, v)` (long axis `u`).
pub fn car_albedo(colour: [f32; 3], u: f64, hu: f64) -> [f32; 3] {
    let t = u / hu;
    if (0.15..0.4).contains(&t) || (-0.75..-0.55).contains(&t) {
        [0.07, 0.08, 0.10] // windscreens
    } else {
        colour
    }
}

/// Facade albedo at a position along a wall (metres) and height.
pub fn facade_albedo(epoch: &Epoch, b: &Building, along: f64, z: f64) -> [f32; 3] {
    let fz = frac(z / b.floor_h);
    let fa = frac(along / 3.2);
    let window =
        z > 1.0 && (0.3..0.8).contains(&fz) && (0.2..0.8).contains(&fa) && z < b.height - 0.8;
    if window {
        [0.16, 0.20, 0.26]
    } else {
        epoch.wall_rgb(b)
    }
}
