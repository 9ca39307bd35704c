//! From the top-K matches to a position fix.
//!
//! ## The estimator
//! Neighbouring satellite tiles overlap (DenseUAV samples them densely), so the best few
//! matches usually form one cluster around the true position, and averaging them beats
//! the best tile alone. A far-away match is a different hypothesis, not a neighbour, and
//! must not be averaged in (the mean of two distant modes lies between them, where
//! neither is). Hence:
//!
//! 1. the *cluster* is every match within `cluster_radius_m` of the best one;
//! 2. weights `wᵢ = exp((sᵢ − s₁)/τ)` (τ = `temperature`; the best tile weighs 1);
//! 3. the position is the weighted mean of the cluster's tile centres, in a local metric
//!    frame about the best tile;
//! 4. the *margin* is `s₁ − s_out`, where `s_out` is the best score outside the cluster —
//!    the strongest competing place. If every match is in the cluster, the competing
//!    place scored at most the K-th score, so `s₁ − s_K` is used (a lower bound).
//!
//! `confidence` is the margin, in cosine units: 0 means two places match equally well.
//! It is not a probability; the tracker calibrates it for abstention.

use core::fmt;

use crate::geo::{GeoPoint, LocalFrame, LocalPoint};
use crate::search::Match;

/// A position estimate for one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Fix {
    /// Estimated position (weighted mean of the best cluster).
    pub position: GeoPoint,
    /// The best-scoring tile.
    pub best_tile: u32,
    /// The best tile's centre.
    pub best_position: GeoPoint,
    /// The best score (estimated cosine).
    pub score: f32,
    /// Best score minus the best score of a competing place (see the module docs).
    pub confidence: f32,
    /// How many matches were averaged.
    pub support: u8,
}

/// Why no fix could be made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LocalizeError {
    /// The search returned nothing (empty table or empty window).
    NoMatches,
    /// A parameter is not finite or not positive.
    BadParameter,
    /// A match's score is NaN or infinite (scores from [`crate::search`] never are: their
    /// scales are bounded); no fix is made from it.
    NonFiniteScore,
}

impl fmt::Display for LocalizeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LocalizeError::NoMatches => f.write_str("no matches to localize from"),
            LocalizeError::BadParameter => {
                f.write_str("localizer parameters must be finite and positive")
            }
            LocalizeError::NonFiniteScore => f.write_str("a match score is NaN or infinite"),
        }
    }
}

impl core::error::Error for LocalizeError {}

impl crate::Error for LocalizeError {
    fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::InvalidInput
    }
}

/// Parameters of the estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Localizer {
    /// Matches within this distance of the best one are averaged, metres.
    pub cluster_radius_m: f64,
    /// Softness τ of the score weighting, cosine units.
    pub temperature: f32,
}

impl Default for Localizer {
    /// 60 m (about the footprint of a DenseUAV tile at 80 m altitude) and τ = 0.02.
    fn default() -> Self {
        Localizer {
            cluster_radius_m: 60.0,
            temperature: 0.02,
        }
    }
}

