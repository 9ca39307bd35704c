//! Retrieval and localization metrics of the DenseUAV / University-1652 protocol.
//!
//! Shared by the host tests, the evaluation CLI and on-device self-tests, so every
//! number the project reports comes from this one implementation. All arithmetic is
//! `f64` with `libm` (correctly rounded `sqrt`, accurate `exp`): the results agree
//! with a NumPy reference to ~1e-12, far inside the 1e-4 the fixtures demand.
//!
//! Definitions, for one query with a ranking of the gallery (best first):
//! - **Recall@K** (CMC): 1 if a *good* item (same location) is among the first K after
//!   *junk* items are removed; averaged over queries.
//! - **AP**: DenseUAV's trapezoid rule — for the i-th good item (0-based) at rank rᵢ
//!   (0-based, junk removed): `precision = (i+1)/(rᵢ+1)`, `old = i/rᵢ` (1 if rᵢ = 0),
//!   `AP += (1/n_good)·(old + precision)/2`.
//! - **SDM@K**: with dⱼ the Euclidean distance in *degrees* between the query's
//!   `[lon, lat]` and the j-th ranked item's (j = 1..K), and weights `K − j + 1`:
//!   `SDM@K = Σ (K−j+1)·exp(−5000·dⱼ) / Σ (K−j+1)`. Junk items are not removed
//!   (DenseUAV ranks the raw index). Fewer than K items: the sums run over those present.
//! - **MA@m**: 1 if the top-1 item lies within m metres (haversine) of the query.
//!
//! Queries without any good item are skipped (counted in [`Summary::skipped`]), as
//! University-1652's code does.

use crate::geo::{haversine_m, GeoPoint};

/// DenseUAV's distance scale `s` in `exp(−s·d)`, per degree.
pub const SDM_SCALE: f64 = 5000.0;

/// The K values [`Evaluator`] reports SDM@K for.
pub const SDM_KS: [usize; 4] = [1, 3, 5, 10];

/// The thresholds, metres, [`Evaluator`] reports MA@m for.
pub const MA_THRESHOLDS_M: [f64; 4] = [5.0, 10.0, 20.0, 50.0];

/// The outcome of one query's ranking.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RankingOutcome {
    /// Rank (0-based, junk removed) of the first good item; `None` if there is none.
    pub first_good_rank: Option<usize>,
    /// Average precision (0 if there is no good item).
    pub average_precision: f64,
}

/// Recall position and AP of one ranking.
///
/// `ranking` lists gallery indices best first; `is_good` / `is_junk` classify them.
pub fn rank_outcome(
    ranking: &[u32],
    is_good: impl Fn(u32) -> bool,
    is_junk: impl Fn(u32) -> bool,
) -> RankingOutcome {
    let n_good = ranking
        .iter()
        .filter(|&&g| is_good(g) && !is_junk(g))
        .count();
    let mut out = RankingOutcome {
        first_good_rank: None,
        average_precision: 0.0,
    };
    if n_good == 0 {
        return out;
    }
    let d_recall = 1.0 / n_good as f64;
    let (mut rank, mut i) = (0usize, 0usize);
    for &g in ranking {
        if is_junk(g) {
            continue;
        }
        if is_good(g) {
            if out.first_good_rank.is_none() {
                out.first_good_rank = Some(rank);
            }
            let precision = (i + 1) as f64 / (rank + 1) as f64;
            let old = if rank == 0 {
                1.0
            } else {
                i as f64 / rank as f64
            };
            out.average_precision += d_recall * (old + precision) / 2.0;
            i += 1;
        }
        rank += 1;
    }
    out
}

/// Euclidean distance in degrees between two points as DenseUAV computes it: over `[lon, lat]`.
pub fn degree_distance(a: GeoPoint, b: GeoPoint) -> f64 {
    let dlon = a.lon_deg() - b.lon_deg();
    let dlat = a.lat_deg() - b.lat_deg();
    libm::sqrt(dlon * dlon + dlat * dlat)
}

/// SDM@K of one query from the positions of its ranked items (best first).
///
/// Returns 0 for `k == 0` or an empty ranking.
pub fn sdm_at_k(query: GeoPoint, ranked: impl IntoIterator<Item = GeoPoint>, k: usize) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (j, p) in ranked.into_iter().take(k).enumerate() {
        let w = (k - j) as f64;
        num += w * libm::exp(-SDM_SCALE * degree_distance(query, p));
        den += w;
    }
    if den == 0.0 {
        0.0
    } else {
        num / den
    }
}

