//! Sequential localization over a flight: every frame is localized
//! twice against the same table — alone (full scan, the per-frame fix) and through the
//! [`Tracker`] (search window from the prediction, gating, abstention) — and both are
//! scored in metres against the flight's ground truth.
//!
//! A flight directory is what `ceusp sim flight` writes (or a real log in the same
//! layout): `trajectory.csv` with `frame,time_s,lat,lon,…,file` columns and the frames.
//! A log that also carries the gimbal attitude (`gimbal_pitch,gimbal_roll,gimbal_yaw,
//! agl_m,camera`, as in `pose.csv`) has every frame rectified to a north-up nadir view
//! before encoding; the matched ground point is then mapped back to the drone, which is
//! what the tracker follows and what is scored.
//!
//! ```no_run
//! use ceusp_encoder::{Encoder, InputContract};
//! use ceusp_cli::eval::flight::{self, Attitude, FlyOptions};
//! let frames = flight::read_trajectory("flight".as_ref())?;
//! let enc = Encoder::load("models/bundled/ceusp_edge_int8.onnx".as_ref(), InputContract::new(224))?;
//! let rectify = Attitude::Rectify(Default::default()); // frames logged with a gimbal attitude
//! let d = flight::encode_frames(&enc, &frames, rectify, None, &|_| {})?;
//! let table = std::fs::read("table.bin")?;
//! let run = flight::fly(&table, &frames, &d, &FlyOptions::default())?;
//! let s = flight::summarize(&run, &FlyOptions::default());
//! println!("per frame {:.1} m, tracked {:.1} m (median)", s.raw.median_m, s.tracked.median_m);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{percentile, EvalError};
use ceusp_edge::geo::{haversine_m, GeoPoint, LocalFrame, LocalPoint};
use ceusp_edge::localize::{Fix, Localizer};
use ceusp_edge::rectify::GimbalPose;
use ceusp_edge::search::{top_k, GeoWindow, QueryBuf, TopK};
use ceusp_edge::table::TableView;
use ceusp_edge::track::{
    Calibration, Decision, Estimate, Odometry, TrackState, Tracker, TrackerConfig,
};
use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_encoder::Encoder;
use ceusp_sim::dataset::FramePose;
use ceusp_sim::flight::GIMBAL_COLUMNS;
use ceusp_sim::rng::Rng;
use rayon::prelude::*;

/// Matches the localizer sees per frame.
pub const TOP_K: usize = 16;

/// Matches a frame's search keeps, the most a surface re-rank can score again; the
/// localizer sees the best [`TOP_K`] of them after it.
pub const RERANK_POOL: usize = 32;

/// Bins of the confidence calibration (over `[0, CALIBRATION_MAX]`).
pub const CALIBRATION_BINS: usize = 20;
/// Upper end of the calibrated confidence range (cosine margin; larger values share
/// the last bin).
pub const CALIBRATION_MAX: f32 = 0.2;

/// Seed of the simulated odometry noise ([`FlyOptions::odometry_sigma_mps`]).
const ODOMETRY_NOISE_SEED: u64 = 0x0d0e_7e12;

/// One frame of a flight log.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightFrame {
    /// Frame number.
    pub index: usize,
    /// Seconds since the start.
    pub time_s: f64,
    /// True position.
    pub truth: GeoPoint,
    /// The image.
    pub path: PathBuf,
    /// The gimbal attitude, when the log has [`GIMBAL_COLUMNS`].
    pub pose: Option<FramePose>,
}

