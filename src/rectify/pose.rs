//! The gimbal pose and the rotation math of the camera-to-world homography (see
//! [`super`] for the conventions).

use super::*;

/// Gimbal attitude (DJI convention, degrees) and height above the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GimbalPose {
    /// Elevation of the optical axis: −90 straight down, must be < 0.
    pub pitch_deg: f64,
    /// Rotation about the optical axis; positive turns image-right toward image-down.
    pub roll_deg: f64,
    /// Heading of the optical axis' horizontal projection, clockwise from north (for a
    /// nadir camera: the heading image-up points to).
    pub yaw_deg: f64,
    /// Height of the camera above the (flat) ground, metres.
    pub agl_m: f64,
}

impl GimbalPose {
    /// Straight down, image-up north.
    pub fn nadir(agl_m: f64) -> Self {
        GimbalPose {
            pitch_deg: -90.0,
            roll_deg: 0.0,
            yaw_deg: 0.0,
            agl_m,
        }
    }

    /// Checks the pose: finite, pitch in [−90°, 0), positive height.
    pub fn validate(&self) -> Result<(), RectifyError> {
        let all = [self.pitch_deg, self.roll_deg, self.yaw_deg, self.agl_m];
        if !all.iter().all(|x| x.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        if self.pitch_deg >= 0.0 {
            return Err(RectifyError::PitchAboveHorizon);
        }
        if self.pitch_deg < -90.0 || self.agl_m <= 0.0 {
            return Err(RectifyError::BadPose);
        }
        Ok(())
    }

    /// The camera-to-world rotation `R_cw = Rz(−ψ)·R0·Rx(θ)·Rz(φ)`: its columns are the
    /// camera axes (image right, image down, optical axis) in ENU.
    pub fn camera_to_world(&self) -> Result<Mat3, RectifyError> {
        self.validate()?;
        let (sy, cy) = sincos_deg(-self.yaw_deg);
        let (sp, cp) = sincos_deg(self.pitch_deg);
        let (sr, cr) = sincos_deg(self.roll_deg);
        let rz_yaw = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
        let r0 = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]];
        let rz_roll = [[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]];
        Ok(mul(&mul(&rz_yaw, &r0), &mul(&rx, &rz_roll)))
    }
}

/// Sine and cosine of an angle in degrees, reduced modulo 360 first, exact at multiples
/// of 90° (so nadir and cardinal yaws give exact 0/±1 matrices).
fn sincos_deg(deg: f64) -> (f64, f64) {
    let mut d = libm::fmod(deg, 360.0);
    if d < 0.0 {
        d += 360.0;
    }
    if d == 0.0 || d == 360.0 {
        (0.0, 1.0)
    } else if d == 90.0 {
        (1.0, 0.0)
    } else if d == 180.0 {
        (0.0, -1.0)
    } else if d == 270.0 {
        (-1.0, 0.0)
    } else {
        let r = d.to_radians();
        (libm::sin(r), libm::cos(r))
    }
}

pub(super) fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}

pub(super) fn transpose(a: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[j][i];
        }
    }
    m
}

pub(super) fn apply(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Euclidean norm without overflow for large components. One square root where the sum
/// of squares is a normal float (every per-pixel ray); `hypot` only where it is not, since
/// two `hypot`s per pixel were a quarter of a surface re-rank's time.
pub(super) fn norm3(v: [f64; 3]) -> f64 {
    let squares = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if squares.is_finite() && squares >= f64::MIN_POSITIVE {
        return libm::sqrt(squares);
    }
    libm::hypot(libm::hypot(v[0], v[1]), v[2])
}

/// Whether a world direction points at least [`MIN_DEPRESSION_DEG`] below the horizon.
pub(super) fn below_horizon(d: [f64; 3]) -> bool {
    let n = norm3(d);
    n.is_finite() && n > 0.0 && -d[2] >= SIN_MIN_DEPRESSION * n
}

#[cfg(test)]
mod tests {
    use super::super::test_support::pose;
    use super::*;

    #[test]
    fn norm3_is_the_hypot_norm_to_the_last_bits_at_any_scale() {
        let reference = |v: [f64; 3]| libm::hypot(libm::hypot(v[0], v[1]), v[2]);
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut unit = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for scale in [1e-300, 1e-160, 1e-3, 1.0, 80.0, 1e6, 1e160, 1e300] {
            for _ in 0..1000 {
                let v = [unit() * scale, unit() * scale, unit() * scale];
                let (got, want) = (norm3(v), reference(v));
                assert!(
                    (got - want).abs() <= 4.0 * f64::EPSILON * want,
                    "{v:?}: {got} vs {want}"
                );
            }
        }
        assert_eq!(norm3([3.0, 4.0, 12.0]), 13.0);
        assert_eq!(norm3([0.0; 3]), 0.0);
        assert_eq!(norm3([f64::MAX, f64::MAX, 0.0]), f64::INFINITY);
        assert!(norm3([f64::NAN, 1.0, 1.0]).is_nan());
        assert_eq!(norm3([f64::INFINITY, f64::NAN, 0.0]), f64::INFINITY);
    }

    #[test]
    fn rotation_convention() {
        // Nadir, north-up: image right = east, image down = south, axis = down.
        let r = GimbalPose::nadir(100.0).camera_to_world().unwrap();
        assert_eq!(r, [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
        // Yaw 90 at nadir: image up (−y) points east.
        let r = pose(-90.0, 0.0, 90.0, 100.0).camera_to_world().unwrap();
        assert_eq!([-r[0][1], -r[1][1], -r[2][1]], [1.0, 0.0, 0.0]);
        // Horizontal-ish, yaw 0: the axis is north; positive roll turns right toward down.
        let r = pose(-1e-9, 30.0, 0.0, 100.0).camera_to_world().unwrap();
        assert!((r[1][2] - 1.0).abs() < 1e-12);
        let right = [r[0][0], r[1][0], r[2][0]];
        assert!((right[0] - 30f64.to_radians().cos()).abs() < 1e-12);
        assert!((right[2] + 30f64.to_radians().sin()).abs() < 1e-12);
    }
}
