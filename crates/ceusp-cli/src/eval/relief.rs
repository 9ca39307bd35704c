//! Re-ranking over a surface model: a posed frame's best flat-ground candidates, each
//! scored again with the frame rectified over the DSM placed at that candidate.
//!
//! Flat rectification leaves an oblique frame's roofs beside their footprints and its
//! façades on the ground. Over the true heights at the true place, and with the ground the
//! camera could not see masked, the frame looks like the satellite tile again. The true
//! place is what we are looking for, so each candidate is tried as that place: the frame
//! is warped over the DSM as if its centre were the candidate's centre, and the view that
//! agrees with its tile wins. One encode per candidate.

use ceusp_edge::descriptor::dot_i8;
use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use ceusp_edge::rectify::GimbalPose;
use ceusp_edge::search::{Match, TopK};
use ceusp_edge::table::{Gallery, TableView};
use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_encoder::Encoder;
use image::DynamicImage;
use rayon::prelude::*;

use super::{dot_f32, normalised, EvalError, Split};
use crate::imagery::Dsm;

/// A candidate to re-score: the caller's index, its tile centre, its flat-ground score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// The caller's index of the candidate.
    pub index: u32,
    /// Where its tile is centred.
    pub place: GeoPoint,
    /// Its score with the frame rectified over the ground plane.
    pub flat_score: f32,
}

/// One candidate, scored over the surface at its place.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rescored {
    /// The caller's index of the candidate.
    pub index: u32,
    /// Its score with the frame rectified over the surface there.
    pub surface_score: f32,
    /// What it is ranked by: the weighted mean `(surface_score + w·flat_score) / (1 + w)`,
    /// w the [`SurfaceRerank::flat_weight`] (a score on the same scale as both).
    pub score: f32,
    /// Share of the view the camera could not see there.
    pub hidden: f64,
}

/// A frame's pose: the gimbal attitude, the camera spec, the rectification options.
pub type Posed<'p> = (&'p GimbalPose, &'p str, RectifyOptions);

/// Compares a frame's descriptor with candidate `index`: its score.
pub type ScoreFn<'s> = dyn Fn(u32, &[f32]) -> Result<f32, EvalError> + Sync + 's;

/// A placement's descriptor → its score and what goes with it.
type PlacementScore<'s, T> = dyn Fn(&[f32]) -> Result<(f32, T), EvalError> + Sync + 's;

/// A posed frame rectified with its centre placed at `place` on `dsm`
/// ([`preprocess::rectified_over_surface`] at the model's own resolution there; the
/// ground plane where the model has no heights).
pub fn rectified_at(
    dsm: &Dsm,
    img: &DynamicImage,
    (pose, camera, options): Posed<'_>,
    place: GeoPoint,
) -> Result<preprocess::SurfaceView, ceusp_encoder::EncoderError> {
    let at = dsm.around(place);
    let spacing = at.as_ref().map_or(1.0, |a| a.spacing_m());
    let surface = |e: f64, n: f64| at.as_ref().and_then(|a| a.height(e, n));
    preprocess::rectified_over_surface(img, pose, camera, options, &surface, spacing)
}

/// A frame's posed rectification over a DSM.
pub struct SurfaceRerank<'a> {
    /// The surface model.
    pub dsm: &'a Dsm,
    /// Candidates re-scored per frame.
    pub top_k: usize,
    /// Weight of the flat-ground score beside the surface one (0: the surface alone; ≥ 0).
    pub flat_weight: f32,
    /// Search for where the frame sits on a candidate's tile, metres: with S > 0 each
    /// candidate is also tried placed S metres off its centre on a 3 × 3 grid (9 encodes
    /// instead of 1) and keeps its best score. For tables whose tiles lie far apart: the
    /// surface must be placed within a few metres of where the frame is.
    pub search_m: f64,
    /// A measurement, 0 in use: each candidate's surface is placed this many metres off
    /// its tile centre, in a direction drawn per query and candidate (what the spacing of
    /// a table's tiles leaves between a frame's true centre and the nearest tile).
    pub misplace_m: f64,
    /// Side of each surface view before the resize to the model's input, pixels, at most
    /// the frame's shorter side (`None`: that side, as the flat rectification). The surface warp costs per
    /// output pixel, so a 1024-px frame warped at its own size spends most of a
    /// candidate's time on pixels the resize then averages away.
    pub warp_px: Option<u32>,
}

