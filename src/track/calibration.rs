//! Calibration of a fix's confidence: P(correct) per confidence bin and the abstention
//! threshold for a target false-fix rate ([`super::TrackerConfig::min_confidence`]).

use super::TrackError;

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
    use super::super::test_rng::Rng;
    use super::*;
    use std::{println, vec::Vec};

    #[test]
    fn calibration_is_monotone_and_picks_the_threshold() {
        // P(correct | c) = c / 0.2 for c uniform on [0, 0.2], plus one NaN.
        let mut rng = Rng::new(99);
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

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 2 } else { 256 }))]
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
