//! The camera model: pinhole intrinsics with Brown radial distortion, its spec strings,
//! and the validated lens that projects and unprojects (see [`super`] for the conventions).

use super::*;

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
pub(super) struct Lens {
    pub(super) cam: CameraModel,
    /// Undistorted normalised radius of the image corner farthest from the principal
    /// point: the polynomial is used up to here, the factor is frozen beyond.
    r_valid: f64,
    /// Radial factor at `r_valid`.
    f_valid: f64,
    /// Distorted radius at `r_valid`.
    rho_valid: f64,
}

impl Lens {
    pub(super) fn new(cam: &CameraModel) -> Result<Self, RectifyError> {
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

    pub(super) fn has_distortion(&self) -> bool {
        self.cam.k1 != 0.0 || self.cam.k2 != 0.0
    }

    /// Undistorted normalised coordinates → pixel.
    pub(super) fn project(&self, xu: f64, yu: f64) -> (f64, f64) {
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
    pub(super) fn unproject(&self, u: f64, v: f64) -> Result<(f64, f64), RectifyError> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
