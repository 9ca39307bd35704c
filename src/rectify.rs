//! Rectification: an oblique drone frame, warped into the satellite tiles' geometry.
//!
//! The gallery is north-up nadir orthophotos; a gimballed camera is neither north-up nor
//! nadir, and the encoder is not rotation- or perspective-invariant enough to bridge that.
//! So before encoding, the frame is resampled into a north-up nadir view of a ground
//! square ([`GroundView`]), assuming flat ground at the gimbal's height above it. The
//! matched point is then the ground point at the image centre, not the drone:
//! [`GroundView::drone_position`] undoes that offset.
//!
//! ## Conventions (shared with the simulator's oblique renderer)
//! - World frame ENU (x east, y north, z up), metres, origin at the drone's nadir ground
//!   point; the ground is the plane z = −`agl_m`.
//! - Camera frame: x image right, y image down, z along the optical axis.
//! - Pixels (u right, v down) in continuous coordinates: pixel (0, 0) covers [0,1)×[0,1),
//!   its centre is (0.5, 0.5); the principal point uses the same coordinates.
//! - Gimbal attitude (DJI), degrees: yaw ψ clockwise from north, pitch θ the elevation of
//!   the optical axis (−90 nadir, must be < 0), roll φ about the optical axis (positive
//!   turns image-right toward image-down). Camera-to-world rotation
//!   `R_cw = Rz(−ψ)·R0·Rx(θ)·Rz(φ)` with `R0` the zero attitude (camera x → east, y → down,
//!   z → north); see [`GimbalPose::camera_to_world`].
//! - Lens: pinhole `fx, fy, cx, cy` plus Brown radial distortion `k1, k2` on normalised
//!   coordinates, `x_d = x_u·(1 + k1·r² + k2·r⁴)`.
//!
//! ## Numerics
//! Everything is `f64`, per-pixel mapping included: the mapping is a homography plus the
//! radial polynomial (~25 operations per output pixel), and `f64` keeps it exact enough
//! that a nadir north-up frame comes back bit for bit. On a Cortex-M4F (single-precision
//! FPU only) that is software floating point, a few thousand cycles per output pixel.
//! Results are the same bytes on every platform: IEEE `f64` operations are correctly
//! rounded everywhere, `libm` is a portable software implementation, and the bilinear
//! weights are fixed point ([`WEIGHT_BITS`]) quantised from the `f64` coordinate with
//! round-half-up.
//!
//! The distortion polynomial is only trusted up to the image corner farthest from the
//! principal point, and must be strictly increasing there (slope ≥ 0.05). Beyond that
//! radius the radial factor is frozen, which keeps the model a bijection everywhere: such
//! points lie outside the image anyway. Undistortion is a safeguarded Newton iteration
//! on the radius (bounded, bracketed), so it converges wherever the model is monotonic.
//!
//! Flat-ground geometry degenerates near the horizon, so every ray used must point at
//! least [`MIN_DEPRESSION_DEG`] below it: the image's whole border (no horizon in view),
//! the image-centre ray, and the rays to the output footprint's corners.

use core::fmt;

use crate::geo::{GeoPoint, LocalFrame, LocalPoint};

/// Every ray used must point at least this far below the horizon, degrees.
pub const MIN_DEPRESSION_DEG: f64 = 1.0;

/// sin(`MIN_DEPRESSION_DEG`).
const SIN_MIN_DEPRESSION: f64 = 0.017_452_406_437_283_51;

/// Largest accepted |k1| and |k2| (real lenses are well below 1).
pub const MAX_DISTORTION_COEFF: f64 = 100.0;

/// The radial map `r ↦ r·(1 + k1 r² + k2 r⁴)` must have at least this slope over the image.
const MIN_RADIAL_SLOPE: f64 = 0.05;

/// Bound on the undistortion iterations (Newton converges in a handful).
const MAX_UNDISTORT_ITERATIONS: u32 = 100;

/// Points sampled along each image edge for the horizon check (corners included).
const EDGE_SAMPLES: u32 = 8;

/// Fractional bits of the bilinear weights: source positions are quantised to 1/1024 px.
pub const WEIGHT_BITS: u32 = 10;

/// A 3×3 matrix, row-major (`m[row][col]`), acting on column vectors.
pub type Mat3 = [[f64; 3]; 3];

/// Why a frame cannot be rectified.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RectifyError {
    /// An angle, height, size, camera parameter or coordinate is NaN or infinite.
    NonFinite,
    /// Zero image size, focal length ≤ 0, field of view outside (0°, 180°), principal
    /// point outside the image, or a lens too extreme to compute with.
    BadCamera,
    /// A camera spec string that is not `hfov:DEG`, `pinhole:fx:fy:cx:cy` or
    /// `pinhole:fx:fy:cx:cy:k1:k2`.
    BadSpec,
    /// Footprint not positive, or an output of 0 px.
    BadFootprint,
    /// Height above ground not positive, or pitch below −90°.
    BadPose,
    /// Pitch ≥ 0: the camera looks at or above the horizon.
    PitchAboveHorizon,
    /// Part of the image is less than [`MIN_DEPRESSION_DEG`] below the horizon.
    HorizonInView,
    /// A ray misses the ground in front of the camera, or meets it less than
    /// [`MIN_DEPRESSION_DEG`] below the horizon (image centre, footprint corner, or the
    /// point asked for).
    GroundNotHit,
    /// Distortion not monotonic over the image, coefficients out of range, or the
    /// undistortion did not converge.
    Distortion,
    /// An output pixel index outside the `out_px`×`out_px` view.
    OutputPixel,
    /// The source frame's size is not the camera's.
    FrameSize,
    /// A pixel buffer's length is not width × height × 3.
    BufferSize,
}

impl fmt::Display for RectifyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RectifyError::NonFinite => "rectification input is NaN or infinite",
            RectifyError::BadCamera => {
                "invalid camera (size, focal length, field of view or principal point)"
            }
            RectifyError::BadSpec => {
                "camera spec must be hfov:DEG, pinhole:fx:fy:cx:cy or pinhole:fx:fy:cx:cy:k1:k2"
            }
            RectifyError::BadFootprint => "footprint must be positive and the output at least 1 px",
            RectifyError::BadPose => {
                "height above ground must be positive and pitch >= -90 degrees"
            }
            RectifyError::PitchAboveHorizon => "gimbal pitch must be below the horizon (< 0)",
            RectifyError::HorizonInView => "the horizon is (nearly) in view",
            RectifyError::GroundNotHit => {
                "ray does not meet the ground in front of the camera, or too close to the horizon"
            }
            RectifyError::Distortion => {
                "lens distortion is not monotonic over the image, or undistortion did not converge"
            }
            RectifyError::OutputPixel => "output pixel outside the view",
            RectifyError::FrameSize => "frame size differs from the camera's",
            RectifyError::BufferSize => "pixel buffer length is not width x height x 3",
        })
    }
}

