//! `ceusp fly`: a flight through the tracker — per-frame vs tracked error in metres,
//! abstention (coverage vs false-fix rate), a trajectory plot and a per-frame CSV.

use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};

use ceusp_cli::eval::flight::{self, Attitude, FlightSummary, FlyOptions, FrameResult};
use ceusp_cli::mavlink_out;
use ceusp_edge::geo::{LocalFrame, LocalPoint};
use ceusp_edge::mavlink::GpsInputConfig;
use ceusp_edge::track::Decision;
use ceusp_encoder::preprocess::RectifyOptions;
use clap::Args;
use plotters::prelude::*;

use super::common::{num, open_encoder, ModelTableArgs, SurfaceArgs};
use super::progress::bar;

/// `ceusp fly --model M --table T --flight DIR [--out DIR]`.
#[derive(Debug, Args)]
pub struct FlyArgs {
    /// Encoder ONNX file (the one the table was built with).
    #[arg(long)]
    pub model: PathBuf,
    /// Table image from `ceusp build-table`.
    #[arg(long)]
    pub table: PathBuf,
    /// Flight directory: `trajectory.csv` and its frames (`ceusp sim flight`).
    #[arg(long)]
    pub flight: PathBuf,
    /// Where `frames.csv`, `trajectory.svg` and `summary.json` go (default: the flight dir).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A flight with ground truth over the same table to calibrate the per-frame
    /// abstention threshold on (for the false-fix rate `--max-false-fix-rate`); the
    /// summary then shows single-frame localization abstaining at that threshold.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Target false-fix rate of the calibrated threshold.
    #[arg(long, default_value_t = 0.05, value_parser = num::rate)]
    pub max_false_fix_rate: f32,
    /// The tracker's confidence threshold for using a fix (cosine margin).
    #[arg(long, value_parser = num::margin)]
    pub min_confidence: Option<f32>,
    /// A fix farther than this from the truth counts as false, metres.
    #[arg(long, default_value_t = FlyOptions::default().false_fix_m, value_parser = num::positive)]
    pub false_fix_m: f64,
    /// A bad stretch, frames START..END: the summary says how soon after it the track is
    /// back within `--false-fix-m` (e.g. the frames over a `ceusp sim flight --tile-gap`).
    #[arg(long, value_parser = flight::parse_range)]
    pub segment: Option<Range<usize>>,
    /// Spoil the `--segment` frames with a heavy blur before encoding.
    #[arg(long, requires = "segment")]
    pub blur_segment: bool,
    /// Feed the tracker the autopilot's velocity, simulated from the trajectory with this
    /// noise per axis (m/s): dead reckoning through stretches without fixes.
    #[arg(long, value_parser = num::positive)]
    pub odometry_sigma: Option<f64>,
    /// Ground side of the rectified view of frames logged with a gimbal attitude, metres
    /// (default: what the camera would see straight down from the same height).
    #[arg(long, value_parser = num::positive)]
    pub footprint_m: Option<f64>,
    /// Match frames as shot even when the log has their gimbal attitude (to measure
    /// what rectification buys).
    #[arg(long)]
    pub ignore_attitude: bool,
    /// Send the tracker's output to an autopilot as MAVLink `GPS_INPUT`, one frame per
    /// flight frame: `udp:HOST:PORT`, `serial:DEVICE` (baud set beforehand) or `file:PATH`
    /// (a recording). README: "MAVLink out" for the PX4 / ArduPilot parameters.
    #[arg(long, value_name = "ENDPOINT")]
    pub mavlink: Option<ceusp_cli::mavlink_out::Endpoint>,
    /// Send each frame at its flight time (a real-time replay) instead of back to back.
    #[arg(long, requires = "mavlink")]
    pub mavlink_pace: bool,
    /// MAVLink system id of the sender (the vehicle's).
    #[arg(long, default_value_t = 1, requires = "mavlink")]
    pub mavlink_system_id: u8,
    /// Send HDOP as horizontal accuracy / this (metres); by default HDOP is flagged as
    /// not provided. ArduPilot's arming check compares HDOP with GPS_HDOP_GOOD.
    #[arg(long, value_parser = num::positive, requires = "mavlink")]
    pub mavlink_hdop_uere_m: Option<f64>,
    /// Model input side (default: read from the model).
    #[arg(long)]
    pub size: Option<u32>,
    /// Re-rank each posed frame's candidates over a surface model (at most 32).
    #[command(flatten)]
    pub surface: SurfaceArgs,
    /// The model/table check.
    #[command(flatten)]
    pub model_table: ModelTableArgs,
}