/// Accumulates metrics over queries without allocating.
///
/// `R` bounds the recall ranks kept: Recall@K is available for K ≤ `R`.
#[derive(Clone, Debug)]
pub struct Evaluator<const R: usize> {
    gallery_len: usize,
    queries: u32,
    skipped: u32,
    first_good_at: [u32; R],
    ap_sum: f64,
    sdm_sum: [f64; SDM_KS.len()],
    ma_hits: [u32; MA_THRESHOLDS_M.len()],
    top1_error_sum_m: f64,
}

impl<const R: usize> Evaluator<R> {
    /// An evaluator for rankings over a gallery of `gallery_len` items.
    pub fn new(gallery_len: usize) -> Self {
        Evaluator {
            gallery_len,
            queries: 0,
            skipped: 0,
            first_good_at: [0; R],
            ap_sum: 0.0,
            sdm_sum: [0.0; SDM_KS.len()],
            ma_hits: [0; MA_THRESHOLDS_M.len()],
            top1_error_sum_m: 0.0,
        }
    }

    /// Adds one query: its ranking (best first; at least the first `max(SDM_KS)` items
    /// for SDM, all of them for exact AP), the good/junk classes, the query position and
    /// the gallery positions. Returns the query's outcome.
    pub fn add_query(
        &mut self,
        ranking: &[u32],
        is_good: impl Fn(u32) -> bool,
        is_junk: impl Fn(u32) -> bool,
        query_position: GeoPoint,
        gallery_position: impl Fn(u32) -> GeoPoint,
    ) -> RankingOutcome {
        let out = rank_outcome(ranking, is_good, is_junk);
        let Some(rank) = out.first_good_rank else {
            self.skipped += 1;
            return out;
        };
        self.queries += 1;
        if rank < R {
            self.first_good_at[rank] += 1;
        }
        self.ap_sum += out.average_precision;
        for (s, &k) in self.sdm_sum.iter_mut().zip(&SDM_KS) {
            *s += sdm_at_k(
                query_position,
                ranking.iter().map(|&g| gallery_position(g)),
                k,
            );
        }
        if let Some(&top) = ranking.first() {
            let err = haversine_m(query_position, gallery_position(top));
            self.top1_error_sum_m += err;
            for (h, &t) in self.ma_hits.iter_mut().zip(&MA_THRESHOLDS_M) {
                if err <= t {
                    *h += 1;
                }
            }
        }
        out
    }

    /// The metrics so far.
    pub fn summary(&self) -> Summary<'_, R> {
        Summary { ev: self }
    }
}

/// Read-only view of an [`Evaluator`]'s averages (all in [0, 1] except errors in metres).
#[derive(Clone, Copy, Debug)]
pub struct Summary<'a, const R: usize> {
    ev: &'a Evaluator<R>,
}