impl core::error::Error for RectifyError {}

impl crate::Error for RectifyError {
    fn kind(&self) -> crate::ErrorKind {
        match self {
            RectifyError::FrameSize | RectifyError::BufferSize => {
                crate::ErrorKind::DimensionMismatch
            }
            _ => crate::ErrorKind::InvalidInput,
        }
    }
}

/// Pinhole intrinsics with Brown radial distortion.
///
/// Fields are public for convenience; every consumer validates them
/// ([`CameraModel::validate`]), so a hand-built model with bad values gives an error, not
/// a wrong result.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CameraModel {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point u, px (continuous coordinates: `width / 2` is the centre).
    pub cx: f64,
    /// Principal point v, px.
    pub cy: f64,
    /// Radial distortion, r² coefficient.
    pub k1: f64,
    /// Radial distortion, r⁴ coefficient.
    pub k2: f64,
}

impl CameraModel {
    /// A distortion-free pinhole, validated.
    pub fn pinhole(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, RectifyError> {
        let c = CameraModel {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            k1: 0.0,
            k2: 0.0,
        };
        c.validate()?;
        Ok(c)
    }

    /// Square pixels and a centred principal point from the horizontal field of view:
    /// `fx = fy = width/2 / tan(hfov/2)`.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, RectifyError> {
        if !hfov_deg.is_finite() {
            return Err(RectifyError::NonFinite);
        }
        if !(hfov_deg > 0.0 && hfov_deg < 180.0) || width == 0 || height == 0 {
            return Err(RectifyError::BadCamera);
        }
        let f = width as f64 / 2.0 / libm::tan((hfov_deg / 2.0).to_radians());
        Self::pinhole(width, height, f, f, width as f64 / 2.0, height as f64 / 2.0)
    }

    /// The same camera with radial distortion `k1, k2`, validated.
    pub fn with_distortion(self, k1: f64, k2: f64) -> Result<Self, RectifyError> {
        let c = CameraModel { k1, k2, ..self };
        c.validate()?;
        Ok(c)
    }

    /// Parses a camera spec (as in CSV files) for a `width`×`height` frame:
    /// `hfov:DEG`, `pinhole:fx:fy:cx:cy` or `pinhole:fx:fy:cx:cy:k1:k2`.
    pub fn parse_spec(spec: &str, width: u32, height: u32) -> Result<Self, RectifyError> {
        let (kind, rest) = spec.trim().split_once(':').ok_or(RectifyError::BadSpec)?;
        let mut v = [0.0f64; 6];
        let mut n = 0usize;
        for field in rest.split(':') {
            let slot = v.get_mut(n).ok_or(RectifyError::BadSpec)?;
            *slot = field
                .trim()
                .parse::<f64>()
                .map_err(|_| RectifyError::BadSpec)?;
            n += 1;
        }
        match (kind.trim(), n) {
            ("hfov", 1) => Self::from_hfov(width, height, v[0]),
            ("pinhole", 4) => Self::pinhole(width, height, v[0], v[1], v[2], v[3]),
            ("pinhole", 6) => {
                let c = CameraModel {
                    width,
                    height,
                    fx: v[0],
                    fy: v[1],
                    cx: v[2],
                    cy: v[3],
                    k1: v[4],
                    k2: v[5],
                };
                c.validate()?;
                Ok(c)
            }
            _ => Err(RectifyError::BadSpec),
        }
    }

    /// Checks the model: finite values, non-zero size, positive focal lengths, principal
    /// point inside the image, distortion monotonic over the image.
    pub fn validate(&self) -> Result<(), RectifyError> {
        Lens::new(self).map(|_| ())
    }
}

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

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}

fn transpose(a: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[j][i];
        }
    }
    m
}

fn apply(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Euclidean norm without overflow for large components.
fn norm3(v: [f64; 3]) -> f64 {
    libm::hypot(libm::hypot(v[0], v[1]), v[2])
}

/// Whether a world direction points at least [`MIN_DEPRESSION_DEG`] below the horizon.
fn below_horizon(d: [f64; 3]) -> bool {
    let n = norm3(d);
    n.is_finite() && n > 0.0 && -d[2] >= SIN_MIN_DEPRESSION * n
}

/// Radial factor `1 + k1 s + k2 s²` at `s = r²`.
fn radial(k1: f64, k2: f64, s: f64) -> f64 {
    1.0 + k1 * s + k2 * s * s
}

/// Slope of `r ↦ r·radial(r²)`: `1 + 3 k1 s + 5 k2 s²`.
fn radial_slope(k1: f64, k2: f64, s: f64) -> f64 {
    1.0 + 3.0 * k1 * s + 5.0 * k2 * s * s
}

/// The largest r such that the radial map has slope ≥ `MIN_RADIAL_SLOPE` on [0, r]
/// (∞ if it has everywhere).
fn monotonic_end(k1: f64, k2: f64) -> f64 {
    // Smallest s > 0 with 5 k2 s² + 3 k1 s + (1 − G) = 0.
    let (a, b, c) = (5.0 * k2, 3.0 * k1, 1.0 - MIN_RADIAL_SLOPE);
    let s = if a == 0.0 {
        if b < 0.0 {
            c / -b
        } else {
            f64::INFINITY
        }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            f64::INFINITY
        } else {
            // Stable roots q/a and c/q.
            let q = -0.5 * (b + libm::copysign(libm::sqrt(disc), b));
            [q / a, c / q]
                .into_iter()
                .filter(|r| r.is_finite() && *r > 0.0)
                .fold(f64::INFINITY, f64::min)
        }
    };
    libm::sqrt(s)
}