/// Runs `ceusp fly`.
pub fn run(args: FlyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let table = ceusp_cli::fsio::read_table(&args.table)?;
    let view = ceusp_edge::table::TableView::parse(&table)
        .map_err(|e| format!("{}: {e}", args.table.display()))?;
    let matches_table = args.model_table.check(&args.model, &args.table, &view)?;
    let frames = flight::read_trajectory(&args.flight)?;
    let encoder = open_encoder(&args.model, args.size)?;
    let attitude = if args.ignore_attitude {
        Attitude::Ignore
    } else {
        Attitude::Rectify(RectifyOptions {
            footprint_m: args.footprint_m,
            out_px: None,
        })
    };
    let rectified = !args.ignore_attitude && frames.iter().any(|f| f.pose.is_some());
    let mut opts = FlyOptions {
        false_fix_m: args.false_fix_m,
        odometry_sigma_mps: args.odometry_sigma,
        ..FlyOptions::default()
    };
    if let Some(c) = args.min_confidence {
        opts.tracker.min_confidence = c;
    }
    let mut per_frame_threshold = None;
    if let Some(dir) = &args.calibration {
        let cal_frames = flight::read_trajectory(dir)?;
        let pb = bar(cal_frames.len(), "calibration frames");
        let d = flight::encode_frames(&encoder, &cal_frames, attitude, None, &|n| {
            pb.set_position(n as u64)
        })?;
        pb.finish_and_clear();
        let cal_run = flight::fly(&table, &cal_frames, &d, &opts)?;
        let cal = flight::calibrate(&cal_run, opts.false_fix_m)?;
        match cal.threshold_for_false_fix_rate(args.max_false_fix_rate) {
            Some(t) => {
                let p = cal.operating_point(t);
                eprintln!(
                    "calibration on {} frames of {}: threshold {t:.3} → coverage {:.1} %, \
                     false-fix rate {:.1} % (target ≤ {:.1} %)",
                    cal_frames.len(),
                    dir.display(),
                    100.0 * p.coverage,
                    100.0 * p.false_fix_rate,
                    100.0 * args.max_false_fix_rate
                );
                per_frame_threshold = Some(t);
            }
            None => eprintln!(
                "calibration: no threshold reaches a {:.1} % false-fix rate on {} \
                 (few samples per bin keep the Beta(1,1) prior near ½)",
                100.0 * args.max_false_fix_rate,
                dir.display(),
            ),
        }
    }
    let pb = bar(frames.len(), "frames");
    let blur = args.segment.clone().filter(|_| args.blur_segment);
    let d = flight::encode_frames(&encoder, &frames, attitude, blur, &|n| {
        pb.set_position(n as u64)
    })?;
    pb.finish_and_clear();
    let dsm = args.surface.load(rectified)?;
    let run = match &dsm {
        Some(dsm) => {
            let surface = flight::FlightSurface {
                rerank: args
                    .surface
                    .rerank(dsm, flight::RERANK_POOL, encoder.contract().size),
                encoder: &encoder,
                options: RectifyOptions {
                    footprint_m: args.footprint_m,
                    out_px: None,
                },
            };
            flight::fly_over_surface(&table, &frames, &d, &opts, &surface)?
        }
        None => flight::fly(&table, &frames, &d, &opts)?,
    };
    let summary = flight::summarize(&run, &opts);
    let out = args.out.clone().unwrap_or_else(|| args.flight.clone());
    ceusp_cli::fsio::create_dir_all(&out)?;
    ceusp_cli::fsio::write_atomic(&out.join("frames.csv"), frames_csv(&run).as_bytes())?;
    trajectory_svg(&out.join("trajectory.svg"), &run)?;
    let recovery = args
        .segment
        .as_ref()
        .map(|s| (s.clone(), flight::recovery_s(&run, s, opts.false_fix_m)));
    let mut json = serde_json::to_value(&summary)?;
    json["min_confidence"] = serde_json::json!(opts.tracker.min_confidence);
    json["model_matches_table"] = serde_json::json!(matches_table);
    json["rectified"] = serde_json::json!(rectified);
    let sampling: Vec<Option<f64>> = d.iter().map(|e| e.frame_px_per_input_px).collect();
    let sampling = super::eval::Sampling::of(&sampling, encoder.contract().size);
    if let Some(s) = &sampling {
        eprintln!("{}", s.line("frames"));
    }
    json["rectified_sampling"] = serde_json::json!(sampling);
    json["dsm_rerank"] = serde_json::json!(dsm.as_ref().map(|_| args.surface.rerank));
    if let Some((s, r)) = &recovery {
        json["segment"] = serde_json::json!([s.start, s.end]);
        json["segment_blurred"] = serde_json::json!(args.blur_segment);
        json["recovery_s"] = serde_json::json!(r);
    }
    print!(
        "{}",
        summary_text(&summary, opts.tracker.min_confidence, recovery.as_ref())
    );
    if let Some(t) = per_frame_threshold {
        let e: Vec<f64> = run
            .iter()
            .filter(|r| r.raw.is_some_and(|f| f.confidence >= t))
            .filter_map(FrameResult::raw_error_m)
            .collect();
        let s = flight::ErrorStats::of(&e);
        let false_fixes = e.iter().filter(|&&m| m > opts.false_fix_m).count();
        println!(
            "per frame with the calibrated abstention (confidence ≥ {t:.3}): coverage {:.1} %, \
             CEP50 {:.1} m, CEP95 {:.1} m, false {:.1} %",
            100.0 * e.len() as f64 / run.len().max(1) as f64,
            s.median_m,
            s.p95_m,
            100.0 * false_fixes as f64 / e.len().max(1) as f64
        );
        json["per_frame_calibrated_threshold"] = serde_json::json!(t);
    }
    if let Some(endpoint) = &args.mavlink {
        let config = GpsInputConfig {
            system_id: args.mavlink_system_id,
            hdop_uere_m: args.mavlink_hdop_uere_m.map(|u| u as f32),
            ..GpsInputConfig::default()
        };
        let frames = mavlink_out::gps_input_frames(&run, config)?;
        mavlink_out::send(endpoint, &run, &frames, args.mavlink_pace)
            .map_err(|e| format!("MAVLink to {endpoint:?}: {e}"))?;
        let fixes = run.iter().filter(|r| r.tracked.is_some()).count();
        println!(
            "sent {} GPS_INPUT frames to {endpoint:?}: {fixes} with a 3-D fix, {} without (tracker abstaining)",
            frames.len(),
            frames.len() - fixes
        );
        json["mavlink_frames"] = serde_json::json!(frames.len());
    }
    ceusp_cli::fsio::write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    println!(
        "wrote {}, {} and {}",
        out.join("frames.csv").display(),
        out.join("trajectory.svg").display(),
        out.join("summary.json").display()
    );
    Ok(())
}

