//! Sequential localization: a tracker over the per-frame fixes, and the calibration that
//! turns a fix's confidence into an abstention threshold.
//!
//! One frame's [`Fix`](crate::localize::Fix) is either near the truth (tens of metres) or a look-alike place far
//! away (km). A drone cannot jump, so a motion model separates the two: a constant-velocity
//! Kalman filter averages the noise of the good fixes, a gate rejects the far ones, and the
//! prediction narrows the next search to a [`GeoWindow`](crate::search::GeoWindow). When the evidence runs out the
//! tracker says so ([`TrackState::Lost`], no estimate) rather than report a wrong position.
//!
//! ## The frame loop
//! ```text
//! tracker.predict(t_s, odometry)?;          // 1. propagate to the frame time
//! let window = tracker.search_window();     // 2. Some(..) while Tracking; None = full scan
//! let top = search::top_k(&table, &query, window.as_ref())?;
//! let fix = localizer.fix(&top).ok();       // 3. a fix, or none
//! let out = tracker.update(fix.as_ref())?;  // 4. gate and fuse; out.estimate is the answer
//! ```
//! With a window, step 4 should be `update_windowed(fix, full_scan_best)`: the best score
//! of a full scan (the window cannot vouch for a fix the whole table contradicts; over
//! ground missing from the table the track would otherwise follow the window's best
//! wrong tiles). `ceusp fly` and `eval::flight::fly` run both scans.
//! `update` applies at the time of the latest `predict`; calling it twice fuses two
//! observations of the same instant.
//!
//! ## The model
//! State per axis (east, north of a [`LocalFrame`](crate::geo::LocalFrame) anchored at the first fix of the latest
//! (re-)initialisation): position and velocity. Process noise is white acceleration of
//! spectral density `q = accel_sigma_mps2²` (m²/s³), `Q = q·[[dt³/3, dt²/2], [dt²/2, dt]]`.
//! The model, the fix noise and the odometry noise are isotropic and both axes are always
//! updated together, so the two axes share one 2×2 covariance exactly: it is stored once.
//! `sigma_m` is the standard deviation of the position along any direction.
//!
//! - **Fix**: a position measurement with `σ = fix_sigma_m / clamp(confidence /
//!   confidence_ref, 1/max_sigma_inflation, 1)`: a weak margin is trusted less, up to
//!   `max_sigma_inflation` times less.
//! - **Odometry** (autopilot velocity, optional): a velocity *measurement* fused after the
//!   propagation, not a control input, so it is weighed against the filter's own velocity by
//!   the two variances.
//! - **Gate**: a fix is an outlier when `|y|²/S > gate_chi2` (χ², 2 dof; 9.21 = 99 %) or
//!   `|y| > gate_abs_m`, with `y` the innovation and `S` its per-axis variance.
//!
//! ## Abstention
//! [`Calibration`] maps confidence to the probability that a fix is correct and picks the
//! threshold for a target false-fix rate; that threshold is [`TrackerConfig::min_confidence`].

use core::fmt;

use crate::geo::GeoPoint;

mod calibration;
mod filter;
mod tracker;

pub use calibration::{Calibration, CalibrationBin, OperatingPoint};
pub use tracker::Tracker;

/// Most fixes an initialisation chain holds: the upper bound of `init_fixes`.
pub const INIT_CAPACITY: usize = 8;

/// Longest time step propagated at once, seconds. A longer gap is propagated as this long,
/// which keeps every variance finite whatever the clock says; the track is lost by then.
pub const MAX_STEP_S: f64 = 3600.0;

/// Largest odometry velocity component accepted, m/s (no UAV this crate targets is
/// supersonic: a larger value is a fault or a unit error).
pub const MAX_ODOMETRY_MPS: f64 = 340.0;

/// Why the tracker refused an input or a configuration. The state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TrackError {
    /// A configuration or calibration parameter is out of its domain.
    BadParameter,
    /// The time is NaN or infinite.
    NonFiniteTime,
    /// The time is earlier than the previous one.
    TimeWentBackwards,
    /// Odometry is not finite, above [`MAX_ODOMETRY_MPS`], or has a sigma ≤ 0.
    BadOdometry,
    /// `update` before the first `predict`: the fix has no time.
    NotPredicted,
}