impl SurfaceRerank<'_> {
    /// The frame's descriptor with its centre placed at `place` (over the DSM there, or
    /// the ground plane where the DSM has no heights), and the hidden share.
    pub fn encode_at(
        &self,
        encoder: &Encoder,
        img: &DynamicImage,
        (pose, camera, options): Posed<'_>,
        place: GeoPoint,
    ) -> Result<(Vec<f32>, f64), EvalError> {
        // Never finer than the frame itself: that would only upsample it.
        let frame_px = img.width().min(img.height());
        let options = RectifyOptions {
            out_px: self.warp_px.map(|px| px.min(frame_px)).or(options.out_px),
            ..options
        };
        let v = rectified_at(self.dsm, img, (pose, camera, options), place)?;
        Ok((encoder.encode(&DynamicImage::ImageRgb8(v.rgb))?, v.hidden))
    }

    /// The best score over the placements about `place` ([`search_m`](Self::search_m)),
    /// with the hidden share and what `score` gave beside the score there.
    fn best_placement<T>(
        &self,
        encoder: &Encoder,
        img: &DynamicImage,
        posed: Posed<'_>,
        place: GeoPoint,
        score: &PlacementScore<'_, T>,
    ) -> Result<(f32, f64, T), EvalError> {
        let (d, hidden) = self.encode_at(encoder, img, posed, place)?;
        let (s, extra) = score(&d)?;
        let mut best = (s, hidden, extra);
        if self.search_m > 0.0 {
            let frame = LocalFrame::new(place);
            for (de, dn) in [
                (-1, -1),
                (0, -1),
                (1, -1),
                (-1, 0),
                (1, 0),
                (-1, 1),
                (0, 1),
                (1, 1),
            ] {
                let p = frame.to_geo(LocalPoint {
                    east_m: de as f64 * self.search_m,
                    north_m: dn as f64 * self.search_m,
                });
                let (d, hidden) = self.encode_at(encoder, img, posed, p)?;
                let (s, extra) = score(&d)?;
                if s > best.0 {
                    best = (s, hidden, extra);
                }
            }
        }
        Ok(best)
    }

    /// Re-scores `candidates`: `score(index, descriptor)` compares the frame placed at a
    /// candidate's tile centre with that candidate. Best first; ties keep the given order.
    pub fn rescore(
        &self,
        encoder: &Encoder,
        img: &DynamicImage,
        posed: Posed<'_>,
        candidates: &[Candidate],
        score: &ScoreFn<'_>,
    ) -> Result<Vec<Rescored>, EvalError> {
        let mut out = Vec::with_capacity(candidates.len());
        for c in candidates {
            let (surface_score, hidden, ()) =
                self.best_placement(encoder, img, posed, c.place, &|d| {
                    Ok((score(c.index, d)?, ()))
                })?;
            out.push(Rescored {
                index: c.index,
                surface_score,
                score: self.fused(surface_score, c.flat_score),
                hidden,
            });
        }
        // Stable: equal scores keep the flat ranking's order.
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(out)
    }

    /// A table search's best [`top_k`](Self::top_k) matches re-scored over the surface
    /// (as the table scores: integer dot product × both scales, fused with the flat
    /// score), best first; the rest are dropped. `seen` keeps the candidates already
    /// scored for this frame (by table index), so a second list of the same frame (a
    /// windowed search) encodes only its new ones.
    pub fn rescore_matches<const K: usize>(
        &self,
        encoder: &Encoder,
        table: &TableView<'_>,
        img: &DynamicImage,
        posed: Posed<'_>,
        top: &TopK<K>,
        seen: &mut Vec<(Rescored, i32)>,
    ) -> Result<TopK<K>, EvalError> {
        let k = self.top_k.min(top.len());
        let new: Vec<&Match> = top[..k]
            .iter()
            .filter(|m| !seen.iter().any(|(r, _)| r.index == m.index))
            .collect();
        // The candidates in parallel (a flight's frames come one at a time).
        let scored: Vec<(Rescored, i32)> = new
            .par_iter()
            .map(|m| {
                let entry = table
                    .entry(m.index as usize)
                    .ok_or_else(|| EvalError::BadInput(format!("no table entry {}", m.index)))?;
                let (surface_score, hidden, dot) =
                    self.best_placement(encoder, img, posed, m.position, &|d| {
                        let (codes, scale) = super::query_code(table, d)?;
                        let dot = dot_i8(&codes, entry.codes)
                            .map_err(|e| EvalError::BadInput(e.to_string()))?;
                        Ok((dot as f32 * entry.scale * scale, dot))
                    })?;
                let score = self.fused(surface_score, m.score);
                Ok((
                    Rescored {
                        index: m.index,
                        surface_score,
                        score,
                        hidden,
                    },
                    dot,
                ))
            })
            .collect::<Result<_, EvalError>>()?;
        seen.extend(scored);
        let mut out: Vec<Match> = top[..k]
            .iter()
            .filter_map(|m| {
                let (r, dot) = seen.iter().find(|(r, _)| r.index == m.index)?;
                Some(Match {
                    score: r.score,
                    dot: *dot,
                    ..*m
                })
            })
            .collect();
        // Stable: equal scores keep the flat order.
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(out.into_iter().collect())
    }

    /// What a candidate ranks by: the weighted mean of its surface and flat scores.
    fn fused(&self, surface_score: f32, flat_score: f32) -> f32 {
        (surface_score + self.flat_weight * flat_score) / (1.0 + self.flat_weight)
    }

    /// `place` moved [`misplace_m`](Self::misplace_m) in a direction drawn from
    /// (`query`, `candidate`).
    fn misplaced(&self, place: GeoPoint, query: usize, candidate: u32) -> GeoPoint {
        if self.misplace_m == 0.0 {
            return place;
        }
        // SplitMix64 of the pair: a fixed direction per query and candidate.
        let mut z = (query as u64) << 32 ^ candidate as u64 ^ 0x9e37_79b9_7f4a_7c15;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        let angle = (z ^ (z >> 31)) as f64 / u64::MAX as f64 * std::f64::consts::TAU;
        LocalFrame::new(place).to_geo(LocalPoint {
            east_m: self.misplace_m * angle.cos(),
            north_m: self.misplace_m * angle.sin(),
        })
    }

    /// Every query's flat ranking (its flat-ground descriptor in `queries` against
    /// `gallery`'s, as [`super::rank_exact`] ranks) with its top K re-ranked over the
    /// surface, scored as `rank_exact` scores (cosine). Both cores; `progress` gets the
    /// count done.
    pub fn rerank_exact(
        &self,
        encoder: &Encoder,
        split: &Split,
        (poses, options): (&ceusp_sim::dataset::PoseTable, RectifyOptions),
        queries: &[Vec<f32>],
        gallery: &[Vec<f32>],
        progress: &(dyn Fn(usize) + Sync),
    ) -> Result<Vec<Vec<u32>>, EvalError> {
        if queries.len() != split.queries.len() || gallery.len() != split.gallery.len() {
            return Err(EvalError::BadInput(format!(
                "{} × {} descriptors for {} queries × {} tiles",
                queries.len(),
                gallery.len(),
                split.queries.len(),
                split.gallery.len()
            )));
        }
        let flat = super::rank_exact(queries, gallery);
        let g: Vec<Vec<f32>> = gallery.iter().map(|v| normalised(v)).collect();

        let done = std::sync::atomic::AtomicUsize::new(0);
        split
            .queries
            .par_iter()
            .zip(&flat)
            .enumerate()
            .map(|(qi, (q, ranking))| {
                let flat_q = normalised(&queries[qi]);
                let pose = poses
                    .get(&q.path)
                    .ok_or_else(|| EvalError::MissingPose(q.path.clone()))?;
                let img = preprocess::load_frame(&q.path)?;
                let k = self.top_k.min(ranking.len());
                let candidates: Vec<Candidate> = ranking[..k]
                    .iter()
                    .map(|&i| Candidate {
                        index: i,
                        place: self.misplaced(split.gallery[i as usize].position, qi, i),
                        flat_score: dot_f32(&flat_q, &g[i as usize]),
                    })
                    .collect();
                let score = |i: u32, d: &[f32]| -> Result<f32, EvalError> {
                    let t = g.get(i as usize).ok_or_else(|| {
                        EvalError::BadInput(format!("gallery index {i} out of range"))
                    })?;
                    Ok(dot_f32(&normalised(d), t))
                };
                let posed = (&pose.pose, pose.camera.as_str(), options);
                let top = self.rescore(encoder, &img, posed, &candidates, &score)?;
                let mut out: Vec<u32> = top.iter().map(|r| r.index).collect();
                out.extend_from_slice(&ranking[k..]);
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                Ok(out)
            })
            .collect()
    }
}