/// Solves `r·radial(r²) = rho` for r in [0, hi], where the map is increasing on [0, hi]
/// and reaches `rho` there: Newton, falling back to bisection when a step leaves the
/// bracket.
fn solve_radius(k1: f64, k2: f64, rho: f64, hi: f64) -> Result<f64, RectifyError> {
    let (mut lo, mut hi) = (0.0f64, hi);
    let mut r = rho.min(hi);
    for _ in 0..MAX_UNDISTORT_ITERATIONS {
        let s = r * r;
        let err = r * radial(k1, k2, s) - rho;
        if err == 0.0 {
            return Ok(r);
        }
        if err > 0.0 {
            hi = r;
        } else {
            lo = r;
        }
        let mut next = r - err / radial_slope(k1, k2, s);
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if libm::fabs(next - r) <= 4.0 * f64::EPSILON * next || hi - lo <= f64::EPSILON * hi {
            return Ok(next);
        }
        r = next;
    }
    Err(RectifyError::Distortion)
}

/// A validated camera with its distortion plan.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
struct Lens {
    cam: CameraModel,
    /// Undistorted normalised radius of the image corner farthest from the principal
    /// point: the polynomial is used up to here, the factor is frozen beyond.
    r_valid: f64,
    /// Radial factor at `r_valid`.
    f_valid: f64,
    /// Distorted radius at `r_valid`.
    rho_valid: f64,
}

impl Lens {
    fn new(cam: &CameraModel) -> Result<Self, RectifyError> {
        let c = *cam;
        if ![c.fx, c.fy, c.cx, c.cy, c.k1, c.k2]
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(RectifyError::NonFinite);
        }
        let (w, h) = (c.width as f64, c.height as f64);
        if c.width == 0 || c.height == 0 || c.fx <= 0.0 || c.fy <= 0.0 {
            return Err(RectifyError::BadCamera);
        }
        if !(0.0..=w).contains(&c.cx) || !(0.0..=h).contains(&c.cy) {
            return Err(RectifyError::BadCamera);
        }
        if libm::fabs(c.k1) > MAX_DISTORTION_COEFF || libm::fabs(c.k2) > MAX_DISTORTION_COEFF {
            return Err(RectifyError::Distortion);
        }
        let rho_max = libm::hypot(c.cx.max(w - c.cx) / c.fx, c.cy.max(h - c.cy) / c.fy);
        if !(rho_max.is_finite() && rho_max > 0.0) {
            return Err(RectifyError::BadCamera);
        }
        let r_valid = if c.k1 == 0.0 && c.k2 == 0.0 {
            rho_max
        } else {
            // On [0, r*] the slope is ≥ G, so the map reaches rho_max by rho_max / G.
            let hi = monotonic_end(c.k1, c.k2).min(rho_max / MIN_RADIAL_SLOPE);
            let reach = hi * radial(c.k1, c.k2, hi * hi);
            if reach.is_nan() || reach < rho_max {
                return Err(RectifyError::Distortion);
            }
            solve_radius(c.k1, c.k2, rho_max, hi)?
        };
        let f_valid = radial(c.k1, c.k2, r_valid * r_valid);
        let rho_valid = r_valid * f_valid;
        if !(r_valid.is_finite() && f_valid > 0.0 && rho_valid.is_finite() && rho_valid > 0.0) {
            return Err(RectifyError::Distortion);
        }
        Ok(Lens {
            cam: c,
            r_valid,
            f_valid,
            rho_valid,
        })
    }

    fn has_distortion(&self) -> bool {
        self.cam.k1 != 0.0 || self.cam.k2 != 0.0
    }

    /// Undistorted normalised coordinates → pixel.
    fn project(&self, xu: f64, yu: f64) -> (f64, f64) {
        let (xd, yd) = if self.has_distortion() {
            let s = xu * xu + yu * yu;
            let f = if s <= self.r_valid * self.r_valid {
                radial(self.cam.k1, self.cam.k2, s)
            } else {
                self.f_valid
            };
            (xu * f, yu * f)
        } else {
            (xu, yu)
        };
        (
            self.cam.cx + self.cam.fx * xd,
            self.cam.cy + self.cam.fy * yd,
        )
    }

    /// Pixel → undistorted normalised coordinates.
    fn unproject(&self, u: f64, v: f64) -> Result<(f64, f64), RectifyError> {
        let xd = (u - self.cam.cx) / self.cam.fx;
        let yd = (v - self.cam.cy) / self.cam.fy;
        if !(xd.is_finite() && yd.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        if !self.has_distortion() {
            return Ok((xd, yd));
        }
        let rho = libm::hypot(xd, yd);
        if !rho.is_finite() {
            return Err(RectifyError::NonFinite);
        }
        if rho == 0.0 {
            return Ok((xd, yd));
        }
        let r = if rho >= self.rho_valid {
            rho / self.f_valid
        } else {
            let hi = self.r_valid.min(rho / MIN_RADIAL_SLOPE);
            solve_radius(self.cam.k1, self.cam.k2, rho, hi)?
        };
        let k = r / rho;
        Ok((xd * k, yd * k))
    }
}

/// The rectification plan for one frame: a north-up nadir view, `out_px`×`out_px`, of a
/// `footprint_m`×`footprint_m` ground square centred on the ground point seen at the
/// principal point.
///
/// Output pixel (i, j)'s centre is the ground point, relative to that centre point,
/// east = (i + 0.5 − out_px/2)·footprint_m/out_px, north = −(j + 0.5 − out_px/2)·footprint_m/out_px.
/// Ground coordinates in the methods are metres east/north of the drone's nadir point.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GroundView {
    lens: Lens,
    pose: GimbalPose,
    /// Camera-to-world rotation.
    rot: Mat3,
    /// World-to-camera rotation (the transpose).
    rot_t: Mat3,
    /// Image-centre ground point, metres east/north of the nadir point.
    centre: (f64, f64),
    footprint_m: f64,
    out_px: u32,
    /// Output pixel (i, j, 1) → camera-frame vector towards its ground point.
    out_to_cam: Mat3,
}