fn summary_text(
    s: &FlightSummary,
    min_confidence: f32,
    recovery: Option<&(Range<usize>, Option<f64>)>,
) -> String {
    let mut t = String::new();
    let row = |t: &mut String, name: &str, e: &flight::ErrorStats, cov: f64, ff: Option<f64>| {
        let _ = writeln!(
            t,
            "  {name:<28} {:>6} {:>7.1} % {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>10}",
            e.frames,
            100.0 * cov,
            e.median_m,
            e.p95_m,
            e.mean_m,
            e.max_m,
            ff.map_or("-".into(), |f| format!("{:.1} %", 100.0 * f))
        );
    };
    let _ = writeln!(
        t,
        "{} frames; false fix = more than {:.0} m from the truth; the tracker uses fixes with confidence ≥ {:.3}",
        s.frames, s.false_fix_m, min_confidence
    );
    let _ = writeln!(
        t,
        "  {:<28} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "", "fixes", "coverage", "CEP50 m", "CEP95 m", "mean m", "max m", "false"
    );
    let n = s.frames.max(1) as f64;
    row(
        &mut t,
        "per frame (full scan)",
        &s.raw,
        s.raw.frames as f64 / n,
        Some(s.raw_false_fix_rate),
    );
    let same = &s.raw_on_tracked_frames;
    row(
        &mut t,
        "per frame, tracked frames",
        same,
        same.frames as f64 / n,
        None,
    );
    row(
        &mut t,
        "tracked",
        &s.tracked,
        s.tracked_coverage,
        Some(s.tracked_false_fix_rate),
    );
    let _ = writeln!(
        t,
        "time to first fix {}; {} frames lost",
        s.time_to_first_fix_s
            .map_or("never".into(), |v| format!("{v:.1} s")),
        s.lost_frames
    );
    if let Some((seg, r)) = recovery {
        let _ = writeln!(
            t,
            "bad stretch, frames {}..{}: back within {:.0} m {}",
            seg.start,
            seg.end,
            s.false_fix_m,
            r.map_or("never".into(), |v| format!("{v:.1} s after the stretch"))
        );
    }
    let _ = writeln!(
        t,
        "abstention (per-frame fixes): threshold → coverage, false-fix rate"
    );
    for p in s.abstention.iter().step_by(2) {
        let _ = writeln!(
            t,
            "  ≥ {:.2}: {:>5.1} %  {:>5.1} %",
            p.threshold,
            100.0 * p.coverage,
            100.0 * p.false_fix_rate
        );
    }
    t
}