impl fmt::Display for TrackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TrackError::BadParameter => "tracker parameter out of range",
            TrackError::NonFiniteTime => "time is not finite",
            TrackError::TimeWentBackwards => "time went backwards",
            TrackError::BadOdometry => "odometry is not finite, too fast, or has sigma <= 0",
            TrackError::NotPredicted => "update before the first predict",
        })
    }
}

impl core::error::Error for TrackError {}

impl crate::Error for TrackError {
    fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::InvalidInput
    }
}

/// Tracker parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TrackerConfig {
    /// Standard deviation of a confident fix per axis, metres.
    pub fix_sigma_m: f64,
    /// Confidence at and above which a fix gets `fix_sigma_m`.
    pub confidence_ref: f32,
    /// Most a low confidence may inflate the fix sigma (≥ 1).
    pub max_sigma_inflation: f64,
    /// Abstention threshold: fixes with a lower confidence are not used (see [`Calibration`]).
    pub min_confidence: f32,
    /// A windowed fix is contradicted when a full scan finds a match this much better
    /// elsewhere (cosine units; see [`Tracker::update_windowed`]).
    pub contradiction_margin: f32,
    /// Fixes that start (or restart) a track need at least this confidence: a chain of
    /// look-alike fixes can agree with itself, and a wrong start is followed for long.
    pub init_min_confidence: f32,
    /// Longest time between two fixes of an initialisation chain, seconds.
    pub init_max_gap_s: f64,
    /// Standard deviation of the white acceleration, m/s² (per √s).
    pub accel_sigma_mps2: f64,
    /// Fastest plausible ground speed, m/s: the initialisation consistency rule and the
    /// velocity prior.
    pub max_speed_mps: f64,
    /// Distance two fixes may differ beyond `max_speed_mps·dt` and still be consistent, m.
    pub consistency_slack_m: f64,
    /// Mutually consistent fixes needed to start (or restart) tracking, 1..=[`INIT_CAPACITY`].
    pub init_fixes: u8,
    /// χ² (2 dof) gate on the normalised innovation.
    pub gate_chi2: f64,
    /// Absolute gate on the innovation, metres.
    pub gate_abs_m: f64,
    /// Consecutive frames without an accepted fix tolerated while tracking.
    pub max_misses: u32,
    /// Position sigma beyond which the track is lost, metres.
    pub lost_sigma_m: f64,
    /// Search window radius in sigmas (3σ holds the truth with 98.9 % in 2-D).
    pub window_sigmas: f64,
    /// Added to the window radius, metres (a tile's footprint: the window tests centres).
    pub window_margin_m: f64,
    /// Smallest window radius, metres.
    pub window_min_m: f64,
    /// Largest window radius, metres.
    pub window_max_m: f64,
}

impl Default for TrackerConfig {
    /// A drone at ~10 m/s, 1 frame/s, fixes of tens of metres and occasional km outliers.
    fn default() -> Self {
        TrackerConfig {
            fix_sigma_m: 25.0,
            confidence_ref: 0.1,
            max_sigma_inflation: 4.0,
            min_confidence: 0.02,
            contradiction_margin: 0.02,
            init_min_confidence: 0.05,
            init_max_gap_s: 3.0,
            accel_sigma_mps2: 1.8,
            max_speed_mps: 20.0,
            consistency_slack_m: 150.0,
            init_fixes: 3,
            gate_chi2: 9.21,
            gate_abs_m: 300.0,
            max_misses: 10,
            lost_sigma_m: 150.0,
            window_sigmas: 3.0,
            window_margin_m: 50.0,
            window_min_m: 100.0,
            window_max_m: 1000.0,
        }
    }
}

pub(crate) fn pos(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

impl TrackerConfig {
    /// Checks every parameter's domain.
    pub fn validate(&self) -> Result<(), TrackError> {
        let c = self;
        let positive = [
            c.fix_sigma_m,
            c.confidence_ref as f64,
            c.accel_sigma_mps2,
            c.max_speed_mps,
        ];
        let positive2 = [c.gate_chi2, c.gate_abs_m, c.lost_sigma_m];
        let non_neg = [
            c.consistency_slack_m,
            c.window_sigmas,
            c.window_margin_m,
            c.window_min_m,
        ];
        let ok = positive.into_iter().chain(positive2).all(pos)
            && non_neg.into_iter().all(non_negative)
            && non_negative(c.max_sigma_inflation - 1.0)
            && c.min_confidence.is_finite()
            && c.contradiction_margin.is_finite()
            && c.contradiction_margin >= 0.0
            && c.init_min_confidence.is_finite()
            && pos(c.init_max_gap_s)
            && (1..=INIT_CAPACITY as u8).contains(&c.init_fixes)
            && c.window_max_m.is_finite()
            && c.window_min_m <= c.window_max_m;
        ok.then_some(()).ok_or(TrackError::BadParameter)
    }
}

/// The tracker's mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TrackState {
    /// Collecting `init_fixes` mutually consistent fixes; no estimate yet.
    Initialising,
    /// Estimating; the output carries the position.
    Tracking,
    /// Too long without an accepted fix: dead reckoning only, no estimate reported;
    /// re-initialises by the same consistency rule.
    Lost,
}

