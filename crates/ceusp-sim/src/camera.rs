//! The drone camera: a pinhole with a pose (position, yaw, small tilt).
//!
//! Camera axes: `x` image right, `y` image down, `z` along the optical axis. At zero
//! yaw and tilt the camera looks straight down with image-up pointing north, so a nadir
//! drone frame and a north-up satellite crop share orientation up to the yaw.
//!
//! Oblique frames use a gimbal attitude instead ([`Camera::from_gimbal`], [`Gimbal`]):
//! yaw, pitch (−90° nadir, 0° horizon) and roll about the optical axis, composed as
//! `R_cw = Rz(−ψ) · R0 · Rx(θ) · Rz(φ)` in the world ENU frame (see [`Gimbal`]).

use super::geom::V3;

/// Intrinsics: image size and horizontal field of view (square pixels, centred principal point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
}

impl Pinhole {
    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        self.width as f64 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }
}

/// Where the drone is and how the camera points.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose {
    /// Metres east (world frame).
    pub x: f64,
    /// Metres north.
    pub y: f64,
    /// Height above ground, metres.
    pub alt: f64,
    /// Heading of image-up, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Rotation about the camera `x` axis, degrees (forward/backward lean).
    pub pitch_deg: f64,
    /// Rotation about the camera `y` axis, degrees (sideways lean).
    pub roll_deg: f64,
}

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// A gimbal attitude (the convention of the pose file and of rectification).
///
/// World ENU (x east, y north, z up); camera x image right, y image down, z optical
/// axis. Camera-to-world rotation (columns: camera axes in ENU):
/// `R_cw = Rz(−ψ) · R0 · Rx(θ) · Rz(φ)`, with `R0 = [[1,0,0],[0,0,1],[0,−1,0]]` (the zero
/// attitude looks north, horizontally, image-down = down), `Rx(a) = [[1,0,0],[0,cos a,
/// −sin a],[0,sin a,cos a]]`, `Rz(a) = [[cos a,−sin a,0],[sin a,cos a,0],[0,0,1]]`
/// (right-handed, on column vectors).
///
/// Relation to [`Camera::new`]: a gimbal `(ψ, θ, φ = 0)` is the same camera as a
/// [`Pose`] with `yaw_deg = ψ` (same sign: clockwise from north, image-up heading) and
/// `pitch_deg = θ + 90` (lean towards image-up), `roll_deg = 0`; the two roll angles turn
/// about different axes (`Pose` about the image-down axis, the gimbal about the optical
/// axis).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Gimbal {
    /// ψ: heading of the optical axis (and of image-up at nadir), degrees clockwise
    /// from north.
    pub yaw_deg: f64,
    /// θ: −90 nadir, 0 horizon, degrees.
    pub pitch_deg: f64,
    /// φ: about the optical axis, degrees; positive turns image-right towards image-down.
    pub roll_deg: f64,
}

impl Gimbal {
    /// Off-nadir angle of the optical axis, degrees (`θ + 90`).
    pub fn off_nadir_deg(&self) -> f64 {
        self.pitch_deg + 90.0
    }
}

fn rot_x(a: f64) -> M3 {
    [
        [1.0, 0.0, 0.0],
        [0.0, a.cos(), -a.sin()],
        [0.0, a.sin(), a.cos()],
    ]
}

fn rot_z(a: f64) -> M3 {
    [
        [a.cos(), -a.sin(), 0.0],
        [a.sin(), a.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ]
}

/// A posed pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Pinhole,
    /// Pose. For a gimbal camera: the position, `yaw_deg` = ψ, `pitch_deg` = the
    /// off-nadir angle θ + 90, `roll_deg` = 0 (the attitude itself is in `gimbal`).
    pub pose: Pose,
    /// The gimbal attitude, for cameras made by [`Camera::from_gimbal`].
    pub gimbal: Option<Gimbal>,
    /// Camera-to-world rotation (columns: camera axes in world coordinates).
    rot: M3,
    focal: f64,
}

impl Camera {
    /// A camera from intrinsics and pose.
    pub fn new(intrinsics: Pinhole, pose: Pose) -> Camera {
        // Nadir, north-up: x → east, y (image down) → south, z → down.
        let r0: M3 = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        let psi = -pose.yaw_deg.to_radians(); // clockwise heading = negative rotation about up
        let rz: M3 = [
            [psi.cos(), -psi.sin(), 0.0],
            [psi.sin(), psi.cos(), 0.0],
            [0.0, 0.0, 1.0],
        ];
        let p = pose.pitch_deg.to_radians();
        let rx: M3 = [
            [1.0, 0.0, 0.0],
            [0.0, p.cos(), -p.sin()],
            [0.0, p.sin(), p.cos()],
        ];
        let q = pose.roll_deg.to_radians();
        let ry: M3 = [
            [q.cos(), 0.0, q.sin()],
            [0.0, 1.0, 0.0],
            [-q.sin(), 0.0, q.cos()],
        ];
        let rot = mul(&mul(&rz, &r0), &mul(&rx, &ry));
        Camera {
            intrinsics,
            pose,
            gimbal: None,
            rot,
            focal: intrinsics.focal_px(),
        }
    }