impl<const R: usize> Summary<'_, R> {
    fn mean(&self, sum: f64) -> f64 {
        if self.ev.queries == 0 {
            0.0
        } else {
            sum / self.ev.queries as f64
        }
    }

    /// Queries counted.
    pub fn queries(&self) -> u32 {
        self.ev.queries
    }

    /// Queries skipped for having no good item.
    pub fn skipped(&self) -> u32 {
        self.ev.skipped
    }

    /// Recall@K, or `None` if `k` is 0 or beyond the ranks kept (`R`).
    pub fn recall_at(&self, k: usize) -> Option<f64> {
        if k == 0 || k > R {
            return None;
        }
        let hits: u32 = self.ev.first_good_at[..k].iter().sum();
        Some(self.mean(hits as f64))
    }

    /// Recall@top1%, DenseUAV's `CMC[round(0.01 · gallery)]`: the first good tile within
    /// the top round(1 % of the gallery) + 1 (CMC is 0-based; round half to even, as
    /// Python's `round`). A 1,206-tile gallery counts the top 13.
    pub fn recall_at_top1_percent(&self) -> Option<f64> {
        let k = libm::rint(self.ev.gallery_len as f64 * 0.01) as usize + 1;
        self.recall_at(k)
    }

    /// Mean average precision.
    pub fn ap(&self) -> f64 {
        self.mean(self.ev.ap_sum)
    }

    /// Mean SDM@K for K in [`SDM_KS`], else `None`.
    pub fn sdm_at(&self, k: usize) -> Option<f64> {
        let i = SDM_KS.iter().position(|&x| x == k)?;
        Some(self.mean(self.ev.sdm_sum[i]))
    }

    /// MA@m for m in [`MA_THRESHOLDS_M`], else `None`.
    pub fn ma_at(&self, metres: f64) -> Option<f64> {
        let i = MA_THRESHOLDS_M.iter().position(|&x| x == metres)?;
        Some(self.mean(self.ev.ma_hits[i] as f64))
    }

    /// Mean top-1 error, metres.
    pub fn mean_top1_error_m(&self) -> f64 {
        self.mean(self.ev.top1_error_sum_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gp(lat: f64, lon: f64) -> GeoPoint {
        GeoPoint::from_degrees(lat, lon).unwrap()
    }

    #[test]
    fn ap_hand_computed() {
        // Goods at ranks 1 and 3 of [5, 7, 8, 9]: good = {7, 9}.
        // i=0, r=1: p = 1/2, old = 0/1 → 0.25 · 1/2 ... AP = ½·(0 + ½)/2 + ½·(1/3 + 2/4)/2
        let o = rank_outcome(&[5, 7, 8, 9], |g| g == 7 || g == 9, |_| false);
        assert_eq!(o.first_good_rank, Some(1));
        let expect = 0.5 * (0.0 + 0.5) / 2.0 + 0.5 * (1.0 / 3.0 + 0.5) / 2.0;
        assert!((o.average_precision - expect).abs() < 1e-15);
        // Perfect ranking → AP 1.
        let o = rank_outcome(&[1, 2, 3], |g| g <= 2, |_| false);
        assert_eq!(o.average_precision, 1.0);
        // Junk is removed before ranking.
        let o = rank_outcome(&[4, 1], |g| g == 1, |g| g == 4);
        assert_eq!(o.first_good_rank, Some(0));
        assert_eq!(o.average_precision, 1.0);
        // No good item.
        let o = rank_outcome(&[4, 1], |_| false, |_| false);
        assert_eq!(
            o,
            RankingOutcome {
                first_good_rank: None,
                average_precision: 0.0
            }
        );
    }

    #[test]
    fn sdm_hand_computed() {
        let q = gp(30.0, 120.0);
        assert_eq!(sdm_at_k(q, [q], 1), 1.0);
        // One item 1e-4° east: exp(-0.5).
        let e = gp(30.0, 120.0001);
        assert!((sdm_at_k(q, [e], 1) - libm::exp(-0.5)).abs() < 1e-9);
        // K=3: weights 3,2,1 over [exact, 1e-4° east, 1e-3° north].
        let n = gp(30.001, 120.0);
        let want = (3.0 + 2.0 * libm::exp(-0.5) + libm::exp(-5.0)) / 6.0;
        assert!((sdm_at_k(q, [q, e, n], 3) - want).abs() < 1e-9);
        assert_eq!(sdm_at_k(q, [q], 0), 0.0);
    }

    #[test]
    fn evaluator_aggregates() {
        let pos = [gp(30.0, 120.0), gp(30.001, 120.0), gp(30.002, 120.0)];
        let mut ev: Evaluator<3> = Evaluator::new(3);
        ev.add_query(
            &[0, 1, 2],
            |g| g == 0,
            |_| false,
            pos[0],
            |g| pos[g as usize],
        );
        ev.add_query(
            &[0, 1, 2],
            |g| g == 1,
            |_| false,
            pos[1],
            |g| pos[g as usize],
        );
        ev.add_query(
            &[0, 1, 2],
            |_| false,
            |_| false,
            pos[1],
            |g| pos[g as usize],
        );
        let s = ev.summary();
        assert_eq!((s.queries(), s.skipped()), (2, 1));
        assert_eq!(s.recall_at(1), Some(0.5));
        assert_eq!(s.recall_at(2), Some(1.0));
        assert_eq!(s.recall_at(4), None);
        assert_eq!(s.recall_at_top1_percent(), Some(0.5));
        assert!((s.ap() - (1.0 + 0.25) / 2.0).abs() < 1e-12);
        assert_eq!(s.sdm_at(2), None);
        assert_eq!(s.ma_at(5.0), Some(0.5));
        assert!((s.mean_top1_error_m() - 111.195 / 2.0).abs() < 0.01);
    }

    /// DenseUAV's `CMC[round(0.01 · 1206)]` = CMC[12]: a first good tile at 0-based rank
    /// 12 (the 13th) counts, at rank 13 it does not; 1,250 tiles round half to even (12).
    #[test]
    fn recall_at_top1_percent_is_denseuav_cmc_index() {
        for (gallery, last_counted) in [(1206u32, 12u32), (1250, 12), (1350, 14), (40, 0)] {
            let ranking: std::vec::Vec<u32> = (0..gallery).collect();
            let p = gp(30.0, 120.0);
            let mut ev: Evaluator<16> = Evaluator::new(gallery as usize);
            for good in [last_counted, last_counted + 1] {
                ev.add_query(&ranking, |g| g == good, |_| false, p, |_| p);
            }
            assert_eq!(
                ev.summary().recall_at_top1_percent(),
                Some(0.5),
                "gallery {gallery}"
            );
        }
    }
}