fn decision_name(d: Decision) -> String {
    match d {
        Decision::Accepted => "accepted".into(),
        Decision::Candidate { consistent } => format!("candidate{consistent}"),
        Decision::Rejected { reason } => format!("rejected-{reason:?}").to_lowercase(),
        Decision::NoFix => "nofix".into(),
    }
}

fn frames_csv(run: &[FrameResult]) -> String {
    let mut s = String::from(
        "frame,time_s,true_lat,true_lon,raw_lat,raw_lon,raw_error_m,raw_confidence,\
         tracked_lat,tracked_lon,tracked_error_m,sigma_m,state,decision,window_m,\
         matched_lat,matched_lon\n",
    );
    let opt = |v: Option<f64>, digits: usize| v.map_or(String::new(), |v| format!("{v:.digits$}"));
    for r in run {
        let _ = writeln!(
            s,
            "{},{:.3},{:.7},{:.7},{},{},{},{},{},{},{},{},{:?},{},{},{},{}",
            r.index,
            r.time_s,
            r.truth.lat_deg(),
            r.truth.lon_deg(),
            opt(r.raw.map(|f| f.position.lat_deg()), 7),
            opt(r.raw.map(|f| f.position.lon_deg()), 7),
            opt(r.raw_error_m(), 1),
            opt(r.raw.map(|f| f.confidence as f64), 4),
            opt(r.tracked.map(|e| e.position.lat_deg()), 7),
            opt(r.tracked.map(|e| e.position.lon_deg()), 7),
            opt(r.tracked_error_m(), 1),
            opt(r.tracked.map(|e| e.sigma_m), 1),
            r.state,
            decision_name(r.decision),
            opt(r.window_m, 0),
            opt(r.raw_matched_ground().map(|p| p.lat_deg()), 7),
            opt(r.raw_matched_ground().map(|p| p.lon_deg()), 7)
        );
    }
    s
}

/// Truth, tracked estimate and per-frame fixes in metres east/north of the first frame.
fn trajectory_svg(path: &Path, run: &[FrameResult]) -> Result<(), Box<dyn std::error::Error>> {
    let Some(first) = run.first() else {
        return Ok(());
    };
    let frame = LocalFrame::new(first.truth);
    let xy = |p: LocalPoint| (p.east_m, p.north_m);
    let truth: Vec<(f64, f64)> = run.iter().map(|r| xy(frame.to_local(r.truth))).collect();
    let raw: Vec<(f64, f64)> = run
        .iter()
        .filter_map(|r| r.raw.map(|f| xy(frame.to_local(f.position))))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &truth {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    // Frame the truth with a margin; wild per-frame fixes are clipped at the border.
    let pad = 0.15 * (x1 - x0).max(y1 - y0).max(100.0);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let side = (x1 - x0).max(y1 - y0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 760)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Flight: truth, tracked estimate, per-frame fixes",
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(
                (cx - side / 2.0)..(cx + side / 2.0),
                (cy - side / 2.0)..(cy + side / 2.0),
            )?;
        chart
            .configure_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let inside = |&(x, y): &(f64, f64)| {
            (cx - side / 2.0..=cx + side / 2.0).contains(&x)
                && (cy - side / 2.0..=cy + side / 2.0).contains(&y)
        };
        let grey = RGBColor(150, 150, 150);
        chart
            .draw_series(
                raw.iter()
                    .filter(|p| inside(p))
                    .map(|&p| Circle::new(p, 2, grey.filled())),
            )?
            .label("per-frame fix")
            .legend(move |(x, y)| Circle::new((x + 9, y), 3, grey.filled()));
        let black = ShapeStyle::from(&BLACK).stroke_width(2);
        chart
            .draw_series(LineSeries::new(truth.iter().copied(), black))?
            .label("truth")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], black));
        // The tracked estimate, one polyline per stretch of reported frames.
        let blue = ShapeStyle::from(&RGBColor(31, 119, 180)).stroke_width(2);
        let mut stretches: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for r in run {
            match r.tracked {
                Some(e) => stretches
                    .last_mut()
                    .map_or((), |s| s.push(xy(frame.to_local(e.position)))),
                None if stretches.last().is_some_and(|s| !s.is_empty()) => {
                    stretches.push(Vec::new())
                }
                None => {}
            }
        }
        for (i, s) in stretches.into_iter().filter(|s| !s.is_empty()).enumerate() {
            let series = chart.draw_series(LineSeries::new(s.into_iter().filter(inside), blue))?;
            if i == 0 {
                series
                    .label("tracked")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], blue));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
        root.present()?;
    }
    ceusp_cli::fsio::write_atomic(path, svg.as_bytes())?;
    Ok(())
}