impl GroundView {
    /// Plans the rectification of frames from `camera` at `pose` into an `out_px`×`out_px`
    /// view of a `footprint_m` ground square.
    ///
    /// Fails on an invalid pose, camera or size, when any point of the image border is
    /// less than [`MIN_DEPRESSION_DEG`] below the horizon ([`RectifyError::HorizonInView`]),
    /// or when the image-centre ray or a footprint corner does not meet the ground in
    /// front of the camera that far below the horizon ([`RectifyError::GroundNotHit`]).
    pub fn new(
        camera: &CameraModel,
        pose: &GimbalPose,
        footprint_m: f64,
        out_px: u32,
    ) -> Result<Self, RectifyError> {
        let rot = pose.camera_to_world()?;
        if !footprint_m.is_finite() {
            return Err(RectifyError::NonFinite);
        }
        if footprint_m <= 0.0 || out_px == 0 {
            return Err(RectifyError::BadFootprint);
        }
        let lens = Lens::new(camera)?;
        let mut view = GroundView {
            lens,
            pose: *pose,
            rot,
            rot_t: transpose(&rot),
            centre: (0.0, 0.0),
            footprint_m,
            out_px,
            out_to_cam: [[0.0; 3]; 3],
        };

        // No part of the image border may be near or above the horizon.
        let (w, h) = (camera.width as f64, camera.height as f64);
        let n = EDGE_SAMPLES as f64;
        for k in 0..EDGE_SAMPLES {
            let t = k as f64 / n;
            for (u, v) in [
                (w * t, 0.0),
                (w, h * t),
                (w * (1.0 - t), h),
                (0.0, h * (1.0 - t)),
            ] {
                let (xu, yu) = view.lens.unproject(u, v)?;
                if !below_horizon(apply(&rot, [xu, yu, 1.0])) {
                    return Err(RectifyError::HorizonInView);
                }
            }
        }

        // The principal point's ray (the optical axis) fixes the footprint's centre.
        view.centre = view.ground_of_ray([rot[0][2], rot[1][2], rot[2][2]])?;

        // The footprint's corners must be in front of the camera, well below the horizon.
        // The region of valid ground points is convex, so the whole square then is.
        let half = footprint_m / 2.0;
        for (de, dn) in [(-half, -half), (half, -half), (-half, half), (half, half)] {
            view.pixel_of_ground(view.centre.0 + de, view.centre.1 + dn)
                .map_err(|_| RectifyError::GroundNotHit)?;
        }

        // Output pixel (i, j) → world point: an affine map, then the rotation.
        let s = footprint_m / out_px as f64;
        let o = 0.5 - out_px as f64 / 2.0;
        let to_world = [
            [s, 0.0, view.centre.0 + o * s],
            [0.0, -s, view.centre.1 - o * s],
            [0.0, 0.0, -pose.agl_m],
        ];
        view.out_to_cam = mul(&view.rot_t, &to_world);

        let last = out_px - 1;
        for (i, j) in [(0, 0), (last, 0), (0, last), (last, last)] {
            view.source_of_output(i, j)?;
        }
        Ok(view)
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.lens.cam
    }

    /// The pose.
    pub fn pose(&self) -> &GimbalPose {
        &self.pose
    }

    /// Side of the output view, px.
    pub fn out_px(&self) -> u32 {
        self.out_px
    }

    /// Side of the ground footprint, metres.
    pub fn footprint_m(&self) -> f64 {
        self.footprint_m
    }

    /// Ground size of one output pixel, metres.
    pub fn metres_per_px(&self) -> f64 {
        self.footprint_m / self.out_px as f64
    }

    /// Where the image-centre ground point (the footprint's centre) lies relative to the
    /// drone's nadir point: (east, north), metres.
    pub fn centre_offset_m(&self) -> (f64, f64) {
        self.centre
    }

    /// The drone's own position from the geographic position of the footprint's centre
    /// (e.g. a localization fix on the rectified view): the matched point minus
    /// [`centre_offset_m`](Self::centre_offset_m), in the equirectangular
    /// [`LocalFrame`] about the matched point.
    pub fn drone_position(&self, matched: GeoPoint) -> GeoPoint {
        LocalFrame::new(matched).to_geo(LocalPoint {
            east_m: -self.centre.0,
            north_m: -self.centre.1,
        })
    }