/// Reads `dir/trajectory.csv` (header with at least `frame`, `time_s`, `lat`, `lon`,
/// `file`; file names relative to `dir`; with all of [`GIMBAL_COLUMNS`] or none).
pub fn read_trajectory(dir: &Path) -> Result<Vec<FlightFrame>, EvalError> {
    let csv = dir.join("trajectory.csv");
    let text = std::fs::read_to_string(&csv).map_err(|source| EvalError::Io {
        path: csv.clone(),
        source,
    })?;
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = lines
        .next()
        .map(|(_, h)| h.split(',').map(str::trim).collect())
        .unwrap_or_default();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| EvalError::BadCsv {
                path: csv.clone(),
                line: 1,
                reason: format!("no `{name}` column"),
            })
    };
    let (c_frame, c_time, c_lat, c_lon, c_file) = (
        col("frame")?,
        col("time_s")?,
        col("lat")?,
        col("lon")?,
        col("file")?,
    );
    let attitude: Vec<Option<usize>> = GIMBAL_COLUMNS
        .iter()
        .map(|c| header.iter().position(|h| h == c))
        .collect();
    let attitude: Option<Vec<usize>> = match attitude.iter().filter(|c| c.is_some()).count() {
        0 => None,
        n if n == GIMBAL_COLUMNS.len() => Some(attitude.into_iter().flatten().collect()),
        _ => {
            let missing: Vec<&str> = GIMBAL_COLUMNS
                .iter()
                .zip(&attitude)
                .filter(|(_, c)| c.is_none())
                .map(|(n, _)| *n)
                .collect();
            return Err(EvalError::BadCsv {
                path: csv.clone(),
                line: 1,
                reason: format!(
                    "the gimbal attitude needs all of `{}`; missing `{}`",
                    GIMBAL_COLUMNS.join(","),
                    missing.join(",")
                ),
            });
        }
    };
    let mut out: Vec<FlightFrame> = Vec::new();
    for (n, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = |reason: String| EvalError::BadCsv {
            path: csv.clone(),
            line: n + 1,
            reason,
        };
        let get = |c: usize| {
            cols.get(c)
                .copied()
                .ok_or_else(|| bad("too few columns".into()))
        };
        let num = |c: usize| -> Result<f64, EvalError> {
            get(c)?
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("column {} is not a number", c + 1)))
        };
        let index = get(c_frame)?
            .parse::<usize>()
            .map_err(|_| bad("frame is not an integer".into()))?;
        let time_s = num(c_time)?;
        if out.last().is_some_and(|f| time_s < f.time_s) {
            return Err(bad("time goes backwards".into()));
        }
        let truth =
            GeoPoint::from_degrees(num(c_lat)?, num(c_lon)?).map_err(|e| bad(e.to_string()))?;
        let path = dir.join(get(c_file)?);
        if !path.is_file() {
            return Err(EvalError::MissingFile(path));
        }
        let pose = match &attitude {
            None => None,
            Some(c) => {
                let pose = GimbalPose {
                    pitch_deg: num(c[0])?,
                    roll_deg: num(c[1])?,
                    yaw_deg: num(c[2])?,
                    agl_m: num(c[3])?,
                };
                let row = FramePose::checked(pose, get(c[4])?)
                    .map_err(|reason| bad(format!("gimbal attitude, {reason}")))?;
                Some(row)
            }
        };
        out.push(FlightFrame {
            index,
            time_s,
            truth,
            path,
            pose,
        });
    }
    if out.is_empty() {
        return Err(EvalError::BadInput(format!("{}: no frames", csv.display())));
    }
    Ok(out)
}

/// Gaussian blur (σ in model-input pixels) applied to spoiled frames: a frame smeared by
/// motion or a dirty lens, that still goes through the whole pipeline.
pub const SPOIL_BLUR_SIGMA: f32 = 6.0;

/// One encoded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct EncodedFrame {
    /// The descriptor.
    pub descriptor: Vec<f32>,
    /// For a rectified frame: the matched ground point (the rectified view's centre)
    /// relative to the drone, metres east and north. `None`: the frame is matched as
    /// shot, and its fix is the drone's position.
    pub ground_offset_m: Option<(f64, f64)>,
    /// For a rectified frame: frame pixels per model-input pixel at its footprint's
    /// coarsest point ([`GroundView::frame_px_per_cell`](ceusp_edge::rectify::GroundView::frame_px_per_cell)).
    pub frame_px_per_input_px: Option<f64>,
}

