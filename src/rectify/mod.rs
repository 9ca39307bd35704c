//! Rectification: an oblique drone frame, warped into the satellite tiles' geometry.
//!
//! The gallery is north-up nadir orthophotos; a gimballed camera is neither north-up nor
//! nadir, and the encoder is not rotation- or perspective-invariant enough to bridge that.
//! So before encoding, the frame is resampled into a north-up nadir view of a ground
//! square ([`GroundView`]), assuming flat ground at the gimbal's height above it. The
//! matched point is then the ground point at the image centre, not the drone:
//! [`GroundView::drone_position`] undoes that offset. Where a surface model of the area
//! exists, [`HeightGrid`] holds it around a candidate place: the view is warped over its
//! heights ([`GroundView::warp_rgb8_over`]) and the ground the camera could not see is
//! found by line of sight ([`HeightGrid::visibility`]).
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

mod camera;
mod ground;
mod pose;
mod relief;

pub use camera::CameraModel;
pub use ground::GroundView;
pub use pose::GimbalPose;
pub use relief::{bilinear, HeightGrid, OCCLUSION_TOLERANCE_M};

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

/// Footprint points per side at which [`GroundView::frame_px_per_cell`] looks for the
/// coarsest sampling (edges and corners included).
const SAMPLING_LATTICE: usize = 9;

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

#[cfg(test)]
mod test_support {
    use super::*;

    pub(super) fn cam() -> CameraModel {
        CameraModel::from_hfov(640, 480, 60.0).unwrap()
    }

    pub(super) fn cam_distorted() -> CameraModel {
        CameraModel::pinhole(640, 480, 550.0, 545.0, 322.5, 238.0)
            .unwrap()
            .with_distortion(-0.12, 0.03)
            .unwrap()
    }

    pub(super) fn pose(pitch: f64, roll: f64, yaw: f64, agl: f64) -> GimbalPose {
        GimbalPose {
            pitch_deg: pitch,
            roll_deg: roll,
            yaw_deg: yaw,
            agl_m: agl,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_min_depression_constant() {
        let s = libm::sin(MIN_DEPRESSION_DEG.to_radians());
        assert!((s - SIN_MIN_DEPRESSION).abs() < 1e-17);
    }
}