    /// Ground point (metres east/north of the nadir point) → source pixel (continuous
    /// coordinates, distortion applied; may lie outside the image).
    pub fn pixel_of_ground(&self, east_m: f64, north_m: f64) -> Result<(f64, f64), RectifyError> {
        if !(east_m.is_finite() && north_m.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        let p = [east_m, north_m, -self.pose.agl_m];
        if !below_horizon(p) {
            return Err(RectifyError::GroundNotHit);
        }
        self.pixel_of_camera(apply(&self.rot_t, p))
    }

    /// Source pixel → the ground point its ray meets (metres east/north of the nadir point).
    pub fn ground_of_pixel(&self, u: f64, v: f64) -> Result<(f64, f64), RectifyError> {
        if !(u.is_finite() && v.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        let (xu, yu) = self.lens.unproject(u, v)?;
        self.ground_of_ray(apply(&self.rot, [xu, yu, 1.0]))
    }

    /// Output pixel (i, j)'s centre → its ground point (metres east/north of the nadir point).
    pub fn ground_of_output(&self, i: u32, j: u32) -> Result<(f64, f64), RectifyError> {
        if i >= self.out_px || j >= self.out_px {
            return Err(RectifyError::OutputPixel);
        }
        let s = self.metres_per_px();
        let o = 0.5 - self.out_px as f64 / 2.0;
        Ok((
            self.centre.0 + (i as f64 + o) * s,
            self.centre.1 - (j as f64 + o) * s,
        ))
    }

    /// Output pixel (i, j)'s centre → source pixel (continuous coordinates; may lie
    /// outside the image). Finite for every pixel of the view.
    pub fn source_of_output(&self, i: u32, j: u32) -> Result<(f64, f64), RectifyError> {
        if i >= self.out_px || j >= self.out_px {
            return Err(RectifyError::OutputPixel);
        }
        self.pixel_of_camera(apply(&self.out_to_cam, [i as f64, j as f64, 1.0]))
    }

    /// Warps an interleaved RGB8 frame (`src_w`×`src_h`, the camera's size) into the
    /// `out_px`×`out_px` RGB8 view `dst`.
    ///
    /// Bilinear interpolation between pixel centres with [`WEIGHT_BITS`]-bit fixed-point
    /// weights, rounded half up. Border rule: a source position inside the image
    /// rectangle [0, width]×[0, height] is sampled with its neighbours clamped to the
    /// image (edge pixels replicate out to the image's edge); a position outside it is
    /// black (0, 0, 0).
    pub fn warp_rgb8(
        &self,
        src: &[u8],
        src_w: u32,
        src_h: u32,
        dst: &mut [u8],
    ) -> Result<(), RectifyError> {
        if src_w != self.lens.cam.width || src_h != self.lens.cam.height {
            return Err(RectifyError::FrameSize);
        }
        let src_len = (src_w as usize)
            .checked_mul(src_h as usize)
            .and_then(|n| n.checked_mul(3));
        let n = self.out_px as usize;
        let dst_len = n.checked_mul(n).and_then(|m| m.checked_mul(3));
        if src_len != Some(src.len()) || dst_len != Some(dst.len()) {
            return Err(RectifyError::BufferSize);
        }
        for (k, out) in dst.chunks_exact_mut(3).enumerate() {
            let (i, j) = ((k % n) as u32, (k / n) as u32);
            let rgb = match self.source_of_output(i, j) {
                Ok((x, y)) => sample_rgb8(src, src_w, src_h, x, y),
                Err(_) => [0; 3],
            };
            out.copy_from_slice(&rgb);
        }
        Ok(())
    }

    /// Camera-frame vector → pixel; the point must be in front of the camera.
    fn pixel_of_camera(&self, c: [f64; 3]) -> Result<(f64, f64), RectifyError> {
        if !(c[2] > 0.0 && c[2] >= 1e-12 * norm3(c)) {
            return Err(RectifyError::GroundNotHit);
        }
        let (u, v) = self.lens.project(c[0] / c[2], c[1] / c[2]);
        if !(u.is_finite() && v.is_finite()) {
            return Err(RectifyError::GroundNotHit);
        }
        Ok((u, v))
    }

    /// World direction from the camera → ground point (east, north).
    fn ground_of_ray(&self, d: [f64; 3]) -> Result<(f64, f64), RectifyError> {
        if !below_horizon(d) {
            return Err(RectifyError::GroundNotHit);
        }
        let t = self.pose.agl_m / -d[2];
        let (e, n) = (t * d[0], t * d[1]);
        if !(e.is_finite() && n.is_finite()) {
            return Err(RectifyError::GroundNotHit);
        }
        Ok((e, n))
    }
}

/// Bilinear RGB8 sample at continuous position (x, y); see [`GroundView::warp_rgb8`].
/// `src` holds exactly `w`×`h`×3 bytes (checked by the caller; out-of-range reads give
/// black rather than a panic).
fn sample_rgb8(src: &[u8], w: u32, h: u32, x: f64, y: f64) -> [u8; 3] {
    if !(x >= 0.0 && x <= w as f64 && y >= 0.0 && y <= h as f64) {
        return [0; 3];
    }
    const ONE: i64 = 1 << WEIGHT_BITS;
    let scale = ONE as f64;
    // Quantise, round half up, then move to pixel-centre coordinates (−0.5 px).
    let qx = libm::floor(x * scale + 0.5) as i64 - ONE / 2;
    let qy = libm::floor(y * scale + 0.5) as i64 - ONE / 2;
    let (x0, y0) = (qx >> WEIGHT_BITS, qy >> WEIGHT_BITS);
    let (wx, wy) = ((qx & (ONE - 1)) as u32, (qy & (ONE - 1)) as u32);
    let (wmax, hmax) = (w as i64 - 1, h as i64 - 1);
    let xs = [x0.clamp(0, wmax) as usize, (x0 + 1).clamp(0, wmax) as usize];
    let ys = [y0.clamp(0, hmax) as usize, (y0 + 1).clamp(0, hmax) as usize];
    let one = ONE as u32;
    let weights = [
        (one - wx) * (one - wy),
        wx * (one - wy),
        (one - wx) * wy,
        wx * wy,
    ];
    let corners = [
        (xs[0], ys[0]),
        (xs[1], ys[0]),
        (xs[0], ys[1]),
        (xs[1], ys[1]),
    ];
    let mut acc = [0u32; 3];
    for ((cx, cy), wgt) in corners.into_iter().zip(weights) {
        let at = (cy * w as usize + cx) * 3;
        let Some(px) = src.get(at..at + 3) else {
            return [0; 3];
        };
        for (a, &p) in acc.iter_mut().zip(px) {
            *a += p as u32 * wgt;
        }
    }
    let half = 1u32 << (2 * WEIGHT_BITS - 1);
    acc.map(|a| ((a + half) >> (2 * WEIGHT_BITS)) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::haversine_m;

    fn cam() -> CameraModel {
        CameraModel::from_hfov(640, 480, 60.0).unwrap()
    }

    fn cam_distorted() -> CameraModel {
        CameraModel::pinhole(640, 480, 550.0, 545.0, 322.5, 238.0)
            .unwrap()
            .with_distortion(-0.12, 0.03)
            .unwrap()
    }

    fn pose(pitch: f64, roll: f64, yaw: f64, agl: f64) -> GimbalPose {
        GimbalPose {
            pitch_deg: pitch,
            roll_deg: roll,
            yaw_deg: yaw,
            agl_m: agl,
        }
    }

    #[test]
    fn sin_min_depression_constant() {
        let s = libm::sin(MIN_DEPRESSION_DEG.to_radians());
        assert!((s - SIN_MIN_DEPRESSION).abs() < 1e-17);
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

    #[test]
    fn nadir_axes_on_a_non_square_frame() {
        let c = cam();
        let v = GroundView::new(&c, &GimbalPose::nadir(100.0), 50.0, 64).unwrap();
        assert_eq!(v.centre_offset_m(), (0.0, 0.0));
        let (e, n) = v.ground_of_pixel(c.cx + 100.0, c.cy).unwrap();
        assert!((e - 100.0 * 100.0 / c.fx).abs() < 1e-9 && n.abs() < 1e-9);
        let (e, n) = v.ground_of_pixel(c.cx, c.cy + 100.0).unwrap();
        assert!(e.abs() < 1e-9 && (n + 100.0 * 100.0 / c.fy).abs() < 1e-9);
    }

    #[test]
    #[cfg_attr(miri, ignore = "40 s under Miri; safe code, covered natively")]
    fn nadir_identity_mapping() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 120.0;
        let footprint = 64.0 * agl / c.fx;
        for out in [64u32, 32, 16, 7] {
            let v = GroundView::new(&c, &GimbalPose::nadir(agl), footprint, out).unwrap();
            let scale = 64.0 / out as f64;
            for j in 0..out {
                for i in 0..out {
                    let (x, y) = v.source_of_output(i, j).unwrap();
                    assert!((x - (i as f64 + 0.5) * scale).abs() < 1e-9, "{i} {j} {x}");
                    assert!((y - (j as f64 + 0.5) * scale).abs() < 1e-9, "{i} {j} {y}");
                }
            }
        }
    }

    #[test]
    #[cfg_attr(miri, ignore = "75 s under Miri; safe code, covered natively")]
    fn nadir_identity_warp_is_bit_exact() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 80.0;
        let v = GroundView::new(&c, &GimbalPose::nadir(agl), 64.0 * agl / c.fx, 64).unwrap();
        let mut seed = 0x1234_5678u32;
        let src: Vec<u8> = (0..64 * 64 * 3)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (seed >> 24) as u8
            })
            .collect();
        let mut dst = vec![0u8; 64 * 64 * 3];
        v.warp_rgb8(&src, 64, 64, &mut dst).unwrap();
        assert_eq!(src, dst);
    }