impl Localizer {
    /// Estimates a fix from matches sorted best first (as [`crate::search::top_k`] returns).
    pub fn fix(&self, matches: &[Match]) -> Result<Fix, LocalizeError> {
        let radius_ok = self.cluster_radius_m >= 0.0 && self.cluster_radius_m.is_finite();
        let temperature_ok = self.temperature > 0.0 && self.temperature.is_finite();
        if !radius_ok || !temperature_ok {
            return Err(LocalizeError::BadParameter);
        }
        let best = matches.first().ok_or(LocalizeError::NoMatches)?;
        if matches.iter().any(|m| !m.score.is_finite()) {
            return Err(LocalizeError::NonFiniteScore);
        }
        let frame = LocalFrame::new(best.position);
        let (mut sw, mut se, mut sn) = (0.0f64, 0.0f64, 0.0f64);
        let mut support = 0u8;
        let mut competitor: Option<f32> = None;
        for m in matches {
            let l = frame.to_local(m.position);
            if l.distance_m(&LocalPoint::default()) <= self.cluster_radius_m {
                let w = libm::expf((m.score - best.score) / self.temperature) as f64;
                sw += w;
                se += w * l.east_m;
                sn += w * l.north_m;
                support = support.saturating_add(1);
            } else if competitor.is_none() {
                competitor = Some(m.score);
            }
        }
        let last = matches.last().map_or(best.score, |m| m.score);
        let confidence = best.score - competitor.unwrap_or(last);
        // sw ≥ 1: the best match is always in its own cluster with weight exp(0) = 1.
        let position = frame.to_geo(LocalPoint {
            east_m: se / sw,
            north_m: sn / sw,
        });
        Ok(Fix {
            position,
            best_tile: best.tile_id,
            best_position: best.position,
            score: best.score,
            confidence,
            support,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::haversine_m;

    fn m(tile: u32, lat: f64, lon: f64, score: f32) -> Match {
        Match {
            index: tile,
            tile_id: tile,
            position: GeoPoint::from_degrees(lat, lon).unwrap(),
            score,
            dot: 0,
        }
    }

    #[test]
    fn non_finite_scores_never_become_a_fix() {
        let l = Localizer::default();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let first = [m(1, 30.0, 120.0, bad), m(2, 30.0, 120.001, 0.5)];
            assert_eq!(l.fix(&first), Err(LocalizeError::NonFiniteScore));
            let later = [m(1, 30.0, 120.0, 0.9), m(2, 30.0, 120.001, bad)];
            assert_eq!(l.fix(&later), Err(LocalizeError::NonFiniteScore));
        }
    }

    #[test]
    fn averages_cluster_ignores_far_mode() {
        let l = Localizer::default();
        // Two equally good neighbours 40 m apart, a far competitor 1.1 km away.
        let ms = [
            m(1, 30.0, 120.0, 0.9),
            m(2, 30.0, 120.000416, 0.9),
            m(3, 30.01, 120.0, 0.85),
        ];
        let fix = l.fix(&ms).unwrap();
        assert_eq!(fix.best_tile, 1);
        assert_eq!(fix.support, 2);
        let mid = GeoPoint::from_degrees(30.0, 120.000208).unwrap();
        assert!(
            haversine_m(fix.position, mid) < 0.05,
            "{}",
            haversine_m(fix.position, mid)
        );
        assert!((fix.confidence - 0.05).abs() < 1e-6);
    }

    #[test]
    fn weights_follow_scores() {
        let l = Localizer {
            cluster_radius_m: 100.0,
            temperature: 0.02,
        };
        let ms = [m(1, 30.0, 120.0, 0.9), m(2, 30.0005, 120.0, 0.8)];
        let fix = l.fix(&ms).unwrap();
        // w2 = e^-5: the estimate moves 55.6 m · e^-5/(1+e^-5) ≈ 0.37 m north.
        let d = haversine_m(fix.position, ms[0].position);
        assert!((d - 0.372).abs() < 0.01, "{d}");
        // All in the cluster: margin falls back to s1 - sK.
        assert!((fix.confidence - 0.1).abs() < 1e-6);
    }

    #[test]
    fn errors() {
        assert_eq!(Localizer::default().fix(&[]), Err(LocalizeError::NoMatches));
        let bad = Localizer {
            cluster_radius_m: 10.0,
            temperature: 0.0,
        };
        assert_eq!(
            bad.fix(&[m(1, 0.0, 0.0, 1.0)]),
            Err(LocalizeError::BadParameter)
        );
        let one = Localizer::default().fix(&[m(1, 0.0, 0.0, 1.0)]).unwrap();
        assert_eq!(one.confidence, 0.0);
        assert_eq!(one.position, one.best_position);
    }
}