/// Why a fix was not fused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Rejection {
    /// Confidence below `min_confidence` (abstention).
    LowConfidence,
    /// Score or confidence is NaN or infinite.
    Invalid,
    /// Outside the gate around the prediction: an outlier.
    Gated,
    /// Too far from the initialisation chain; the chain restarts with this fix as its seed.
    Inconsistent,
    /// Found inside the search window, but a full scan matches elsewhere clearly better:
    /// the window cannot vouch for it (a track drifting over ground missing from the
    /// table would otherwise follow the best of whatever tiles the window holds).
    Contradicted,
}

/// What `update` did with its fix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Decision {
    /// Fused into the track (or completed the initialisation).
    Accepted,
    /// Consistent with the initialisation chain, which now holds `consistent` fixes.
    Candidate {
        /// Fixes in the chain, this one included.
        consistent: u8,
    },
    /// Not used.
    Rejected {
        /// Why.
        reason: Rejection,
    },
    /// There was no fix this frame.
    NoFix,
}

/// Autopilot velocity over ground, for [`Tracker::predict`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Odometry {
    /// Velocity east, m/s.
    pub east_mps: f64,
    /// Velocity north, m/s.
    pub north_mps: f64,
    /// Standard deviation of each component, m/s (> 0).
    pub sigma_mps: f64,
}

/// The tracked position.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Estimate {
    /// Position.
    pub position: GeoPoint,
    /// Velocity east and north, m/s.
    pub velocity_e_n_mps: [f64; 2],
    /// Position standard deviation along any direction, metres.
    pub sigma_m: f64,
}

/// The result of one [`Tracker::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TrackOutput {
    /// The state after the update.
    pub state: TrackState,
    /// The position: `Some` only while [`TrackState::Tracking`] (otherwise the system abstains).
    pub estimate: Option<Estimate>,
    /// What happened to the fix.
    pub decision: Decision,
}
#[cfg(test)]
mod test_rng {
    use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
    use rand_xoshiro::SplitMix64;

    /// The workspace's PRNG (SplitMix64) with Box–Muller: deterministic test noise.
    pub(crate) struct Rng(SplitMix64);

    impl Rng {
        pub(crate) fn new(seed: u64) -> Self {
            Rng(SplitMix64::seed_from_u64(seed))
        }
        /// Uniform in [0, 1).
        pub(crate) fn uniform(&mut self) -> f64 {
            (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        pub(crate) fn gauss(&mut self) -> f64 {
            let u = self.uniform().max(1e-300);
            libm::sqrt(-2.0 * libm::log(u)) * libm::cos(core::f64::consts::TAU * self.uniform())
        }
    }
}

#[cfg(test)]
mod tests {
    // The tests need a heap and printing even when the crate is built without `std`.
    extern crate std;
    use super::*;

    #[test]
    fn bad_configs_are_typed_errors() {
        assert_eq!(TrackerConfig::default().validate(), Ok(()));
        let edits: [fn(&mut TrackerConfig); 7] = [
            |c| c.fix_sigma_m = f64::NAN,
            |c| c.init_fixes = 0,
            |c| c.init_fixes = INIT_CAPACITY as u8 + 1,
            |c| c.window_min_m = 2000.0,
            |c| c.max_sigma_inflation = 0.5,
            |c| c.min_confidence = f32::NAN,
            |c| c.gate_chi2 = -1.0,
        ];
        for edit in edits {
            let mut c = TrackerConfig::default();
            edit(&mut c);
            let e = Tracker::new(c).unwrap_err();
            assert_eq!(e, TrackError::BadParameter);
            assert_eq!(crate::Error::kind(&e), crate::ErrorKind::InvalidInput);
        }
    }
}