/// How [`encode_frames`] treats frames with a gimbal attitude.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Attitude {
    /// Rectify them with these options (the default: `locate --pose`'s footprint).
    Rectify(RectifyOptions),
    /// Match every frame as shot, ignoring the attitude (to measure what rectification
    /// buys).
    #[default]
    Ignore,
}

/// The frames' descriptors, in order, both cores in parallel; frames whose index is in
/// `spoil` are blurred (see [`SPOIL_BLUR_SIGMA`]) after any rectification, before
/// encoding.
pub fn encode_frames(
    encoder: &Encoder,
    frames: &[FlightFrame],
    attitude: Attitude,
    spoil: Option<Range<usize>>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<EncodedFrame>, EvalError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let size = encoder.contract().size;
    frames
        .par_iter()
        .map(|f| {
            let img = preprocess::load_frame(&f.path)?;
            let (img, ground_offset_m, frame_px_per_input_px) = match (&f.pose, attitude) {
                (Some(p), Attitude::Rectify(options)) => {
                    let (rgb, view) = preprocess::rectified(&img, &p.pose, &p.camera, options)
                        .map_err(|e| e.with_path(&f.path))?;
                    (
                        image::DynamicImage::ImageRgb8(rgb),
                        Some(view.centre_offset_m()),
                        view.frame_px_per_cell(size).ok(),
                    )
                }
                _ => (img, None, None),
            };
            let mut rgb = preprocess::rgb_resized(&img, size);
            if spoil.as_ref().is_some_and(|r| r.contains(&f.index)) {
                rgb = image::imageops::blur(&rgb, SPOIL_BLUR_SIGMA);
            }
            let descriptor = encoder.encode_rgb8(rgb.as_raw())?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok(EncodedFrame {
                descriptor,
                ground_offset_m,
                frame_px_per_input_px,
            })
        })
        .collect()
}

/// `p` moved by `(east, north)` metres.
fn offset(p: GeoPoint, (east_m, north_m): (f64, f64)) -> GeoPoint {
    LocalFrame::new(p).to_geo(LocalPoint { east_m, north_m })
}

/// How a flight is localized and scored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlyOptions {
    /// The tracker (its `min_confidence` is the abstention threshold).
    pub tracker: TrackerConfig,
    /// The per-frame estimator.
    pub localizer: Localizer,
    /// A fix farther than this from the truth is a false fix, metres.
    pub false_fix_m: f64,
    /// Simulated autopilot velocity: the true velocity (central difference of the
    /// trajectory) plus Gaussian noise of this standard deviation per axis, m/s, fused by
    /// the tracker (see [`Tracker::predict`]). `None`: vision only.
    pub odometry_sigma_mps: Option<f64>,
}

impl Default for FlyOptions {
    /// Default tracker and localizer; a false fix is one more than 100 m off.
    fn default() -> Self {
        FlyOptions {
            tracker: TrackerConfig::default(),
            localizer: Localizer::default(),
            false_fix_m: 100.0,
            odometry_sigma_mps: None,
        }
    }
}

/// What happened on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameResult {
    /// Frame number.
    pub index: usize,
    /// Seconds since the start.
    pub time_s: f64,
    /// True position.
    pub truth: GeoPoint,
    /// The per-frame fix from a full scan (the baseline).
    pub raw: Option<Fix>,
    /// The fix the tracked pipeline made in its search window (or full scan).
    pub windowed: Option<Fix>,
    /// The tracker's output: `Some` only while tracking (else it abstains).
    pub tracked: Option<Estimate>,
    /// Tracker state after the frame.
    pub state: TrackState,
    /// What the tracker did with the fix.
    pub decision: Decision,
    /// Radius of the search window, metres (`None`: full scan).
    pub window_m: Option<f64>,
    /// The rectified view's centre relative to the drone, metres east and north
    /// ([`EncodedFrame::ground_offset_m`]); the fixes above are the drone's.
    pub ground_offset_m: Option<(f64, f64)>,
}

impl FrameResult {
    /// Error of the per-frame fix, metres.
    pub fn raw_error_m(&self) -> Option<f64> {
        self.raw.map(|f| haversine_m(f.position, self.truth))
    }

