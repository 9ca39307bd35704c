//! Sequential localization: a tracker over the per-frame fixes, and the calibration that
//! turns a fix's confidence into an abstention threshold.
//!
//! One frame's [`Fix`] is either near the truth (tens of metres) or a look-alike place far
//! away (km). A drone cannot jump, so a motion model separates the two: a constant-velocity
//! Kalman filter averages the noise of the good fixes, a gate rejects the far ones, and the
//! prediction narrows the next search to a [`GeoWindow`]. When the evidence runs out the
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
//! State per axis (east, north of a [`LocalFrame`] anchored at the first fix of the latest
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

use crate::geo::{haversine_m, GeoPoint, LocalFrame, LocalPoint};
use crate::localize::Fix;
use crate::search::GeoWindow;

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

fn pos(x: f64) -> bool {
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

/// Mean and shared covariance of the two axes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
struct Filter {
    frame: LocalFrame,
    /// [position m, velocity m/s].
    east: [f64; 2],
    north: [f64; 2],
    /// Covariance [pp, pv, vv] of either axis.
    p: [f64; 3],
}

impl Filter {
    fn new(frame: LocalFrame, z: LocalPoint, pos_var: f64, vel_var: f64) -> Self {
        Filter {
            frame,
            east: [z.east_m, 0.0],
            north: [z.north_m, 0.0],
            p: [pos_var, 0.0, vel_var],
        }
    }

    fn propagate(&mut self, dt: f64, q: f64) {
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
    fn innovation(&self, z: LocalPoint, r: f64) -> (f64, f64, f64) {
        (
            z.east_m - self.east[0],
            z.north_m - self.north[0],
            self.p[0] + r,
        )
    }

    fn update_position(&mut self, z: LocalPoint, r: f64) {
        let (ye, yn, s) = self.innovation(z, r);
        let [a, b, c] = self.p;
        let (ka, kb) = (a / s, b / s);
        self.east = [self.east[0] + ka * ye, self.east[1] + kb * ye];
        self.north = [self.north[0] + ka * yn, self.north[1] + kb * yn];
        self.p = [a * r / s, b * r / s, (c - b * b / s).max(0.0)];
    }

    fn update_velocity(&mut self, ve: f64, vn: f64, r: f64) {
        let [a, b, c] = self.p;
        let s = c + r;
        let (ka, kb) = (b / s, c / s);
        let (ye, yn) = (ve - self.east[1], vn - self.north[1]);
        self.east = [self.east[0] + ka * ye, self.east[1] + kb * ye];
        self.north = [self.north[0] + ka * yn, self.north[1] + kb * yn];
        self.p = [(a - b * b / s).max(0.0), b * r / s, c * r / s];
    }

    fn sigma_m(&self) -> f64 {
        libm::sqrt(self.p[0].max(0.0))
    }

    fn is_finite(&self) -> bool {
        self.east
            .iter()
            .chain(&self.north)
            .chain(&self.p)
            .all(|x| x.is_finite())
    }

    fn estimate(&self) -> Estimate {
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

/// A fix held for initialisation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
struct Candidate {
    t_s: f64,
    position: GeoPoint,
    var_m2: f64,
}

/// Sequential localizer: constant-velocity Kalman filter, gating and the
/// Initialising → Tracking → Lost state machine (see the module docs). No allocation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tracker {
    config: TrackerConfig,
    state: TrackState,
    time_s: Option<f64>,
    filter: Option<Filter>,
    chain: [Candidate; INIT_CAPACITY],
    chain_len: usize,
    misses: u32,
}

impl Tracker {
    /// A tracker in [`TrackState::Initialising`], after validating `config`.
    pub fn new(config: TrackerConfig) -> Result<Self, TrackError> {
        config.validate()?;
        Ok(Tracker {
            config,
            state: TrackState::Initialising,
            time_s: None,
            filter: None,
            chain: [Candidate {
                t_s: 0.0,
                position: GeoPoint::default(),
                var_m2: 0.0,
            }; INIT_CAPACITY],
            chain_len: 0,
            misses: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The current mode.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// Time of the latest `predict`, seconds; `None` before the first.
    pub fn time_s(&self) -> Option<f64> {
        self.time_s
    }

    /// Consecutive frames without an accepted fix while tracking.
    pub fn misses(&self) -> u32 {
        self.misses
    }

    /// The estimate, only while tracking.
    pub fn estimate(&self) -> Option<Estimate> {
        match self.state {
            TrackState::Tracking => self.filter.map(|f| f.estimate()),
            _ => None,
        }
    }

    /// The filter's state in any mode, dead reckoning included (`None` before the first
    /// initialisation). Not an answer to report while Lost: for logs and the autopilot.
    pub fn dead_reckoning(&self) -> Option<Estimate> {
        self.filter.map(|f| f.estimate())
    }

    /// Back to a fresh [`TrackState::Initialising`] (time forgotten too).
    pub fn reset(&mut self) {
        // `config` passed `validate` in `new`: this cannot fail.
        *self = Tracker::new(self.config).unwrap_or(*self);
    }

    /// Propagates to time `t_s` (seconds, any epoch, non-decreasing) and fuses `odometry` as
    /// a velocity measurement. Call once per frame, before [`Self::search_window`] and
    /// [`Self::update`]. On error nothing changes.
    pub fn predict(&mut self, t_s: f64, odometry: Option<Odometry>) -> Result<(), TrackError> {
        if !t_s.is_finite() {
            return Err(TrackError::NonFiniteTime);
        }
        if self.time_s.is_some_and(|t0| t_s < t0) {
            return Err(TrackError::TimeWentBackwards);
        }
        if let Some(o) = odometry {
            let v_ok = |v: f64| v.is_finite() && v.abs() <= MAX_ODOMETRY_MPS;
            if !(v_ok(o.east_mps) && v_ok(o.north_mps) && pos(o.sigma_mps)) {
                return Err(TrackError::BadOdometry);
            }
        }
        let dt = self.time_s.map_or(0.0, |t0| t_s - t0);
        self.time_s = Some(t_s);
        let q = self.config.accel_sigma_mps2 * self.config.accel_sigma_mps2;
        if let Some(f) = &mut self.filter {
            f.propagate(dt, q);
            if let Some(o) = odometry {
                let r = (o.sigma_mps * o.sigma_mps).max(1e-12);
                f.update_velocity(o.east_mps, o.north_mps, r);
            }
        }
        self.check_health();
        Ok(())
    }

    /// Where to search this frame: while tracking, the prediction with radius
    /// `window_sigmas·σ + window_margin_m` clamped to `[window_min_m, window_max_m]`;
    /// `None` (scan the whole table) while initialising or lost.
    pub fn search_window(&self) -> Option<GeoWindow> {
        let f = self.filter.filter(|_| self.state == TrackState::Tracking)?;
        let c = &self.config;
        let r = (c.window_sigmas * f.sigma_m() + c.window_margin_m)
            .clamp(c.window_min_m, c.window_max_m);
        Some(GeoWindow {
            centre: f.estimate().position,
            radius_m: if r.is_finite() { r } else { c.window_max_m },
        })
    }

    /// Uses this frame's fix (or its absence) at the time of the latest `predict`.
    pub fn update(&mut self, fix: Option<&Fix>) -> Result<TrackOutput, TrackError> {
        self.apply(fix, None)
    }

    /// [`Self::update`] for a fix found inside [`Self::search_window`], with the best score
    /// of a full scan of the table: the fix is rejected as [`Rejection::Contradicted`] when
    /// `full_scan_best − fix.score > contradiction_margin`. A NaN `full_scan_best` makes
    /// the fix [`Rejection::Invalid`].
    pub fn update_windowed(
        &mut self,
        fix: Option<&Fix>,
        full_scan_best: f32,
    ) -> Result<TrackOutput, TrackError> {
        self.apply(fix, Some(full_scan_best))
    }

    fn apply(
        &mut self,
        fix: Option<&Fix>,
        full_scan_best: Option<f32>,
    ) -> Result<TrackOutput, TrackError> {
        let t_s = self.time_s.ok_or(TrackError::NotPredicted)?;
        let finite = |f: &Fix| {
            f.score.is_finite()
                && f.confidence.is_finite()
                && full_scan_best.map_or(true, f32::is_finite)
        };
        let decision = match fix {
            None => Decision::NoFix,
            Some(f) if !finite(f) => Decision::Rejected {
                reason: Rejection::Invalid,
            },
            Some(f) if f.confidence < self.config.min_confidence => Decision::Rejected {
                reason: Rejection::LowConfidence,
            },
            Some(f)
                if full_scan_best
                    .is_some_and(|b| b - f.score > self.config.contradiction_margin) =>
            {
                Decision::Rejected {
                    reason: Rejection::Contradicted,
                }
            }
            Some(f) => match (self.state, &mut self.filter) {
                (TrackState::Tracking, Some(filter)) => {
                    let z = filter.frame.to_local(f.position);
                    let r = fix_var(&self.config, f.confidence);
                    let (ye, yn, s) = filter.innovation(z, r);
                    let d2 = (ye * ye + yn * yn) / s;
                    let dist = libm::sqrt(ye * ye + yn * yn);
                    if d2 <= self.config.gate_chi2 && dist <= self.config.gate_abs_m {
                        filter.update_position(z, r);
                        Decision::Accepted
                    } else {
                        Decision::Rejected {
                            reason: Rejection::Gated,
                        }
                    }
                }
                _ if f.confidence < self.config.init_min_confidence => Decision::Rejected {
                    reason: Rejection::LowConfidence,
                },
                _ => self.chain_fix(t_s, f),
            },
        };
        if self.state == TrackState::Tracking {
            if decision == Decision::Accepted {
                self.misses = 0;
            } else {
                self.misses = self.misses.saturating_add(1);
            }
        }
        self.check_health();
        Ok(TrackOutput {
            state: self.state,
            estimate: self.estimate(),
            decision,
        })
    }

    /// Initialising / Lost: extend (or restart) the consistency chain; start tracking once
    /// it holds `init_fixes` fixes.
    fn chain_fix(&mut self, t_s: f64, fix: &Fix) -> Decision {
        let c = &self.config;
        // Fixes far apart in time are allowed far apart in space, so a chain of scattered
        // look-alikes could agree; a stale chain restarts instead.
        let fresh = self.chain[..self.chain_len]
            .last()
            .map_or(true, |k| t_s - k.t_s <= c.init_max_gap_s);
        let consistent = fresh
            && self.chain[..self.chain_len].iter().all(|k| {
                haversine_m(k.position, fix.position)
                    <= c.max_speed_mps * (t_s - k.t_s) + c.consistency_slack_m
            });
        let candidate = Candidate {
            t_s,
            position: fix.position,
            var_m2: fix_var(c, fix.confidence),
        };
        let restarted = !consistent;
        if restarted {
            self.chain_len = 0;
        }
        // Always room: the chain starts tracking at `init_fixes` ≤ INIT_CAPACITY.
        if let Some(slot) = self.chain.get_mut(self.chain_len) {
            *slot = candidate;
            self.chain_len += 1;
        }
        if self.chain_len >= c.init_fixes as usize {
            self.start_tracking();
            Decision::Accepted
        } else if restarted {
            Decision::Rejected {
                reason: Rejection::Inconsistent,
            }
        } else {
            Decision::Candidate {
                consistent: self.chain_len as u8,
            }
        }
    }

    /// Runs the filter through the chain from a diffuse velocity prior (|v| ≲ max speed),
    /// anchoring a new local frame at the chain's first fix.
    fn start_tracking(&mut self) {
        let q = self.config.accel_sigma_mps2 * self.config.accel_sigma_mps2;
        let chain = &self.chain[..self.chain_len];
        let Some(first) = chain.first() else { return };
        let frame = LocalFrame::new(first.position);
        let vmax = self.config.max_speed_mps;
        let mut f = Filter::new(
            frame,
            frame.to_local(first.position),
            first.var_m2,
            vmax * vmax,
        );
        let mut t = first.t_s;
        for k in &chain[1..] {
            f.propagate(k.t_s - t, q);
            f.update_position(frame.to_local(k.position), k.var_m2);
            t = k.t_s;
        }
        self.filter = Some(f);
        self.state = TrackState::Tracking;
        self.chain_len = 0;
        self.misses = 0;
    }

    /// Tracking → Lost on too many misses or too large a sigma; drops a non-finite filter.
    fn check_health(&mut self) {
        if self.filter.is_some_and(|f| !f.is_finite()) {
            self.filter = None;
        }
        if self.state != TrackState::Tracking {
            return;
        }
        let sigma_ok = self
            .filter
            .is_some_and(|f| f.sigma_m() <= self.config.lost_sigma_m);
        if !sigma_ok || self.misses > self.config.max_misses {
            self.state = TrackState::Lost;
            self.chain_len = 0;
        }
    }
}

/// Variance of a fix whose confidence is finite (see the module docs).
fn fix_var(c: &TrackerConfig, confidence: f32) -> f64 {
    let ratio =
        (confidence as f64 / c.confidence_ref as f64).clamp(1.0 / c.max_sigma_inflation, 1.0);
    let s = c.fix_sigma_m / ratio;
    s * s
}

/// Confidence → P(fix is correct): equal-width bins over `[0, max_confidence]` (below 0 in
/// the first, above in the last), a Beta(1, 1) prior per bin so empty bins are defined
/// (½), made monotone non-decreasing by pool-adjacent-violators. Fixed arrays, no alloc.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Calibration<const BINS: usize> {
    max_confidence: f32,
    total: [u32; BINS],
    correct: [u32; BINS],
    probability: [f32; BINS],
    ignored: u32,
}

/// One calibration bin.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CalibrationBin {
    /// Lower confidence edge (inclusive).
    pub lower: f32,
    /// Upper confidence edge (exclusive; the last bin takes everything above).
    pub upper: f32,
    /// Samples in the bin.
    pub total: u32,
    /// Correct samples in the bin.
    pub correct: u32,
    /// Calibrated P(correct).
    pub probability: f32,
}

/// Coverage and false-fix rate of one abstention threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OperatingPoint {
    /// The confidence threshold (fixes with confidence ≥ it are accepted).
    pub threshold: f32,
    /// Accepted fraction of all fitted samples (NaN-confidence samples count as abstained).
    pub coverage: f32,
    /// Predicted fraction of wrong fixes among the accepted (0 when none is accepted).
    pub false_fix_rate: f32,
}

impl<const BINS: usize> Calibration<BINS> {
    /// Fits `(confidence, correct)` samples; NaN confidences are counted in
    /// [`Self::ignored`]. `max_confidence` must be finite and > 0, `BINS` ≥ 1.
    pub fn fit(
        max_confidence: f32,
        samples: impl IntoIterator<Item = (f32, bool)>,
    ) -> Result<Self, TrackError> {
        // The bin width must be a positive finite number too (a subnormal maximum is not).
        if BINS == 0 || !(max_confidence.is_finite() && max_confidence / BINS as f32 > 0.0) {
            return Err(TrackError::BadParameter);
        }
        let mut cal = Calibration {
            max_confidence,
            total: [0; BINS],
            correct: [0; BINS],
            probability: [0.5; BINS],
            ignored: 0,
        };
        for (confidence, correct) in samples {
            match cal.bin_of(confidence) {
                Some(b) => {
                    cal.total[b] = cal.total[b].saturating_add(1);
                    cal.correct[b] = cal.correct[b].saturating_add(correct as u32);
                }
                None => cal.ignored = cal.ignored.saturating_add(1),
            }
        }
        cal.pool_adjacent_violators();
        Ok(cal)
    }

    /// Weighted isotonic regression of the Beta(1, 1) posterior means (weight n + 2).
    fn pool_adjacent_violators(&mut self) {
        // A stack of blocks: mean, weight, number of bins.
        let mut mean = [0.0f64; BINS];
        let mut weight = [0.0f64; BINS];
        let mut len = [0usize; BINS];
        let mut top = 0;
        for b in 0..BINS {
            let w = self.total[b] as f64 + 2.0;
            mean[top] = (self.correct[b] as f64 + 1.0) / w;
            weight[top] = w;
            len[top] = 1;
            top += 1;
            while top > 1 && mean[top - 2] > mean[top - 1] {
                let w = weight[top - 2] + weight[top - 1];
                mean[top - 2] =
                    (mean[top - 2] * weight[top - 2] + mean[top - 1] * weight[top - 1]) / w;
                weight[top - 2] = w;
                len[top - 2] += len[top - 1];
                top -= 1;
            }
        }
        let mut b = 0;
        for k in 0..top {
            for _ in 0..len[k] {
                self.probability[b] = mean[k] as f32;
                b += 1;
            }
        }
    }

    fn width(&self) -> f32 {
        self.max_confidence / BINS as f32
    }

    fn bin_of(&self, confidence: f32) -> Option<usize> {
        if confidence.is_nan() {
            return None;
        }
        let x = confidence / self.width();
        // `as` saturates (negative → 0, +∞ → usize::MAX).
        Some((libm::floorf(x.max(0.0)) as usize).min(BINS - 1))
    }

    /// Calibrated P(correct) of a fix with this confidence (0 for NaN).
    pub fn probability(&self, confidence: f32) -> f32 {
        self.bin_of(confidence).map_or(0.0, |b| self.probability[b])
    }

    /// Samples ignored for a NaN confidence.
    pub fn ignored(&self) -> u32 {
        self.ignored
    }

    /// Bin `i` (`None` past the last).
    pub fn bin(&self, i: usize) -> Option<CalibrationBin> {
        let w = self.width();
        Some(CalibrationBin {
            lower: i as f32 * w,
            upper: (i + 1) as f32 * w,
            total: *self.total.get(i)?,
            correct: self.correct[i],
            probability: self.probability[i],
        })
    }

    /// The smallest bin-edge threshold whose accepted fixes have a predicted false-fix rate
    /// `Σ n·(1 − p) / Σ n` ≤ `max_rate`; `None` if no threshold with data achieves it.
    /// (With monotone `p` the rate only falls as the threshold rises.)
    pub fn threshold_for_false_fix_rate(&self, max_rate: f32) -> Option<f32> {
        if max_rate.is_nan() {
            return None;
        }
        (0..BINS).find_map(|b| {
            let (n, wrong) = (b..BINS).fold((0.0f64, 0.0f64), |(n, w), i| {
                let c = self.total[i] as f64;
                (n + c, w + c * (1.0 - self.probability[i] as f64))
            });
            (n > 0.0 && wrong / n <= max_rate as f64).then(|| b as f32 * self.width())
        })
    }

    /// The smallest threshold whose predicted precision (1 − false-fix rate) ≥ `target`.
    pub fn threshold_for_precision(&self, target: f32) -> Option<f32> {
        self.threshold_for_false_fix_rate(1.0 - target)
    }

    /// Coverage and predicted false-fix rate of accepting confidence ≥ `threshold`; a bin
    /// the threshold cuts counts in proportion (samples taken as uniform within a bin).
    /// A NaN threshold accepts nothing.
    pub fn operating_point(&self, threshold: f32) -> OperatingPoint {
        let w = self.width() as f64;
        let (mut all, mut accepted, mut wrong) = (self.ignored as f64, 0.0f64, 0.0f64);
        for b in 0..BINS {
            let n = self.total[b] as f64;
            all += n;
            let lower = b as f64 * w;
            let frac = if threshold.is_nan() {
                0.0
            } else if b == 0 && threshold <= 0.0 {
                1.0
            } else {
                ((lower + w - threshold as f64) / w).clamp(0.0, 1.0)
            };
            accepted += frac * n;
            wrong += frac * n * (1.0 - self.probability[b] as f64);
        }
        OperatingPoint {
            threshold,
            coverage: if all > 0.0 {
                (accepted / all) as f32
            } else {
                0.0
            },
            false_fix_rate: if accepted > 0.0 {
                (wrong / accepted) as f32
            } else {
                0.0
            },
        }
    }
}

#[cfg(test)]
mod tests {
    // The tests need a heap and printing even when the crate is built without `std`.
    extern crate std;
    use super::*;
    use std::{println, vec::Vec};

    /// xorshift64* with Box–Muller: deterministic noise without a dependency.
    struct Rng(u64);

    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let u = self.uniform().max(1e-300);
            libm::sqrt(-2.0 * libm::log(u)) * libm::cos(core::f64::consts::TAU * self.uniform())
        }
    }

    fn frame() -> LocalFrame {
        LocalFrame::new(GeoPoint::from_degrees(30.32, 120.36).unwrap())
    }

    fn lp(east_m: f64, north_m: f64) -> LocalPoint {
        LocalPoint { east_m, north_m }
    }

    fn odo(east_mps: f64, north_mps: f64, sigma_mps: f64) -> Odometry {
        Odometry {
            east_mps,
            north_mps,
            sigma_mps,
        }
    }

    fn fix_at(position: GeoPoint, confidence: f32) -> Fix {
        let (best_tile, score, support) = (0, 0.8, 1);
        Fix {
            position,
            best_tile,
            best_position: position,
            score,
            confidence,
            support,
        }
    }

    fn decide(t: &mut Tracker, f: &Fix) -> Decision {
        t.update(Some(f)).unwrap().decision
    }

    const fn rejected(reason: Rejection) -> Decision {
        Decision::Rejected { reason }
    }

    const FRAMES: usize = 220;
    const GAP: core::ops::Range<usize> = 115..135;

    #[derive(Default)]
    struct Run {
        /// RMS error of the inlier fixes, metres.
        raw_rms: f64,
        /// RMS error of the estimate on the same frames, metres.
        tracked_rms: f64,
        /// RMS error of every estimate reported, coasting through the gap included.
        reported_rms: f64,
        states: Vec<TrackState>,
        outliers: usize,
        outliers_accepted: usize,
        gated: usize,
        windows: usize,
        window_misses: usize,
        /// Dead-reckoning error at the end of the gap, metres.
        gap_end_error: f64,
    }

    /// 10 m/s at 1 Hz: straight, a left turn of 3°/s, straight, a right turn of 4°/s
    /// (during the fix gap), straight. Fixes: 25 m Gaussian noise per axis, 10 % outliers
    /// 0.5–2 km away, 5 % below `min_confidence`, none in the gap.
    fn simulate(odometry_in_gap: bool, seed: u64) -> Run {
        let (frame, mut rng) = (frame(), Rng(seed));
        let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
        let (mut run, mut n_raw, mut n_reported) = (Run::default(), 0, 0);
        let (mut truth, mut heading) = (lp(0.0, 0.0), 0.0f64);
        for t in 0..FRAMES {
            let v = [10.0 * libm::cos(heading), 10.0 * libm::sin(heading)];
            let truth_geo = frame.to_geo(truth);
            let odometry = (odometry_in_gap && GAP.contains(&t))
                .then(|| odo(v[0] + 0.3 * rng.gauss(), v[1] + 0.3 * rng.gauss(), 0.5));
            tracker.predict(t as f64, odometry).unwrap();
            if let Some(w) = tracker.search_window() {
                run.windows += 1;
                run.window_misses += (haversine_m(w.centre, truth_geo) > w.radius_m) as usize;
            }
            let outlier = rng.uniform() < 0.1;
            let low = rng.uniform() < 0.05;
            let confidence = if low {
                0.01
            } else {
                (0.03 + 0.12 * rng.uniform()) as f32
            };
            let (d, b) = (
                500.0 + 1500.0 * rng.uniform(),
                core::f64::consts::TAU * rng.uniform(),
            );
            let (de, dn) = if outlier {
                (d * libm::cos(b), d * libm::sin(b))
            } else {
                (25.0 * rng.gauss(), 25.0 * rng.gauss())
            };
            let noisy = frame.to_geo(lp(truth.east_m + de, truth.north_m + dn));
            let fix = (!GAP.contains(&t)).then(|| fix_at(noisy, confidence));
            let out = tracker.update(fix.as_ref()).unwrap();
            if let (true, Some(e)) = (fix.is_some() && !outlier, out.estimate) {
                run.raw_rms += haversine_m(noisy, truth_geo).powi(2);
                run.tracked_rms += haversine_m(e.position, truth_geo).powi(2);
                n_raw += 1;
            }
            assert_eq!(out.estimate.is_some(), out.state == TrackState::Tracking);
            run.outliers += (outlier && fix.is_some()) as usize;
            run.outliers_accepted += (outlier && out.decision == Decision::Accepted) as usize;
            run.gated += (out.decision == rejected(Rejection::Gated)) as usize;
            if let Some(e) = out.estimate {
                run.reported_rms += haversine_m(e.position, truth_geo).powi(2);
                n_reported += 1;
            }
            if t == GAP.end - 1 {
                let dr = tracker.dead_reckoning().unwrap();
                run.gap_end_error = haversine_m(dr.position, truth_geo);
            }
            run.states.push(out.state);
            truth = lp(truth.east_m + v[0], truth.north_m + v[1]);
            let rate_deg: f64 = match t {
                60..90 => 3.0,
                110..140 => -4.0,
                _ => 0.0,
            };
            heading += rate_deg.to_radians();
        }
        run.raw_rms = libm::sqrt(run.raw_rms / n_raw.max(1) as f64);
        run.tracked_rms = libm::sqrt(run.tracked_rms / n_raw.max(1) as f64);
        run.reported_rms = libm::sqrt(run.reported_rms / n_reported.max(1) as f64);
        run
    }

    #[test]
    #[cfg_attr(miri, ignore = "over a minute under Miri; safe code, covered natively")]
    fn tracks_noisy_fixes_rejects_outliers_loses_and_recovers() {
        let (mut raw2, mut tracked2, mut reported2) = (0.0, 0.0, 0.0);
        const SEEDS: u64 = 16;
        for seed in 1..=SEEDS {
            let run = simulate(false, seed);
            println!(
                "seed {seed:2}: inlier-fix frames RMS raw {:.1} m, tracked {:.1} m; every estimate {:.1} m; {} outliers ({} accepted), {} gated; truth outside {} of {} windows",
                run.raw_rms, run.tracked_rms, run.reported_rms, run.outliers, run.outliers_accepted, run.gated, run.window_misses, run.windows
            );
            (raw2, tracked2) = (
                raw2 + run.raw_rms.powi(2),
                tracked2 + run.tracked_rms.powi(2),
            );
            reported2 += run.reported_rms.powi(2);
            assert!(run.raw_rms > 30.0 && run.raw_rms < 40.0, "{}", run.raw_rms);
            assert!(run.tracked_rms < 0.75 * run.raw_rms, "{}", run.tracked_rms);
            assert_eq!(run.outliers_accepted, 0);
            assert!(run.gated >= run.outliers / 2, "{} gated", run.gated);
            assert_eq!(run.window_misses, 0);
            assert!(run.windows > 150, "{}", run.windows);
            let s = &run.states;
            let is_tracking = |x: &TrackState| *x == TrackState::Tracking;
            assert_eq!(s[0], TrackState::Initialising);
            let first = s.iter().position(is_tracking).unwrap();
            assert!(first <= 8, "tracking from frame {first}");
            assert!(s[first..GAP.start].iter().all(is_tracking));
            assert_eq!(s[GAP.end - 1], TrackState::Lost);
            let back = GAP.end + s[GAP.end..].iter().position(is_tracking).unwrap();
            assert!(back <= GAP.end + 10, "recovered at {back}");
            assert_eq!(s[FRAMES - 1], TrackState::Tracking);
        }
        let rms = |x: f64| libm::sqrt(x / SEEDS as f64);
        let (raw, tracked, reported) = (rms(raw2), rms(tracked2), rms(reported2));
        println!(
            "all seeds: raw {raw:.1} m, tracked {tracked:.1} m, every estimate {reported:.1} m"
        );
        // The steady-state CV filter (q = 1 m²/s³, σ = 25 m) has 17.5 m radial RMS.
        assert!(
            tracked < 0.6 * raw && reported < 0.7 * raw,
            "{tracked} {reported} vs {raw}"
        );
    }

    #[test]
    fn odometry_carries_the_dead_reckoning_through_a_gap() {
        let (without, with) = (simulate(false, 4242), simulate(true, 4242));
        let (e0, e1) = (without.gap_end_error, with.gap_end_error);
        println!("gap-end error: {e0:.0} m without odometry, {e1:.1} m with");
        assert!(e1 < 50.0 && e1 < e0 / 3.0, "{e1} vs {e0}");
        // Misses still count: the track is reported Lost however good the odometry is.
        assert_eq!(with.states[GAP.end - 1], TrackState::Lost);
    }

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

    #[test]
    fn bad_inputs_are_errors_or_rejections_never_panics() {
        let mut t = Tracker::new(TrackerConfig::default()).unwrap();
        assert_eq!(t.update(None), Err(TrackError::NotPredicted));
        assert_eq!(t.predict(f64::NAN, None), Err(TrackError::NonFiniteTime));
        assert_eq!(
            t.predict(f64::INFINITY, None),
            Err(TrackError::NonFiniteTime)
        );
        assert_eq!(t.time_s(), None);
        t.predict(1.0, None).unwrap();
        assert_eq!(t.predict(0.5, None), Err(TrackError::TimeWentBackwards));
        for o in [
            odo(f64::NAN, 0.0, 1.0),
            odo(0.0, 1e6, 1.0),
            odo(0.0, 0.0, 0.0),
        ] {
            assert_eq!(t.predict(2.0, Some(o)), Err(TrackError::BadOdometry));
        }
        assert_eq!(t.time_s(), Some(1.0));
        let mut f = fix_at(frame().origin(), f32::NAN);
        assert_eq!(decide(&mut t, &f), rejected(Rejection::Invalid));
        (f.confidence, f.score) = (0.1, f32::NAN);
        assert_eq!(decide(&mut t, &f), rejected(Rejection::Invalid));
        (f.confidence, f.score) = (-1.0, 0.8);
        assert_eq!(decide(&mut t, &f), rejected(Rejection::LowConfidence));
        // Three fixes at the same instant are consistent: initialised.
        f.confidence = 0.1;
        assert_eq!(decide(&mut t, &f), Decision::Candidate { consistent: 1 });
        assert_eq!(decide(&mut t, &f), Decision::Candidate { consistent: 2 });
        let out = t.update(Some(&f)).unwrap();
        assert_eq!(
            (out.state, out.decision),
            (TrackState::Tracking, Decision::Accepted)
        );
        // A huge time jump loses the track but leaves every number finite.
        t.predict(1e300, None).unwrap();
        assert_eq!((t.state(), t.search_window()), (TrackState::Lost, None));
        let dr = t.dead_reckoning().unwrap();
        assert!(dr.sigma_m.is_finite() && dr.velocity_e_n_mps.iter().all(|v| v.is_finite()));
        t.predict(f64::MAX, None).unwrap();
        assert_eq!(t.update(Some(&f)).unwrap().state, TrackState::Lost);
        t.reset();
        let fresh = (t.state(), t.time_s(), t.dead_reckoning());
        assert_eq!(fresh, (TrackState::Initialising, None, None));
    }

    #[test]
    fn inconsistent_fix_restarts_the_chain_as_its_seed() {
        let mut t = Tracker::new(TrackerConfig::default()).unwrap();
        let at = |e: f64| fix_at(frame().to_geo(lp(e, 0.0)), 0.1);
        let mut step = |s: f64, e: f64| {
            t.predict(s, None).unwrap();
            decide(&mut t, &at(e))
        };
        assert_eq!(step(0.0, 0.0), Decision::Candidate { consistent: 1 });
        assert_eq!(step(1.0, 10.0), Decision::Candidate { consistent: 2 });
        // 1 km in a second: inconsistent, becomes the seed.
        assert_eq!(step(2.0, 1000.0), rejected(Rejection::Inconsistent));
        assert_eq!(step(3.0, 1010.0), Decision::Candidate { consistent: 2 });
        assert_eq!(step(4.0, 1020.0), Decision::Accepted);
        let e = t.estimate().unwrap();
        assert!(haversine_m(e.position, at(1020.0).position) < 20.0);
        assert!(
            (e.velocity_e_n_mps[0] - 10.0).abs() < 5.0,
            "{:?}",
            e.velocity_e_n_mps
        );
    }

    #[test]
    fn weak_or_stale_fixes_do_not_start_a_track() {
        let mut t = Tracker::new(TrackerConfig::default()).unwrap();
        let at = |e: f64, c: f32| fix_at(frame().to_geo(lp(e, 0.0)), c);
        let mut step = |s: f64, e: f64, c: f32| {
            t.predict(s, None).unwrap();
            decide(&mut t, &at(e, c))
        };
        // Above min_confidence but below init_min_confidence: no chain.
        assert_eq!(step(0.0, 0.0, 0.03), rejected(Rejection::LowConfidence));
        assert_eq!(step(1.0, 10.0, 0.1), Decision::Candidate { consistent: 1 });
        // 10 s later (> init_max_gap_s): the chain is stale and restarts at this fix.
        assert_eq!(step(11.0, 110.0, 0.1), rejected(Rejection::Inconsistent));
        assert_eq!(
            step(12.0, 120.0, 0.1),
            Decision::Candidate { consistent: 2 }
        );
        assert_eq!(step(13.0, 130.0, 0.1), Decision::Accepted);
    }

    #[test]
    fn a_windowed_fix_the_full_scan_contradicts_is_a_miss() {
        let mut t = Tracker::new(TrackerConfig::default()).unwrap();
        let at = |e: f64| fix_at(frame().to_geo(lp(e, 0.0)), 0.1);
        for k in 0..3 {
            t.predict(k as f64, None).unwrap();
            decide(&mut t, &at(10.0 * k as f64));
        }
        assert_eq!(t.state(), TrackState::Tracking);
        let f = at(30.0); // score 0.8
        t.predict(3.0, None).unwrap();
        let out = t.update_windowed(Some(&f), 0.85).unwrap();
        assert_eq!(out.decision, rejected(Rejection::Contradicted));
        assert_eq!(t.misses(), 1);
        t.predict(4.0, None).unwrap();
        let out = t.update_windowed(Some(&at(40.0)), 0.81).unwrap();
        assert_eq!(out.decision, Decision::Accepted);
        assert_eq!(t.misses(), 0);
        t.predict(5.0, None).unwrap();
        let out = t.update_windowed(Some(&at(50.0)), f32::NAN).unwrap();
        assert_eq!(out.decision, rejected(Rejection::Invalid));
    }

    #[test]
    fn low_confidence_inflates_the_fix_sigma() {
        let c = TrackerConfig::default();
        assert_eq!(fix_var(&c, 0.2), 625.0);
        assert_eq!(fix_var(&c, 0.05), 2500.0);
        assert_eq!(fix_var(&c, 0.0), 625.0 * 16.0);
    }

    #[test]
    fn calibration_is_monotone_and_picks_the_threshold() {
        // P(correct | c) = c / 0.2 for c uniform on [0, 0.2], plus one NaN.
        let mut rng = Rng(99);
        let mut samples: Vec<(f32, bool)> = (0..20_000)
            .map(|_| {
                let c = 0.2 * rng.uniform();
                (c as f32, rng.uniform() < c / 0.2)
            })
            .collect();
        samples.push((f32::NAN, true));
        let cal = Calibration::<10>::fit(0.2, samples.iter().copied()).unwrap();
        assert_eq!(cal.ignored(), 1);
        let p: Vec<f32> = (0..10).map(|i| cal.bin(i).unwrap().probability).collect();
        assert!(p.windows(2).all(|w| w[0] <= w[1]), "{p:?}");
        assert!(cal.bin(10).is_none());
        assert!(cal.probability(0.01) < 0.15 && cal.probability(0.19) > 0.85);
        assert_eq!(cal.probability(f32::NAN), 0.0);
        assert_eq!((cal.probability(5.0), cal.probability(-1.0)), (p[9], p[0]));
        // Accepting c ≥ τ gives a false-fix rate (0.2 − τ)/0.4: ≤ 10 % from τ = 0.16.
        let tau = cal.threshold_for_false_fix_rate(0.1).unwrap();
        let op = cal.operating_point(tau);
        println!("calibration: p = {p:?}, threshold for 10 % false fixes {tau}: {op:?}");
        assert!((0.139..=0.181).contains(&tau), "{tau}");
        assert_eq!(cal.threshold_for_precision(0.9), Some(tau));
        assert!(op.false_fix_rate <= 0.1 && (op.coverage - (0.2 - tau) / 0.2).abs() < 0.03);
        let all = cal.operating_point(0.0);
        assert!((all.coverage - 20_000.0 / 20_001.0).abs() < 1e-6);
        assert!((all.false_fix_rate - 0.5).abs() < 0.02, "{all:?}");
        assert_eq!(cal.operating_point(f32::NAN).coverage, 0.0);
        assert_eq!(cal.threshold_for_false_fix_rate(0.0), None);
    }

    #[test]
    fn pool_adjacent_violators_pools_with_the_prior() {
        let mut s = Vec::new();
        for (c, n_correct) in [(0.5f32, 8), (1.5, 2), (2.5, 9)] {
            s.extend((0..10).map(|i| (c, i < n_correct)));
        }
        let cal = Calibration::<3>::fit(3.0, s).unwrap();
        // Bins 0 and 1 violate (9/12 > 3/12) and pool to 12/24; bin 2 is 10/12.
        assert_eq!((cal.probability(0.0), cal.probability(1.9)), (0.5, 0.5));
        assert!((cal.probability(2.9) - 10.0 / 12.0).abs() < 1e-6);
        let empty = Calibration::<4>::fit(1.0, []).unwrap();
        assert_eq!(empty.probability(0.3), 0.5);
        assert_eq!(empty.threshold_for_false_fix_rate(0.9), None);
        let bad = Err(TrackError::BadParameter);
        assert_eq!(Calibration::<4>::fit(0.0, []), bad);
        assert_eq!(Calibration::<4>::fit(f32::INFINITY, []), bad);
        assert_eq!(Calibration::<4>::fit(1e-45, []), bad);
        assert_eq!(
            Calibration::<0>::fit(1.0, []),
            Err(TrackError::BadParameter)
        );
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;

        type FixIn = Option<(GeoPoint, f32, f32)>;
        type Frame = (bool, f64, FixIn, Option<(f64, f64, f64)>);

        fn geo() -> impl Strategy<Value = GeoPoint> {
            let near = (-50_000i32..50_000, -50_000i32..50_000)
                .prop_map(|(a, b)| GeoPoint::from_e7(303_200_000 + a, 1_203_600_000 + b).unwrap());
            let anywhere = (
                -900_000_000i32..=900_000_000,
                -1_800_000_000i32..=1_800_000_000,
            )
                .prop_map(|(a, b)| GeoPoint::from_e7(a, b).unwrap());
            prop_oneof![near, anywhere]
        }

        fn frame_in() -> impl Strategy<Value = Frame> {
            let sigma = prop_oneof![any::<f64>(), 0.1f64..2.0];
            let odometry = (any::<f64>(), -30.0f64..30.0, sigma);
            (
                any::<bool>(),
                prop_oneof![any::<f64>(), 0.0f64..3.0],
                proptest::option::of((geo(), any::<f32>(), any::<f32>())),
                proptest::option::weighted(0.3, odometry),
            )
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 1 } else { 256 }))]
            #[test]
            fn tracker_never_panics(frames in proptest::collection::vec(frame_in(), 1..80)) {
                let mut t = Tracker::new(TrackerConfig::default()).unwrap();
                let mut now = 0.0f64;
                for (absolute, x, fix, odometry) in frames {
                    let time = if absolute { x } else { now + x.abs() };
                    if t.predict(time, odometry.map(|(e, n, s)| odo(e, n, s))).is_ok() {
                        now = time;
                    }
                    if let Some(w) = t.search_window() {
                        prop_assert!(w.radius_m >= 100.0 && w.radius_m <= 1000.0);
                    }
                    let fix = fix.map(|(p, score, confidence)| Fix { score, ..fix_at(p, confidence) });
                    if let Ok(out) = t.update(fix.as_ref()) {
                        prop_assert_eq!(out.estimate.is_some(), out.state == TrackState::Tracking);
                        if let Some(e) = out.estimate {
                            prop_assert!(e.sigma_m.is_finite() && e.sigma_m <= 150.0);
                            prop_assert!(e.velocity_e_n_mps.iter().all(|v| v.is_finite()));
                        }
                    }
                }
            }

            #[test]
            fn calibration_never_panics(
                max in any::<f32>(),
                samples in proptest::collection::vec((any::<f32>(), any::<bool>()), 0..200),
                q in any::<f32>(),
            ) {
                if let Ok(cal) = Calibration::<7>::fit(max, samples.iter().copied()) {
                    let p: Vec<f32> = (0..7).map(|i| cal.bin(i).unwrap().probability).collect();
                    prop_assert!(p.windows(2).all(|w| w[0] <= w[1]));
                    prop_assert!(p.iter().all(|&x| x > 0.0 && x < 1.0));
                    let _ = (cal.probability(q), cal.threshold_for_false_fix_rate(q));
                    let op = cal.operating_point(q);
                    prop_assert!((0.0..=1.0).contains(&op.coverage));
                    prop_assert!((0.0..=1.0).contains(&op.false_fix_rate));
                }
            }
        }
    }
}
