//! The tracker: gating, the initialisation chain and the Initialising → Tracking → Lost
//! state machine around the Kalman filter of `filter.rs` (see the module docs of
//! [`crate::track`]).

use super::filter::{fix_var, Filter};
use super::{
    pos, Decision, Estimate, Odometry, Rejection, TrackError, TrackOutput, TrackState,
    TrackerConfig, INIT_CAPACITY, MAX_ODOMETRY_MPS,
};
use crate::geo::{haversine_m, GeoPoint, LocalFrame};
use crate::localize::Fix;
use crate::search::GeoWindow;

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
                && full_scan_best.is_none_or(f32::is_finite)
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
            .is_none_or(|k| t_s - k.t_s <= c.init_max_gap_s);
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

#[cfg(test)]
mod tests {
    // The tests need a heap and printing even when the crate is built without `std`.
    extern crate std;
    use super::super::test_rng::Rng;
    use super::*;
    use crate::geo::LocalPoint;
    use std::{println, vec::Vec};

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
        /// The frame by which the initialisation rule must be tracking: the third of three
        /// inlier fixes eligible for the chain (confidence ≥ `init_min_confidence`), each at
        /// most `init_max_gap_s` after the one before, with no eligible outlier between.
        init_due: Option<usize>,
    }

    /// 10 m/s at 1 Hz: straight, a left turn of 3°/s, straight, a right turn of 4°/s
    /// (during the fix gap), straight. Fixes: 25 m Gaussian noise per axis, 10 % outliers
    /// 0.5–2 km away, 5 % below `min_confidence`, none in the gap.
    fn simulate(odometry_in_gap: bool, seed: u64) -> Run {
        let (frame, mut rng) = (frame(), Rng::new(seed));
        let config = TrackerConfig::default();
        let mut tracker = Tracker::new(config).unwrap();
        let (mut run, mut n_raw, mut n_reported) = (Run::default(), 0, 0);
        // The clean chain so far: its length and the frame of its last fix.
        let mut chain: (usize, usize) = (0, 0);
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
            if fix.is_some() && confidence >= config.init_min_confidence {
                chain = if outlier {
                    (0, t)
                } else if chain.0 > 0 && (t - chain.1) as f64 <= config.init_max_gap_s {
                    (chain.0 + 1, t)
                } else {
                    (1, t)
                };
                if chain.0 == config.init_fixes as usize && run.init_due.is_none() {
                    run.init_due = Some(t);
                }
            }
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
            // Tracking starts exactly when the fixes first allow it. (A fixed bound, as the
            // former `first <= 8`, bounds the draws, not the tracker: about 5 % of seeds
            // need longer, under any generator.)
            let first = s.iter().position(is_tracking).unwrap();
            assert_eq!(Some(first), run.init_due, "tracking from frame {first}");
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
        // The seeds of the test above (one under Miri). The error with odometry is bounded
        // per seed; the gain is asserted over the seeds, not per seed: on about 3 % of seeds
        // constant-velocity dead reckoning through the turn happens to end near the truth.
        let seeds = if cfg!(miri) { 1..=1 } else { 1..=16u64 };
        let n = seeds.clone().count() as f64;
        let (mut e0_2, mut e1_2) = (0.0, 0.0);
        for seed in seeds {
            let (without, with) = (simulate(false, seed), simulate(true, seed));
            let (e0, e1) = (without.gap_end_error, with.gap_end_error);
            println!("seed {seed:2}: gap-end error {e0:.0} m without odometry, {e1:.1} m with");
            assert!(e1 < 50.0, "seed {seed}: {e1} vs {e0}");
            (e0_2, e1_2) = (e0_2 + e0 * e0, e1_2 + e1 * e1);
            // Misses still count: the track is reported Lost however good the odometry is.
            assert_eq!(with.states[GAP.end - 1], TrackState::Lost);
        }
        let (e0, e1) = (libm::sqrt(e0_2 / n), libm::sqrt(e1_2 / n));
        println!("all seeds: gap-end RMS error {e0:.0} m without odometry, {e1:.1} m with");
        assert!(e1 < e0 / 3.0, "{e1} vs {e0}");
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
        }
    }
}