    /// The ground point the per-frame fix matched (the drone's fix plus the view's
    /// offset; the fix itself for frames matched as shot).
    pub fn raw_matched_ground(&self) -> Option<GeoPoint> {
        self.raw
            .map(|f| offset(f.position, self.ground_offset_m.unwrap_or((0.0, 0.0))))
    }

    /// Error of the tracked estimate, metres.
    pub fn tracked_error_m(&self) -> Option<f64> {
        self.tracked.map(|e| haversine_m(e.position, self.truth))
    }
}

/// A surface model to re-rank each posed frame's candidates over
/// ([`super::relief`]), with the encoder and rectification the frames went through.
pub struct FlightSurface<'a> {
    /// The re-rank.
    pub rerank: super::relief::SurfaceRerank<'a>,
    /// The encoder the descriptors came from.
    pub encoder: &'a Encoder,
    /// The frames' rectification options.
    pub options: RectifyOptions,
}

/// Localizes every frame alone and through the tracker (see the module docs).
pub fn fly(
    table_image: &[u8],
    frames: &[FlightFrame],
    encoded: &[EncodedFrame],
    opts: &FlyOptions,
) -> Result<Vec<FrameResult>, EvalError> {
    fly_with(table_image, frames, encoded, opts, None)
}

/// [`fly`] with each posed frame's candidates (all-table and windowed) re-ranked over a
/// surface model first.
pub fn fly_over_surface(
    table_image: &[u8],
    frames: &[FlightFrame],
    encoded: &[EncodedFrame],
    opts: &FlyOptions,
    surface: &FlightSurface<'_>,
) -> Result<Vec<FrameResult>, EvalError> {
    fly_with(table_image, frames, encoded, opts, Some(surface))
}

fn fly_with(
    table_image: &[u8],
    frames: &[FlightFrame],
    encoded: &[EncodedFrame],
    opts: &FlyOptions,
    surface: Option<&FlightSurface<'_>>,
) -> Result<Vec<FrameResult>, EvalError> {
    if frames.len() != encoded.len() {
        return Err(EvalError::BadInput(format!(
            "{} frames but {} descriptors",
            frames.len(),
            encoded.len()
        )));
    }
    if let Some(sigma) = opts.odometry_sigma_mps {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(EvalError::BadInput(format!(
                "odometry sigma must be a finite number > 0 m/s, got {sigma}"
            )));
        }
    }
    if !(opts.false_fix_m.is_finite() && opts.false_fix_m > 0.0) {
        return Err(EvalError::BadInput(format!(
            "the false-fix distance must be a finite number > 0 m, got {}",
            opts.false_fix_m
        )));
    }
    let table = TableView::parse(table_image)?;
    let mut tracker = Tracker::new(opts.tracker)?;
    let mut out = Vec::with_capacity(frames.len());
    let Some(first) = frames.first() else {
        return Ok(out);
    };
    let frame = ceusp_edge::geo::LocalFrame::new(first.truth);
    // The simulated odometry noise: standard normal samples, the same on every run.
    let mut noise = Rng::new(ODOMETRY_NOISE_SEED);
    for (i, (f, e)) in frames.iter().zip(encoded).enumerate() {
        let odometry = opts.odometry_sigma_mps.and_then(|sigma| {
            let (a, b) = (
                &frames[i.saturating_sub(1)],
                &frames[(i + 1).min(frames.len() - 1)],
            );
            let dt = b.time_s - a.time_s;
            let (pa, pb) = (frame.to_local(a.truth), frame.to_local(b.truth));
            (dt > 0.0).then(|| Odometry {
                east_mps: (pb.east_m - pa.east_m) / dt + sigma * noise.normal(),
                north_mps: (pb.north_m - pa.north_m) / dt + sigma * noise.normal(),
                sigma_mps: sigma,
            })
        });
        // Tiles are matched where the camera looked; the tracker follows the drone.
        let ground = e.ground_offset_m.unwrap_or((0.0, 0.0));
        let to_drone = |fix: Fix| Fix {
            position: offset(fix.position, (-ground.0, -ground.1)),
            ..fix
        };
        let q = QueryBuf::prepare(&table, &e.descriptor)?;
        // Over a surface model: each candidate scored again with the frame placed on it
        // (one encode per candidate, shared by both searches).
        let posed = surface
            .zip(f.pose.as_ref())
            .filter(|_| e.ground_offset_m.is_some());
        let img = match posed {
            Some(_) => Some(preprocess::load_frame(&f.path)?),
            None => None,
        };
        let mut scored = Vec::new();
        let mut rerank = |top: TopK<RERANK_POOL>| -> Result<TopK<RERANK_POOL>, EvalError> {
            match (posed, &img) {
                (Some((s, p)), Some(img)) => s.rerank.rescore_matches(
                    s.encoder,
                    &table,
                    img,
                    (&p.pose, p.camera.as_str(), s.options),
                    &top,
                    &mut scored,
                ),
                _ => Ok(top),
            }
        };
        let seen = |top: &TopK<RERANK_POOL>| top.len().min(TOP_K);
        let full = rerank(top_k(&table, &q.as_query(), None)?)?;
        let raw = opts.localizer.fix(&full[..seen(&full)]).ok().map(to_drone);
        tracker.predict(f.time_s, odometry)?;
        let window = tracker.search_window();
        let windowed = match window {
            None => raw,
            Some(w) => {
                let on_ground = GeoWindow {
                    centre: offset(w.centre, ground),
                    ..w
                };
                let top = rerank(top_k(&table, &q.as_query(), Some(&on_ground))?)?;
                opts.localizer.fix(&top[..seen(&top)]).ok().map(to_drone)
            }
        };
        let t = match (window, full.first()) {
            (Some(_), Some(best)) => tracker.update_windowed(windowed.as_ref(), best.score),
            _ => tracker.update(windowed.as_ref()),
        }?;
        out.push(FrameResult {
            index: f.index,
            time_s: f.time_s,
            truth: f.truth,
            raw,
            windowed,
            tracked: t.estimate,
            state: t.state,
            decision: t.decision,
            window_m: window.map(|w| w.radius_m),
            ground_offset_m: e.ground_offset_m,
        });
    }
    Ok(out)
}

