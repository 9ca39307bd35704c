//! The drone cameras of a location: per height a nadir pose (altitude error, random yaw
//! and tilt) or, for oblique datasets, a gimbal attitude with the camera stood off so that
//! the image centre looks at the location. Each draw has its own keyed stream.

use super::{DatasetSpec, Location};
use crate::camera::{Camera, Gimbal, Pose};
use crate::dataset::denseuav::Height;
use crate::rng::Rng;

/// The three drone poses of a location (per-height random altitude error, yaw and tilt).
pub fn drone_poses(spec: &DatasetSpec, loc: &Location) -> [Pose; 3] {
    Height::ALL.map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0xd20e, loc.index as u64, h.metres() as u64]);
        let clip = |v: f64, m: f64| v.clamp(-m, m);
        Pose {
            x: loc.x,
            y: loc.y,
            alt: h.metres() + clip(r.normal() * 0.5, 1.5),
            yaw_deg: heading_base(spec, loc, h)
                + clip(r.normal() * spec.max_yaw_deg / 2.0, spec.max_yaw_deg),
            pitch_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
            roll_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
        }
    })
}

/// The heading the random yaw is added to: the track or north, or with `any_heading` a
/// uniform draw in 0–360° (its own stream, per image).
fn heading_base(spec: &DatasetSpec, loc: &Location, h: Height) -> f64 {
    if spec.any_heading {
        Rng::keyed(spec.seed, &[0xa11d, loc.index as u64, h.metres() as u64]).range(0.0, 360.0)
    } else if spec.track_heading {
        loc.heading_deg
    } else {
        0.0
    }
}

/// The gimbal attitudes of a location's three oblique frames (`None` for nadir
/// datasets): off-nadir angle α uniform in the range, pitch θ = α − 90, yaw ψ uniform in
/// 0–360° with `any_heading`, else the heading rule plus the usual random yaw, roll φ
/// N(0, 1°) clipped to ±3°.
pub fn drone_gimbals(spec: &DatasetSpec, loc: &Location) -> Option<[Gimbal; 3]> {
    let (lo, hi) = spec.oblique_deg?;
    Some(Height::ALL.map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0x0b1e, loc.index as u64, h.metres() as u64]);
        let alpha = r.range(lo, hi);
        let yaw = if spec.any_heading {
            r.range(0.0, 360.0)
        } else {
            let j =
                (r.normal() * spec.max_yaw_deg / 2.0).clamp(-spec.max_yaw_deg, spec.max_yaw_deg);
            (heading_base(spec, loc, h) + j).rem_euclid(360.0)
        };
        let roll = r.normal().clamp(-3.0, 3.0);
        Gimbal {
            yaw_deg: yaw,
            pitch_deg: alpha - 90.0,
            roll_deg: roll,
        }
    }))
}

/// The three drone cameras of a location. Nadir datasets: [`drone_poses`] through
/// [`Camera::new`]. Oblique datasets: [`drone_gimbals`] through [`Camera::from_gimbal`],
/// the altitude of [`drone_poses`], and the camera `alt·tan α` from the location,
/// opposite to the yaw heading, so that the image centre's ray meets the ground at the
/// location (whose GPS line and satellite crops stay the image centre's ground truth).
pub fn drone_cameras(spec: &DatasetSpec, loc: &Location) -> [Camera; 3] {
    let poses = drone_poses(spec, loc);
    match drone_gimbals(spec, loc) {
        None => poses.map(|p| Camera::new(spec.pinhole(), p)),
        Some(g) => [0usize, 1, 2].map(|h| {
            let (g, alt) = (g[h], poses[h].alt);
            let d = alt * g.off_nadir_deg().to_radians().tan();
            let psi = g.yaw_deg.to_radians();
            Camera::from_gimbal(
                spec.pinhole(),
                loc.x - psi.sin() * d,
                loc.y - psi.cos() * d,
                alt,
                g.yaw_deg,
                g.pitch_deg,
                g.roll_deg,
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{plan_locations, pose_rows, Preset};

    #[test]
    fn oblique_cameras_look_at_their_location() {
        let spec = DatasetSpec {
            oblique_deg: Some((5.0, 50.0)),
            any_heading: true,
            ..DatasetSpec::preset(Preset::Default, 3)
        };
        let locs = plan_locations(&spec).unwrap();
        let mut yaws = Vec::new();
        for loc in locs.iter().step_by(37) {
            let poses = drone_poses(&spec, loc);
            for (cam, pose) in drone_cameras(&spec, loc).iter().zip(poses) {
                let g = cam.gimbal.expect("oblique cameras have a gimbal");
                let (gx, gy) = cam.principal_ground_point().unwrap();
                assert!((gx - loc.x).abs() < 1e-6 && (gy - loc.y).abs() < 1e-6);
                assert!((-85.0..=-40.0).contains(&g.pitch_deg), "{g:?}");
                assert!(g.roll_deg.abs() <= 3.0 && (0.0..360.0).contains(&g.yaw_deg));
                assert_eq!(cam.pose.alt, pose.alt);
                let off = ((cam.pose.x - loc.x).powi(2) + (cam.pose.y - loc.y).powi(2)).sqrt();
                let want = pose.alt * g.off_nadir_deg().to_radians().tan();
                assert!((off - want).abs() < 1e-9);
                yaws.push(g.yaw_deg);
            }
        }
        // Any heading: yaws spread over the circle.
        assert!(yaws.iter().any(|&y| y < 90.0) && yaws.iter().any(|&y| y > 270.0));
        // Without any_heading the yaw follows the track (± the random yaw).
        let track = DatasetSpec {
            any_heading: false,
            ..spec.clone()
        };
        for loc in locs.iter().step_by(101) {
            for cam in drone_cameras(&track, loc) {
                let g = cam.gimbal.unwrap();
                let d = (g.yaw_deg - loc.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
                assert!(d.abs() <= spec.max_yaw_deg + 1e-9, "{g:?} {loc:?}");
            }
        }
        // Nadir datasets have no gimbal and no pose rows.
        let nadir = DatasetSpec::preset(Preset::Default, 3);
        assert!(drone_cameras(&nadir, &locs[0])
            .iter()
            .all(|c| c.gimbal.is_none()));
        assert!(pose_rows(&nadir, &locs[0]).is_empty());
    }
}