    #[test]
    #[cfg_attr(miri, ignore = "70 s under Miri; safe code, covered natively")]
    fn yaw_90_top_centre_goes_right() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 100.0;
        let v = GroundView::new(&c, &pose(-90.0, 0.0, 90.0, agl), 64.0 * agl / c.fx, 64).unwrap();
        // A white pixel at the top centre of the frame (image up = east) ...
        let mut src = vec![0u8; 64 * 64 * 3];
        let at = (3 * 64 + 31) * 3;
        src[at..at + 3].copy_from_slice(&[255, 128, 7]);
        let mut dst = vec![0u8; 64 * 64 * 3];
        v.warp_rgb8(&src, 64, 64, &mut dst).unwrap();
        // ... lands at the right centre of the north-up view, and nowhere else.
        let mut expected = vec![0u8; 64 * 64 * 3];
        let at = (31 * 64 + 60) * 3;
        expected[at..at + 3].copy_from_slice(&[255, 128, 7]);
        assert_eq!(dst, expected);
    }

    #[test]
    fn oblique_45_centre_offset_along_heading() {
        for (yaw, e, n) in [
            (0.0, 0.0, 1.0),
            (90.0, 1.0, 0.0),
            (180.0, 0.0, -1.0),
            (-90.0, -1.0, 0.0),
        ] {
            let v = GroundView::new(&cam(), &pose(-45.0, 7.0, yaw, 100.0), 40.0, 32).unwrap();
            let (oe, on) = v.centre_offset_m();
            assert!(
                (oe - 100.0 * e).abs() < 1e-9 && (on - 100.0 * n).abs() < 1e-9,
                "{yaw}: {oe} {on}"
            );
        }
        let v = GroundView::new(&cam(), &pose(-60.0, 0.0, 0.0, 100.0), 40.0, 32).unwrap();
        let (_, on) = v.centre_offset_m();
        assert!((on - 100.0 / 60f64.to_radians().tan()).abs() < 1e-9);
        // The centre output pixels straddle the centre point.
        let (ge, gn) = v.ground_of_output(16, 16).unwrap();
        assert!((ge - 40.0 / 64.0).abs() < 1e-9 && (gn - on + 40.0 / 64.0).abs() < 1e-9);
    }

    #[test]
    fn drone_position_undoes_the_offset() {
        let matched = GeoPoint::from_degrees(30.32, 120.36).unwrap();
        let v = GroundView::new(&cam(), &GimbalPose::nadir(100.0), 50.0, 32).unwrap();
        assert_eq!(v.drone_position(matched), matched);
        let v = GroundView::new(&cam(), &pose(-45.0, 0.0, 0.0, 100.0), 50.0, 32).unwrap();
        let drone = v.drone_position(matched);
        assert!((haversine_m(drone, matched) - 100.0).abs() < 0.05);
        assert!(drone.lat_e7() < matched.lat_e7());
        assert!((drone.lon_e7() - matched.lon_e7()).abs() <= 1);
    }

    #[test]
    fn errors() {
        let c = cam();
        let new = |p: GimbalPose, fp: f64, out: u32| GroundView::new(&c, &p, fp, out);
        assert_eq!(
            new(pose(0.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::PitchAboveHorizon)
        );
        assert_eq!(
            new(pose(10.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::PitchAboveHorizon)
        );
        assert_eq!(
            new(pose(-91.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-90.0, 0.0, 0.0, 0.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-90.0, 0.0, 0.0, -5.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-5.0, 0.0, 0.0, 100.0), 200.0, 64),
            Err(RectifyError::HorizonInView)
        );
        // 60° vertical FOV 4:3 (±23.4° vertically, ±30° horizontally): at pitch −30 the top
        // edge is 6.6° below the horizon; at −24 only 0.6°; rolled 90°, the side edge is at it.
        assert!(new(pose(-30.0, 0.0, 0.0, 100.0), 50.0, 32).is_ok());
        assert_eq!(
            new(pose(-24.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::HorizonInView)
        );
        assert_eq!(
            new(pose(-30.0, 90.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::HorizonInView)
        );
        // Footprint corners 14 km away at 100 m: within 1° of the horizon.
        assert_eq!(
            new(pose(-45.0, 0.0, 0.0, 100.0), 20_000.0, 64),
            Err(RectifyError::GroundNotHit)
        );
        // Sizes.
        assert_eq!(
            new(GimbalPose::nadir(100.0), 0.0, 32),
            Err(RectifyError::BadFootprint)
        );
        assert_eq!(
            new(GimbalPose::nadir(100.0), -1.0, 32),
            Err(RectifyError::BadFootprint)
        );
        assert_eq!(
            new(GimbalPose::nadir(100.0), 50.0, 0),
            Err(RectifyError::BadFootprint)
        );
        for (w, h) in [(0, 480), (640, 0)] {
            let bad = CameraModel {
                width: w,
                height: h,
                ..c
            };
            assert_eq!(
                GroundView::new(&bad, &GimbalPose::nadir(100.0), 50.0, 32),
                Err(RectifyError::BadCamera)
            );
        }
        for bad in [
            CameraModel { fx: 0.0, ..c },
            CameraModel { fy: -1.0, ..c },
            CameraModel { cx: -0.5, ..c },
            CameraModel { cy: 481.0, ..c },
        ] {
            assert_eq!(bad.validate(), Err(RectifyError::BadCamera));
        }
        // Distortion: folds back inside the image, or absurd coefficients.
        assert_eq!(c.with_distortion(-0.6, 0.0), Err(RectifyError::Distortion));
        assert_eq!(c.with_distortion(200.0, 0.0), Err(RectifyError::Distortion));
        assert_eq!(c.with_distortion(0.0, -1.0), Err(RectifyError::Distortion));
        assert!(c.with_distortion(0.5, 0.5).is_ok());
        // Points.
        let v = new(pose(-45.0, 0.0, 0.0, 100.0), 50.0, 32).unwrap();
        assert_eq!(
            v.ground_of_pixel(320.0, -1e4),
            Err(RectifyError::GroundNotHit)
        );
        assert_eq!(
            v.pixel_of_ground(0.0, -200.0),
            Err(RectifyError::GroundNotHit)
        );
        assert_eq!(
            v.pixel_of_ground(f64::NAN, 0.0),
            Err(RectifyError::NonFinite)
        );
        assert_eq!(
            v.ground_of_pixel(0.0, f64::INFINITY),
            Err(RectifyError::NonFinite)
        );
        assert_eq!(v.source_of_output(32, 0), Err(RectifyError::OutputPixel));
        assert_eq!(v.ground_of_output(0, 32), Err(RectifyError::OutputPixel));
    }

    #[test]
    fn non_finite_fields() {
        let c = cam_distorted();
        let p = pose(-60.0, 3.0, 20.0, 100.0);
        assert!(GroundView::new(&c, &p, 50.0, 32).is_ok());
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let cams = [
                CameraModel { fx: x, ..c },
                CameraModel { fy: x, ..c },
                CameraModel { cx: x, ..c },
                CameraModel { cy: x, ..c },
                CameraModel { k1: x, ..c },
                CameraModel { k2: x, ..c },
            ];
            for bad in cams {
                assert_eq!(
                    GroundView::new(&bad, &p, 50.0, 32),
                    Err(RectifyError::NonFinite)
                );
            }
            let poses = [
                GimbalPose { pitch_deg: x, ..p },
                GimbalPose { roll_deg: x, ..p },
                GimbalPose { yaw_deg: x, ..p },
                GimbalPose { agl_m: x, ..p },
            ];
            for bad in poses {
                assert_eq!(
                    GroundView::new(&c, &bad, 50.0, 32),
                    Err(RectifyError::NonFinite)
                );
            }
            assert_eq!(GroundView::new(&c, &p, x, 32), Err(RectifyError::NonFinite));
            assert_eq!(
                CameraModel::from_hfov(640, 480, x),
                Err(RectifyError::NonFinite)
            );
        }
    }

    #[test]
    fn buffer_checks() {
        let c = CameraModel::from_hfov(8, 6, 60.0).unwrap();
        let v = GroundView::new(&c, &GimbalPose::nadir(50.0), 20.0, 4).unwrap();
        let src = vec![0u8; 8 * 6 * 3];
        let mut dst = vec![0u8; 4 * 4 * 3];
        assert_eq!(v.warp_rgb8(&src, 8, 6, &mut dst), Ok(()));
        assert_eq!(
            v.warp_rgb8(&src[1..], 8, 6, &mut dst),
            Err(RectifyError::BufferSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 8, 6, &mut dst[3..]),
            Err(RectifyError::BufferSize)
        );
        let mut big = vec![0u8; 4 * 4 * 3 + 3];
        assert_eq!(
            v.warp_rgb8(&src, 8, 6, &mut big),
            Err(RectifyError::BufferSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 6, 8, &mut dst),
            Err(RectifyError::FrameSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 8, 5, &mut dst),
            Err(RectifyError::FrameSize)
        );
        use crate::Error;
        assert_eq!(
            RectifyError::BufferSize.kind(),
            crate::ErrorKind::DimensionMismatch
        );
        assert_eq!(
            RectifyError::FrameSize.kind(),
            crate::ErrorKind::DimensionMismatch
        );
        assert_eq!(
            RectifyError::HorizonInView.kind(),
            crate::ErrorKind::InvalidInput
        );
    }

    #[test]
    fn border_rule() {
        // Footprint 1.5 times the frame's own on 8 px: output i samples source
        // x = 2 + 0.75·(i − 3.5), so i = 0 and 7 fall outside the image.
        let c = CameraModel::from_hfov(4, 4, 70.0).unwrap();
        let v = GroundView::new(&c, &GimbalPose::nadir(10.0), 1.5 * 4.0 * 10.0 / c.fx, 8).unwrap();
        let src: Vec<u8> = (0..4 * 4 * 3).map(|k| 10 + 5 * k as u8).collect();
        let mut dst = vec![1u8; 8 * 8 * 3];
        v.warp_rgb8(&src, 4, 4, &mut dst).unwrap();
        let px = |i: usize, j: usize| &dst[(j * 8 + i) * 3..(j * 8 + i) * 3 + 3];
        let sp = |i: usize, j: usize| &src[(j * 4 + i) * 3..(j * 4 + i) * 3 + 3];
        assert_eq!(px(0, 0), [0, 0, 0]);
        assert_eq!(px(7, 3), [0, 0, 0]);
        assert_eq!(px(3, 0), [0, 0, 0]);
        // (0.125, 0.125) and (3.875, 3.875): inside the image, outside the centres'
        // square: the edge pixel replicates.
        assert_eq!(px(1, 1), sp(0, 0));
        assert_eq!(px(6, 6), sp(3, 3));
        assert_eq!(px(6, 1), sp(3, 0));
        // (0.875, 0.875): 3/8 of the way from pixel centre 0 to 1 in both directions.
        let expect: Vec<u8> = (0..3)
            .map(|ch| {
                let p = |x: usize, y: usize| src[(y * 4 + x) * 3 + ch] as f64;
                let val = 0.390625 * p(0, 0) + 0.234375 * (p(1, 0) + p(0, 1)) + 0.140625 * p(1, 1);
                libm::floor(val + 0.5) as u8
            })
            .collect();
        assert_eq!(px(2, 2), &expect[..]);
    }

    #[test]
    fn parse_spec_cases() {
        let c = CameraModel::parse_spec("hfov:70", 640, 480).unwrap();
        assert_eq!(c, CameraModel::from_hfov(640, 480, 70.0).unwrap());
        assert!((c.fx - 320.0 / 35f64.to_radians().tan()).abs() < 1e-9);
        assert_eq!((c.cx, c.cy, c.k1, c.k2), (320.0, 240.0, 0.0, 0.0));
        assert_eq!(CameraModel::parse_spec(" hfov : 70 ", 640, 480), Ok(c));
        let c = CameraModel::parse_spec("pinhole:500:510:321.5:239", 640, 480).unwrap();
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy, c.k1, c.k2),
            (500.0, 510.0, 321.5, 239.0, 0.0, 0.0)
        );
        let c = CameraModel::parse_spec("pinhole:500:500:320:240:-0.1:0.01", 640, 480).unwrap();
        assert_eq!((c.k1, c.k2), (-0.1, 0.01));
        let bad = [
            ("", RectifyError::BadSpec),
            ("hfov", RectifyError::BadSpec),
            ("hfov:", RectifyError::BadSpec),
            ("hfov:abc", RectifyError::BadSpec),
            ("hfov:70:1", RectifyError::BadSpec),
            ("HFOV:70", RectifyError::BadSpec),
            ("fisheye:70", RectifyError::BadSpec),
            ("pinhole:500:500:320", RectifyError::BadSpec),
            ("pinhole:500:500:320:240:0.1", RectifyError::BadSpec),
            ("pinhole:500:500:320:240:0.1:0.1:0.1", RectifyError::BadSpec),
            ("pinhole:500::320:240", RectifyError::BadSpec),
            ("hfov:0", RectifyError::BadCamera),
            ("hfov:180", RectifyError::BadCamera),
            ("hfov:-30", RectifyError::BadCamera),
            ("hfov:nan", RectifyError::NonFinite),
            ("hfov:inf", RectifyError::NonFinite),
            ("pinhole:0:500:320:240", RectifyError::BadCamera),
            ("pinhole:500:500:700:240", RectifyError::BadCamera),
            ("pinhole:NaN:500:320:240", RectifyError::NonFinite),
            ("pinhole:500:500:320:240:-0.9:0", RectifyError::Distortion),
        ];
        for (spec, err) in bad {
            assert_eq!(
                CameraModel::parse_spec(spec, 640, 480),
                Err(err),
                "{spec:?}"
            );
        }
        assert_eq!(
            CameraModel::parse_spec("hfov:70", 0, 480),
            Err(RectifyError::BadCamera)
        );
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        fn camera(distorted: bool) -> CameraModel {
            if distorted {
                cam_distorted()
            } else {
                cam()
            }
        }

        fn wild() -> impl Strategy<Value = f64> {
            prop_oneof![
                any::<f64>(),
                -1e3..1e3f64,
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(f64::NEG_INFINITY),
                Just(0.0),
                Just(1e308),
                Just(-1e-308),
            ]
        }

        /// Mostly a plausible value in `range`, sometimes anything.
        fn mostly(range: core::ops::Range<f64>) -> impl Strategy<Value = f64> {
            prop_oneof![9 => range, 1 => wild()]
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 1024 }))]

            #[test]
            fn pixel_ground_pixel(
                pitch in -90.0..-40.0f64, yaw in -360.0..360.0f64, roll in -10.0..10.0f64,
                agl in 50.0..300.0f64, u in 0.0..640.0f64, v in 0.0..480.0f64, distorted: bool,
            ) {
                let view = GroundView::new(&camera(distorted), &pose(pitch, roll, yaw, agl), 30.0, 16).unwrap();
                let (e, n) = view.ground_of_pixel(u, v).unwrap();
                let (u2, v2) = view.pixel_of_ground(e, n).unwrap();
                prop_assert!((u2 - u).abs() < 1e-6 && (v2 - v).abs() < 1e-6, "{u} {v} -> {u2} {v2}");
            }

            #[test]
            fn ground_pixel_ground(
                pitch in -90.0..-40.0f64, yaw in -360.0..360.0f64, roll in -10.0..10.0f64,
                agl in 50.0..300.0f64, de in -0.6..0.6f64, dn in -0.6..0.6f64, distorted: bool,
            ) {
                let view = GroundView::new(&camera(distorted), &pose(pitch, roll, yaw, agl), 30.0, 16).unwrap();
                let (ce, cn) = view.centre_offset_m();
                let (e, n) = (ce + de * agl, cn + dn * agl);
                let (u, v) = view.pixel_of_ground(e, n).unwrap();
                let (e2, n2) = view.ground_of_pixel(u, v).unwrap();
                prop_assert!((e2 - e).abs() < 1e-6 && (n2 - n).abs() < 1e-6, "{e} {n} -> {e2} {n2}");
            }

            #[test]
            fn never_panics(
                pitch in mostly(-90.0..-50.0), roll in mostly(-20.0..20.0), yaw in wild(),
                agl in mostly(1.0..500.0), fx in mostly(5.0..60.0), fy in mostly(5.0..60.0),
                cx in mostly(0.0..4.0), cy in mostly(0.0..4.0), k1 in mostly(-0.5..0.5),
                k2 in mostly(-0.5..0.5), footprint in mostly(0.1..500.0),
                w in 0u32..10, h in 0u32..10, out in 0u32..10,
                probe in (wild(), wild()),
            ) {
                let c = CameraModel { width: w, height: h, fx, fy, cx, cy, k1, k2 };
                let p = pose(pitch, roll, yaw, agl);
                let _ = CameraModel::parse_spec("pinhole:1:1:1:1", w, h);
                if let Ok(view) = GroundView::new(&c, &p, footprint, out) {
                    let last = out - 1;
                    for (i, j) in [(0, 0), (last, 0), (0, last), (last, last)] {
                        let (x, y) = view.source_of_output(i, j).unwrap();
                        prop_assert!(x.is_finite() && y.is_finite());
                    }
                    let src = vec![200u8; (w * h * 3) as usize];
                    let mut dst = vec![0u8; (out * out * 3) as usize];
                    prop_assert!(view.warp_rgb8(&src, w, h, &mut dst).is_ok());
                    let probes = [view.ground_of_pixel(probe.0, probe.1), view.pixel_of_ground(probe.0, probe.1)];
                    for (a, b) in probes.into_iter().flatten() {
                        prop_assert!(a.is_finite() && b.is_finite());
                    }
                    let (oe, on) = view.centre_offset_m();
                    prop_assert!(oe.is_finite() && on.is_finite());
                }
            }

            #[test]
            fn plausible_poses_never_panic(
                pitch in -100.0..5.0f64, roll in -200.0..200.0f64, yaw in wild(),
                agl in -10.0..1e6f64, hfov in -10.0..200.0f64, k1 in -2.0..2.0f64,
                k2 in -2.0..2.0f64, footprint in -10.0..1e5f64, out in 0u32..12,
                w in 1u32..12, h in 1u32..12,
            ) {
                let Ok(c) = CameraModel::from_hfov(w, h, hfov) else { return Ok(()) };
                let c = CameraModel { k1, k2, ..c };
                if let Ok(view) = GroundView::new(&c, &pose(pitch, roll, yaw, agl), footprint, out) {
                    let src = vec![9u8; (w * h * 3) as usize];
                    let mut dst = vec![0u8; (out * out * 3) as usize];
                    prop_assert!(view.warp_rgb8(&src, w, h, &mut dst).is_ok());
                    for j in 0..out {
                        for i in 0..out {
                            let (x, y) = view.source_of_output(i, j).unwrap();
                            prop_assert!(x.is_finite() && y.is_finite());
                        }
                    }
                }
            }
        }
    }
}
