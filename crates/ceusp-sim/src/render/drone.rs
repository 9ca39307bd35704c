//! Perspective drone views: one ray per pixel, the orthophoto's colour where it lands on
//! a top surface and the shaded facade where it meets a wall; oblique views end in a
//! far field of haze ([`FarField`]). Also the world rectangles a view samples.

use super::{Hit, Mosaic, Rect, Relief, Scene};
use crate::appearance;
use crate::camera::Camera;

/// The world rectangle a drone view may sample (ground footprint and margin).
pub fn drone_rect(cam: &Camera) -> Rect {
    let f = cam.ground_footprint();
    let (mut x0, mut y0, mut x1, mut y1) = (cam.pose.x, cam.pose.y, cam.pose.x, cam.pose.y);
    for (x, y) in f {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (x0 - 2.0, y0 - 2.0, x1 + 2.0, y1 + 2.0)
}

/// How an oblique view ends: rays are followed up to a horizontal distance from the
/// camera; what lies farther, above the horizon or outside the world is a flat haze
/// colour (the epoch's `far_rgb`), blended in linearly from `fog_start_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FarField {
    /// Horizontal distance from the camera beyond which nothing is rendered, metres.
    pub max_dist_m: f64,
    /// Horizontal distance where the haze starts, metres.
    pub fog_start_m: f64,
}

impl FarField {
    /// The rule for a camera at height `alt`: haze from 3× to 4× the height.
    pub fn for_altitude(alt: f64) -> FarField {
        FarField {
            max_dist_m: 4.0 * alt,
            fog_start_m: 3.0 * alt,
        }
    }
}

/// The world rectangle an oblique view samples: where the frustum meets the ground within
/// the far distance (the image border sampled densely, rays clamped at `max_dist_m`),
/// with the camera's own position (roofs between it and the ground hits), a margin, and
/// clipped to the world.
pub fn view_rect(cam: &Camera, far: &FarField, world_size_m: f64) -> Rect {
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    let (cx, cy, alt) = (cam.pose.x, cam.pose.y, cam.pose.alt);
    let (mut x0, mut y0, mut x1, mut y1) = (cx, cy, cx, cy);
    const N: usize = 32;
    let mut add = |px: f64, py: f64| {
        let d = cam.ray(px, py);
        let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let t = if d[2] < -1e-9 && alt / -d[2] * hn <= far.max_dist_m {
            alt / -d[2]
        } else if hn > 1e-12 {
            far.max_dist_m / hn
        } else {
            return;
        };
        let (x, y) = (cx + d[0] * t, cy + d[1] * t);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    };
    for k in 0..=N {
        let f = k as f64 / N as f64;
        add(f * w, 0.0);
        add(f * w, h);
        add(0.0, f * h);
        add(w, f * h);
    }
    // Between border samples the clamped edge is an arc: cover its bulge.
    let m = 2.0 + 0.01 * far.max_dist_m;
    let clip = |v: f64| v.clamp(-1.0, world_size_m + 1.0);
    (clip(x0 - m), clip(y0 - m), clip(x1 + m), clip(y1 + m))
}

/// Renders a drone view (display values 0–255 as `f32`, before the sensor model).
pub fn drone_view(scene: &Scene<'_>, ortho: &Mosaic<'_>, cam: &Camera) -> Vec<[f32; 3]> {
    drone_view_with(scene, ortho, cam, None, Relief::Scene)
}

/// [`drone_view`], with a far-field rule for oblique views (`None`: the nadir renderer)
/// and a choice of what the rays meet.
pub fn drone_view_with(
    scene: &Scene<'_>,
    ortho: &Mosaic<'_>,
    cam: &Camera,
    far: Option<&FarField>,
    relief: Relief,
) -> Vec<[f32; 3]> {
    let cast = |o: [f64; 3], d: [f64; 3], t_max: f64| match relief {
        Relief::Scene => scene.cast_within(o, d, t_max),
        Relief::Flat => ground_hit(o, d, t_max),
    };
    let Some(far) = far else {
        return nadir_view(scene, ortho, cam, relief);
    };
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let o = cam.centre();
    let size = scene.world.config.size_m;
    let sky = scene.epoch.far_rgb.map(|v| v * 255.0);
    let span = (far.max_dist_m - far.fog_start_m).max(1e-9);
    let mut out = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
            let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
            let t_max = if hn > 1e-12 {
                far.max_dist_m / hn
            } else {
                f64::INFINITY
            };
            let hit = cast(o, d, t_max);
            let (c, p) = match hit {
                Some(Hit::Top(p)) => (ortho.sample_world(p[0], p[1]), p),
                Some(Hit::Facade { p, index, face }) => {
                    (scene.facade_colour(index, face, p).map(|v| v * 255.0), p)
                }
                None => {
                    out.push(sky);
                    continue;
                }
            };
            if !(0.0..=size).contains(&p[0]) || !(0.0..=size).contains(&p[1]) {
                out.push(sky);
                continue;
            }
            let dist = ((p[0] - o[0]).powi(2) + (p[1] - o[1]).powi(2)).sqrt();
            let f = (((dist - far.fog_start_m) / span).clamp(0.0, 1.0)) as f32;
            out.push(appearance::lerp3(c, sky, f));
        }
    }
    out
}

/// Where a ray meets the ground plane, if it comes down before ray parameter `t_max`.
fn ground_hit(o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<Hit> {
    if d[2] >= -1e-12 {
        return None;
    }
    let t = o[2] / -d[2];
    (t <= t_max).then(|| Hit::Top([o[0] + d[0] * t, o[1] + d[1] * t, 0.0]))
}

fn nadir_view(
    scene: &Scene<'_>,
    ortho: &Mosaic<'_>,
    cam: &Camera,
    relief: Relief,
) -> Vec<[f32; 3]> {
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let o = cam.centre();
    let mut out = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
            let hit = match relief {
                Relief::Scene => scene.cast(o, d),
                Relief::Flat => ground_hit(o, d, f64::INFINITY).unwrap_or(Hit::Top([
                    o[0] + d[0] * 1e4,
                    o[1] + d[1] * 1e4,
                    0.0,
                ])),
            };
            let c = match hit {
                Hit::Top(p) => ortho.sample_world(p[0], p[1]),
                Hit::Facade { p, index, face } => {
                    scene.facade_colour(index, face, p).map(|v| v * 255.0)
                }
            };
            out.push(c);
        }
    }
    out
}
