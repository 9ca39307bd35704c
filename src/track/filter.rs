//! The constant-velocity Kalman filter of the tracker (both axes share one 2×2
//! covariance; see the module docs of [`crate::track`]) and the fix noise model.

use super::{Estimate, TrackerConfig, MAX_STEP_S};
use crate::geo::{LocalFrame, LocalPoint};

/// Mean and shared covariance of the two axes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub(super) struct Filter {
    pub(super) frame: LocalFrame,
    /// [position m, velocity m/s].
    pub(super) east: [f64; 2],
    pub(super) north: [f64; 2],
    /// Covariance [pp, pv, vv] of either axis.
    pub(super) p: [f64; 3],
}

impl Filter {
    pub(super) fn new(frame: LocalFrame, z: LocalPoint, pos_var: f64, vel_var: f64) -> Self {
        Filter {
            frame,
            east: [z.east_m, 0.0],
            north: [z.north_m, 0.0],
            p: [pos_var, 0.0, vel_var],
        }
    }

    pub(super) fn propagate(&mut self, dt: f64, q: f64) {
        let dt = dt.clamp(0.0, MAX_STEP_S);
        let [a, b, c] = self.p;
        self.p = [
            a + 2.0 * dt * b + dt * dt * c + q * dt * dt * dt / 3.0,
            b + dt * c + q * dt * dt / 2.0,
            c + q * dt,
        ];
        self.east[0] += self.east[1] * dt;
        self.north[0] += self.north[1] * dt;
    }

    /// Innovation (east, north) of a position measurement and its per-axis variance.
    pub(super) fn innovation(&self, z: LocalPoint, r: f64) -> (f64, f64, f64) {
        (
            z.east_m - self.east[0],
            z.north_m - self.north[0],
            self.p[0] + r,
        )
    }

    pub(super) fn update_position(&mut self, z: LocalPoint, r: f64) {
        let (ye, yn, s) = self.innovation(z, r);
        let [a, b, c] = self.p;
        let (ka, kb) = (a / s, b / s);
        self.east = [self.east[0] + ka * ye, self.east[1] + kb * ye];
        self.north = [self.north[0] + ka * yn, self.north[1] + kb * yn];
        self.p = [a * r / s, b * r / s, (c - b * b / s).max(0.0)];
    }

    pub(super) fn update_velocity(&mut self, ve: f64, vn: f64, r: f64) {
        let [a, b, c] = self.p;
        let s = c + r;
        let (ka, kb) = (b / s, c / s);
        let (ye, yn) = (ve - self.east[1], vn - self.north[1]);
        self.east = [self.east[0] + ka * ye, self.east[1] + kb * ye];
        self.north = [self.north[0] + ka * yn, self.north[1] + kb * yn];
        self.p = [(a - b * b / s).max(0.0), b * r / s, c * r / s];
    }

    pub(super) fn sigma_m(&self) -> f64 {
        libm::sqrt(self.p[0].max(0.0))
    }

    pub(super) fn is_finite(&self) -> bool {
        self.east
            .iter()
            .chain(&self.north)
            .chain(&self.p)
            .all(|x| x.is_finite())
    }

    pub(super) fn estimate(&self) -> Estimate {
        Estimate {
            position: self.frame.to_geo(LocalPoint {
                east_m: self.east[0],
                north_m: self.north[0],
            }),
            velocity_e_n_mps: [self.east[1], self.north[1]],
            sigma_m: self.sigma_m(),
        }
    }
}

/// Variance of a fix whose confidence is finite (see the module docs).
pub(super) fn fix_var(c: &TrackerConfig, confidence: f32) -> f64 {
    let ratio =
        (confidence as f64 / c.confidence_ref as f64).clamp(1.0 / c.max_sigma_inflation, 1.0);
    let s = c.fix_sigma_m / ratio;
    s * s
}

#[cfg(test)]
mod tests {
    // The tests need a heap and printing even when the crate is built without `std`.
    extern crate std;
    use super::*;

    #[test]
    fn low_confidence_inflates_the_fix_sigma() {
        let c = TrackerConfig::default();
        assert_eq!(fix_var(&c, 0.2), 625.0);
        assert_eq!(fix_var(&c, 0.05), 2500.0);
        assert_eq!(fix_var(&c, 0.0), 625.0 * 16.0);
    }
}