    /// A camera at `(x, y, alt)` (metres east, north, above ground) with a gimbal attitude
    /// (degrees; see [`Gimbal`] for the convention). At `pitch_deg = −90` it is
    /// [`Camera::new`] with the same yaw and zero tilt.
    pub fn from_gimbal(
        intrinsics: Pinhole,
        x: f64,
        y: f64,
        alt: f64,
        yaw_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
    ) -> Camera {
        let r0: M3 = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]];
        let rot = mul(
            &mul(&rot_z(-yaw_deg.to_radians()), &r0),
            &mul(
                &rot_x(pitch_deg.to_radians()),
                &rot_z(roll_deg.to_radians()),
            ),
        );
        Camera {
            intrinsics,
            pose: Pose {
                x,
                y,
                alt,
                yaw_deg,
                pitch_deg: pitch_deg + 90.0,
                roll_deg: 0.0,
            },
            gimbal: Some(Gimbal {
                yaw_deg,
                pitch_deg,
                roll_deg,
            }),
            rot,
            focal: intrinsics.focal_px(),
        }
    }

    /// Camera-to-world rotation (columns: camera x, y, z axes in world ENU).
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        self.rot
    }

    /// Where the principal ray (the image centre) meets the ground plane, if it does.
    pub fn principal_ground_point(&self) -> Option<(f64, f64)> {
        let d = [self.rot[0][2], self.rot[1][2], self.rot[2][2]];
        (d[2] < -1e-12).then(|| {
            let t = self.pose.alt / -d[2];
            (self.pose.x + d[0] * t, self.pose.y + d[1] * t)
        })
    }

    /// The camera centre in world coordinates.
    pub fn centre(&self) -> V3 {
        [self.pose.x, self.pose.y, self.pose.alt]
    }

    /// World direction (not normalised) of the ray through image point `(px, py)`.
    #[inline]
    pub fn ray(&self, px: f64, py: f64) -> V3 {
        let c = [
            (px - self.intrinsics.width as f64 / 2.0) / self.focal,
            (py - self.intrinsics.height as f64 / 2.0) / self.focal,
            1.0,
        ];
        let r = &self.rot;
        [
            r[0][0] * c[0] + r[0][1] * c[1] + r[0][2] * c[2],
            r[1][0] * c[0] + r[1][1] * c[1] + r[1][2] * c[2],
            r[2][0] * c[0] + r[2][1] * c[1] + r[2][2] * c[2],
        ]
    }

    /// Image position of a world point, or `None` behind the camera.
    pub fn project(&self, p: V3) -> Option<(f64, f64)> {
        let d = [p[0] - self.pose.x, p[1] - self.pose.y, p[2] - self.pose.alt];
        let r = &self.rot;
        let c: Vec<f64> = (0..3)
            .map(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2])
            .collect();
        (c[2] > 1e-9).then(|| {
            (
                self.focal * c[0] / c[2] + self.intrinsics.width as f64 / 2.0,
                self.focal * c[1] / c[2] + self.intrinsics.height as f64 / 2.0,
            )
        })
    }

    /// Where the image corners' rays meet the ground plane (clockwise from top-left).
    pub fn ground_footprint(&self) -> [(f64, f64); 4] {
        let (w, h) = (self.intrinsics.width as f64, self.intrinsics.height as f64);
        [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)].map(|(px, py)| {
            let d = self.ray(px, py);
            let t = if d[2] < -1e-6 {
                self.pose.alt / -d[2]
            } else {
                1e4
            };
            (self.pose.x + d[0] * t, self.pose.y + d[1] * t)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(yaw: f64, pitch: f64, roll: f64) -> Camera {
        Camera::new(
            Pinhole {
                width: 512,
                height: 512,
                hfov_deg: 77.32,
            },
            Pose {
                x: 100.0,
                y: 200.0,
                alt: 80.0,
                yaw_deg: yaw,
                pitch_deg: pitch,
                roll_deg: roll,
            },
        )
    }

    #[test]
    fn nadir_is_north_up_and_footprint_matches_fov() {
        let c = cam(0.0, 0.0, 0.0);
        let (px, py) = c.project([100.0, 200.0, 0.0]).unwrap();
        assert!((px - 256.0).abs() < 1e-9 && (py - 256.0).abs() < 1e-9);
        // A point north of the drone is above the centre, east is right.
        let (_, py) = c.project([100.0, 210.0, 0.0]).unwrap();
        assert!(py < 256.0);
        let (px, _) = c.project([110.0, 200.0, 0.0]).unwrap();
        assert!(px > 256.0);
        // 77.32° at 80 m → a 128 m wide footprint.
        let f = c.ground_footprint();
        assert!(((f[1].0 - f[0].0) - 128.0).abs() < 0.1, "{f:?}");
    }

    #[test]
    fn yaw_rotates_and_project_inverts_ray() {
        let c = cam(90.0, 3.0, -2.0);
        for (px, py) in [(10.0, 20.0), (256.0, 256.0), (500.0, 300.0)] {
            let d = c.ray(px, py);
            let t = 80.0 / -d[2];
            let g = [100.0 + d[0] * t, 200.0 + d[1] * t, 0.0];
            let (qx, qy) = c.project(g).unwrap();
            assert!((qx - px).abs() < 1e-6 && (qy - py).abs() < 1e-6);
        }
        // Heading east: image-up points east.
        let c = cam(90.0, 0.0, 0.0);
        let (_, py) = c.project([110.0, 200.0, 0.0]).unwrap();
        assert!(py < 256.0);
    }

    fn pin() -> Pinhole {
        Pinhole {
            width: 512,
            height: 512,
            hfov_deg: 77.32,
        }
    }

    #[test]
    fn gimbal_at_nadir_is_the_nadir_camera() {
        for yaw in [0.0, 37.0, 180.0, -75.0] {
            let g = Camera::from_gimbal(pin(), 100.0, 200.0, 80.0, yaw, -90.0, 0.0);
            let c = cam(yaw, 0.0, 0.0);
            for (px, py) in [(0.0, 0.0), (256.0, 256.0), (500.0, 30.0), (12.0, 480.0)] {
                let (a, b) = (g.ray(px, py), c.ray(px, py));
                for k in 0..3 {
                    assert!((a[k] - b[k]).abs() < 1e-12, "{yaw} {a:?} {b:?}");
                }
            }
        }
        // ψ = 0, θ = −90: optical axis down, image-up north, image-right east.
        let r = Camera::from_gimbal(pin(), 0.0, 0.0, 80.0, 0.0, -90.0, 0.0).rotation();
        let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
        let near = |a: [f64; 3], b: [f64; 3]| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-12);
        assert!(near(col(0), [1.0, 0.0, 0.0]));
        assert!(near(col(1), [0.0, -1.0, 0.0]));
        assert!(near(col(2), [0.0, 0.0, -1.0]));
        // Pitch without roll is `Camera::new`'s forward lean.
        let g = Camera::from_gimbal(pin(), 100.0, 200.0, 80.0, 30.0, -70.0, 0.0);
        let c = cam(30.0, 20.0, 0.0);
        let (a, b) = (g.ray(40.0, 300.0), c.ray(40.0, 300.0));
        assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-12));
    }

    #[test]
    fn oblique_principal_ray_hits_the_intended_point() {
        let (tx, ty, h) = (300.0, 250.0, 90.0);
        for (yaw, alpha, roll) in [(0.0, 30.0, 0.0), (123.0, 45.0, 2.0), (290.0, 10.0, -1.5)] {
            let (s, c) = (f64::to_radians(yaw).sin(), f64::to_radians(yaw).cos());
            let dist = h * f64::to_radians(alpha).tan();
            let cam = Camera::from_gimbal(
                pin(),
                tx - s * dist,
                ty - c * dist,
                h,
                yaw,
                alpha - 90.0,
                roll,
            );
            let (gx, gy) = cam.principal_ground_point().unwrap();
            assert!(
                (gx - tx).abs() < 1e-6 && (gy - ty).abs() < 1e-6,
                "{gx} {gy}"
            );
            let (px, py) = cam.project([tx, ty, 0.0]).unwrap();
            assert!((px - 256.0).abs() < 1e-6 && (py - 256.0).abs() < 1e-6);
            // Positive roll turns image-right towards image-down: the camera x axis
            // gains a component along the camera-y (down) axis of the unrolled camera.
            let flat = Camera::from_gimbal(pin(), 0.0, 0.0, h, yaw, alpha - 90.0, 0.0);
            let (r, f) = (cam.rotation(), flat.rotation());
            let x_dot_y: f64 = (0..3).map(|k| r[k][0] * f[k][1]).sum();
            assert!((x_dot_y - f64::to_radians(roll).sin()).abs() < 1e-9);
        }
    }
}