/// Fits the confidence → P(correct) calibration on a flight with ground truth: a fix is
/// correct when it is within `false_fix_m` of the truth.
pub fn calibrate(
    run: &[FrameResult],
    false_fix_m: f64,
) -> Result<Calibration<CALIBRATION_BINS>, EvalError> {
    Calibration::fit(
        CALIBRATION_MAX,
        run.iter().filter_map(|r| {
            r.raw.map(|f| {
                (
                    f.confidence,
                    haversine_m(f.position, r.truth) <= false_fix_m,
                )
            })
        }),
    )
    .map_err(EvalError::Calibration)
}

/// Error statistics in metres (radial error from the truth). CEP50/CEP95 are the radii
/// of the circles about the truth holding 50 % / 95 % of the estimates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Frames with an estimate.
    pub frames: usize,
    /// Median error (= CEP50).
    pub median_m: f64,
    /// 95th percentile (= CEP95).
    pub p95_m: f64,
    /// Mean error.
    pub mean_m: f64,
    /// Largest error.
    pub max_m: f64,
}

impl ErrorStats {
    /// Statistics of radial errors in metres.
    pub fn of(errors: &[f64]) -> ErrorStats {
        if errors.is_empty() {
            return ErrorStats::default();
        }
        ErrorStats {
            frames: errors.len(),
            median_m: percentile(errors, 0.5),
            p95_m: percentile(errors, 0.95),
            mean_m: errors.iter().sum::<f64>() / errors.len() as f64,
            max_m: errors.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// One abstention threshold: how many frames get a fix, and how many of those are false.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CoveragePoint {
    /// Confidence threshold (fixes with confidence ≥ it are emitted).
    pub threshold: f32,
    /// Share of frames with a fix.
    pub coverage: f64,
    /// Share of emitted fixes farther than `false_fix_m` from the truth.
    pub false_fix_rate: f64,
}

/// The flight's scores.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FlightSummary {
    /// Frames flown.
    pub frames: usize,
    /// A false fix is farther than this from the truth, metres.
    pub false_fix_m: f64,
    /// Per-frame fixes (full scan, no abstention): error over all frames.
    pub raw: ErrorStats,
    /// Share of per-frame fixes that are false.
    pub raw_false_fix_rate: f64,
    /// Per-frame fixes on the frames the tracker reported (same frames as `tracked`).
    pub raw_on_tracked_frames: ErrorStats,
    /// The tracker's estimates (emitted only while tracking).
    pub tracked: ErrorStats,
    /// Share of frames with a tracked estimate.
    pub tracked_coverage: f64,
    /// Share of tracked estimates that are false.
    pub tracked_false_fix_rate: f64,
    /// Largest tracked error, metres (the test bound: no fix beyond the gate).
    pub tracked_max_m: f64,
    /// Seconds from the first frame to the first tracked estimate.
    pub time_to_first_fix_s: Option<f64>,
    /// Frames in state Lost.
    pub lost_frames: usize,
    /// Per-frame abstention curve: coverage and false-fix rate against the confidence
    /// threshold (one point per calibration bin edge).
    pub abstention: Vec<CoveragePoint>,
}

/// Scores a flight.
pub fn summarize(run: &[FrameResult], opts: &FlyOptions) -> FlightSummary {
    let raw: Vec<f64> = run.iter().filter_map(FrameResult::raw_error_m).collect();
    let tracked: Vec<f64> = run
        .iter()
        .filter_map(FrameResult::tracked_error_m)
        .collect();
    let raw_on_tracked: Vec<f64> = run
        .iter()
        .filter(|r| r.tracked.is_some())
        .filter_map(FrameResult::raw_error_m)
        .collect();
    let false_rate = |e: &[f64]| {
        if e.is_empty() {
            0.0
        } else {
            e.iter().filter(|&&m| m > opts.false_fix_m).count() as f64 / e.len() as f64
        }
    };
    let n = run.len().max(1) as f64;
    let t0 = run.first().map_or(0.0, |r| r.time_s);
    let abstention = (0..=CALIBRATION_BINS)
        .map(|b| {
            let threshold = CALIBRATION_MAX * b as f32 / CALIBRATION_BINS as f32;
            let emitted: Vec<f64> = run
                .iter()
                .filter(|r| r.raw.is_some_and(|f| f.confidence >= threshold))
                .filter_map(FrameResult::raw_error_m)
                .collect();
            CoveragePoint {
                threshold,
                coverage: emitted.len() as f64 / n,
                false_fix_rate: false_rate(&emitted),
            }
        })
        .collect();
    FlightSummary {
        frames: run.len(),
        false_fix_m: opts.false_fix_m,
        raw: ErrorStats::of(&raw),
        raw_false_fix_rate: false_rate(&raw),
        raw_on_tracked_frames: ErrorStats::of(&raw_on_tracked),
        tracked: ErrorStats::of(&tracked),
        tracked_coverage: tracked.len() as f64 / n,
        tracked_false_fix_rate: false_rate(&tracked),
        tracked_max_m: tracked.iter().copied().fold(0.0, f64::max),
        time_to_first_fix_s: run
            .iter()
            .find(|r| r.tracked.is_some())
            .map(|r| r.time_s - t0),
        lost_frames: run.iter().filter(|r| r.state == TrackState::Lost).count(),
        abstention,
    }
}

/// Seconds from the end of a bad stretch (frames `segment`) until the tracker reports an
/// estimate within `within_m` of the truth again; `None` if it never does.
pub fn recovery_s(run: &[FrameResult], segment: &Range<usize>, within_m: f64) -> Option<f64> {
    let end = run.iter().find(|r| r.index >= segment.end)?;
    run.iter()
        .filter(|r| r.index >= segment.end)
        .find(|r| r.tracked_error_m().is_some_and(|e| e <= within_m))
        .map(|r| r.time_s - end.time_s)
}

/// Parses `A..B` (frame indices, end exclusive).
pub fn parse_range(s: &str) -> Result<Range<usize>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}`: want START..END"))?;
    let (a, b) = (a.trim().parse::<usize>(), b.trim().parse::<usize>());
    match (a, b) {
        (Ok(a), Ok(b)) if a < b => Ok(a..b),
        _ => Err(format!("`{s}`: want START..END with START < END")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4-d int8 table of two tiles.
    fn tiny_table() -> Vec<u8> {
        use ceusp_edge::table::{TableBuilder, TableMeta};
        let at = |lat| GeoPoint::from_degrees(lat, 120.0).unwrap();
        let mut b = TableBuilder::new(TableMeta::new(at(30.0)), 4);
        b.push(1, at(30.0), &[1.0, 0.0, 0.0, 0.0]).unwrap();
        b.push(2, at(30.001), &[0.0, 1.0, 0.0, 0.0]).unwrap();
        b.build().unwrap()
    }

    fn frame_at(time_s: f64) -> FlightFrame {
        FlightFrame {
            index: 0,
            time_s,
            truth: GeoPoint::from_degrees(30.0, 120.0).unwrap(),
            path: PathBuf::from("frame.jpg"),
            pose: None,
        }
    }

    fn as_shot(descriptor: Vec<f32>) -> EncodedFrame {
        EncodedFrame {
            descriptor,
            ground_offset_m: None,
            frame_px_per_input_px: None,
        }
    }

    /// A rectified frame matches the ground it looked at; the fix, the track and the
    /// error are the drone's, and the matched point is kept beside it.
    #[test]
    fn rectified_fixes_are_mapped_back_to_the_drone() {
        let table = tiny_table();
        // Tile 2 lies 111.2 m north of tile 1; the camera looked that far ahead.
        let north = ceusp_edge::geo::haversine_m(
            GeoPoint::from_degrees(30.0, 120.0).unwrap(),
            GeoPoint::from_degrees(30.001, 120.0).unwrap(),
        );
        let looked_ahead = EncodedFrame {
            descriptor: vec![0.0, 1.0, 0.0, 0.0],
            ground_offset_m: Some((0.0, north)),
            frame_px_per_input_px: None,
        };
        let run = fly(
            &table,
            &[frame_at(0.0)],
            &[looked_ahead],
            &FlyOptions::default(),
        )
        .unwrap();
        let r = &run[0];
        assert_eq!(r.raw.unwrap().best_tile, 2);
        assert!(r.raw_error_m().unwrap() < 0.5, "{:?}", r.raw_error_m());
        let matched = r.raw_matched_ground().unwrap();
        assert!((matched.lat_deg() - 30.001).abs() < 1e-6, "{matched:?}");
        // As shot, the same match is the drone's position: 111 m off.
        let run = fly(
            &table,
            &[frame_at(0.0)],
            &[as_shot(vec![0.0, 1.0, 0.0, 0.0])],
            &FlyOptions::default(),
        )
        .unwrap();
        assert!((run[0].raw_error_m().unwrap() - north).abs() < 0.5);
    }

    #[test]
    fn tracker_and_search_errors_keep_their_type_kind_and_source() {
        use ceusp_edge::track::TrackError;
        use ceusp_edge::{Error, ErrorKind};
        let bad = TrackerConfig {
            init_fixes: 0,
            ..TrackerConfig::default()
        };
        let opts = FlyOptions {
            tracker: bad,
            ..FlyOptions::default()
        };
        let (table, frames, descriptors) =
            (tiny_table(), [frame_at(0.0)], [as_shot(vec![1.0f32; 4])]);
        let e = fly(&table, &frames, &descriptors, &opts).unwrap_err();
        assert!(
            matches!(e, EvalError::Track(TrackError::BadParameter)),
            "{e:?}"
        );
        assert_eq!(e.kind(), ErrorKind::InvalidInput);
        let source = std::error::Error::source(&e).expect("the tracker's error is the source");
        assert_eq!(
            source.downcast_ref::<TrackError>(),
            Some(&TrackError::BadParameter)
        );
        assert_eq!(
            e.to_string(),
            format!("tracker: {}", TrackError::BadParameter)
        );
        // A descriptor of the wrong length: the search core's typed error.
        let wrong = [as_shot(vec![1.0f32; 3])];
        let e = fly(&table, &frames, &wrong, &FlyOptions::default()).unwrap_err();
        assert!(matches!(e, EvalError::Search(_)), "{e:?}");
        assert!(std::error::Error::source(&e).is_some());
        // The core's kind, not the flattened InvalidInput of a string.
        assert_eq!(e.kind(), ErrorKind::DimensionMismatch);
    }

    #[test]
    fn ranges_parse_or_say_why() {
        assert_eq!(parse_range("10..25"), Ok(10..25));
        assert!(parse_range("25..10").is_err());
        assert!(parse_range("10").is_err());
        assert!(parse_range("a..b").is_err());
    }

    #[test]
    fn trajectory_errors_are_typed() {
        let dir = std::env::temp_dir().join(format!("ceusp-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(matches!(read_trajectory(&dir), Err(EvalError::Io { .. })));
        std::fs::write(dir.join("trajectory.csv"), "frame,lat,lon,file\n").unwrap();
        assert!(matches!(
            read_trajectory(&dir),
            Err(EvalError::BadCsv { .. })
        ));
        std::fs::write(dir.join("a.jpg"), b"x").unwrap();
        // The trajectory with these rows under the header, read back.
        let with_rows = |rows: &str| {
            let csv = format!("frame,time_s,lat,lon,file\n{rows}");
            std::fs::write(dir.join("trajectory.csv"), csv).unwrap();
            read_trajectory(&dir)
        };
        assert!(matches!(
            with_rows("0,0,30.1,120.1,a.jpg\n1,nan,30.1,120.1,a.jpg\n"),
            Err(EvalError::BadCsv { line: 3, .. })
        ));
        assert!(matches!(
            with_rows("0,1,30.1,120.1,a.jpg\n1,0,30.1,120.1,a.jpg\n"),
            Err(EvalError::BadCsv { line: 3, .. })
        ));
        assert!(matches!(
            with_rows("0,0,30.1,120.1,missing.jpg\n"),
            Err(EvalError::MissingFile(_))
        ));
        assert!(matches!(
            with_rows("0,0,95,120.1,a.jpg\n"),
            Err(EvalError::BadCsv { .. })
        ));
        assert_eq!(with_rows("0,0,30.1,120.1,a.jpg\n").unwrap().len(), 1);
        // The gimbal attitude: all five columns or none, each checked.
        let with_attitude = |header: &str, row: &str| {
            let csv = format!("frame,time_s,lat,lon,file,{header}\n0,0,30.1,120.1,a.jpg,{row}\n");
            std::fs::write(dir.join("trajectory.csv"), csv).unwrap();
            read_trajectory(&dir)
        };
        let all = "gimbal_pitch,gimbal_roll,gimbal_yaw,agl_m,camera";
        let f = with_attitude(all, "-45,0.5,90,80,hfov:77.32").unwrap();
        let p = f[0].pose.as_ref().expect("the attitude is read");
        assert_eq!(
            (p.pose.pitch_deg, p.pose.yaw_deg, p.pose.agl_m),
            (-45.0, 90.0, 80.0)
        );
        assert_eq!(p.camera, "hfov:77.32");
        let e = with_attitude("gimbal_pitch,gimbal_yaw,agl_m", "-45,90,80").unwrap_err();
        assert!(
            matches!(&e, EvalError::BadCsv { line: 1, reason, .. } if reason.contains("gimbal_roll,camera")),
            "{e}"
        );
        for bad_row in ["10,0,90,80,hfov:77", "-45,0,90,-5,hfov:77", "-45,0,90,80,"] {
            assert!(
                matches!(
                    with_attitude(all, bad_row),
                    Err(EvalError::BadCsv { line: 2, .. })
                ),
                "{bad_row}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
