//! `ceusp locate`: drone frames → fixes against a flash table.

use std::path::PathBuf;

use ceusp_cli::eval;
use ceusp_edge::localize::Localizer;
use ceusp_edge::search::{top_k, TopK};
use ceusp_edge::table::TableView;
use clap::Args;

use super::common::{open_encoder, ModelTableArgs, PoseArgs, SurfaceArgs};

/// Candidates the localizer sees per frame.
const K: usize = eval::flight::TOP_K;

/// Candidates a frame's search keeps: the most `--rerank` scores again.
const POOL: usize = eval::flight::RERANK_POOL;

/// `ceusp locate --model M --table T IMAGE…`.
#[derive(Debug, Args)]
pub struct LocateArgs {
    /// Encoder ONNX file (the one the table was built with).
    #[arg(long)]
    pub model: PathBuf,
    /// Table image from `ceusp build-table`.
    #[arg(long)]
    pub table: PathBuf,
    /// Drone frames (JPEG, PNG, TIFF).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// One JSON object per line instead of readable lines.
    #[arg(long)]
    pub json: bool,
    /// Model input side (default: read from the model).
    #[arg(long)]
    pub size: Option<u32>,
    /// Gimbal poses of the frames: each is rectified first, and the fix gives both the
    /// matched ground point and the drone.
    #[command(flatten)]
    pub pose: PoseArgs,
    /// Re-rank the candidates over a surface model (at most 32 per frame).
    #[command(flatten)]
    pub surface: SurfaceArgs,
    /// The model/table check.
    #[command(flatten)]
    pub model_table: ModelTableArgs,
}

/// Runs `ceusp locate`.
pub fn run(args: LocateArgs) -> Result<(), Box<dyn std::error::Error>> {
    let bytes = ceusp_cli::fsio::read_table(&args.table)?;
    let table = TableView::parse(&bytes).map_err(|e| format!("{}: {e}", args.table.display()))?;
    let matches_table = args.model_table.check(&args.model, &args.table, &table)?;
    let (poses, options) = args.pose.load()?;
    let encoder = open_encoder(&args.model, args.size)?;
    let dsm = args.surface.load(poses.is_some())?;
    let rerank = dsm
        .as_ref()
        .map(|dsm| args.surface.rerank(dsm, POOL, encoder.contract().size));
    let localizer = Localizer::default();
    let mut failures = 0;
    for path in &args.images {
        let encoded: Result<_, String> = match &poses {
            None => encoder
                .encode_path(path)
                .map(|d| (d, None))
                .map_err(|e| e.to_string()),
            Some(table) => {
                let row = table
                    .get(path)
                    .or_else(|| std::fs::canonicalize(path).ok().and_then(|c| table.get(&c)));
                match row {
                    Some(pose) => encoder
                        .encode_posed(path, &pose.pose, &pose.camera, options)
                        .map(|(d, view)| (d, Some((view, pose))))
                        .map_err(|e| e.to_string()),
                    None => Err("no row for this frame in the pose file".to_string()),
                }
            }
        };
        let result = encoded.and_then(|(d, posed)| {
            let (codes, scale) = eval::query_code(&table, &d).map_err(|e| e.to_string())?;
            let q = ceusp_edge::descriptor::Query::new(&codes, scale).map_err(|e| e.to_string())?;
            let mut top: TopK<POOL> = top_k(&table, &q, None).map_err(|e| e.to_string())?;
            if let (Some(rerank), Some((_, pose))) = (&rerank, &posed) {
                let img = ceusp_encoder::preprocess::load_frame(path).map_err(|e| e.to_string())?;
                let posed = (&pose.pose, pose.camera.as_str(), options);
                top = rerank
                    .rescore_matches(&encoder, &table, &img, posed, &top, &mut Vec::new())
                    .map_err(|e| e.to_string())?;
            }
            let view = posed.map(|(v, _)| v);
            let fix = localizer
                .fix(&top[..top.len().min(K)])
                .map_err(|e| e.to_string())?;
            // The match is the ground seen at the image centre; the drone is offset
            // from it by the camera's tilt.
            let drone = view.as_ref().map(|v| v.drone_position(fix.position));
            let cells = encoder.contract().size;
            let sampling = view.and_then(|v| v.frame_px_per_cell(cells).ok());
            Ok((fix, drone, sampling))
        });
        match result {
            Ok((fix, drone, sampling)) if args.json => println!(
                "{}",
                serde_json::json!({
                    "image": path.display().to_string(),
                    "lat": fix.position.lat_deg(),
                    "lon": fix.position.lon_deg(),
                    "drone_lat": drone.unwrap_or(fix.position).lat_deg(),
                    "drone_lon": drone.unwrap_or(fix.position).lon_deg(),
                    "rectified": drone.is_some(),
                    "frame_px_per_input_px": sampling,
                    "best_tile": fix.best_tile,
                    "best_lat": fix.best_position.lat_deg(),
                    "best_lon": fix.best_position.lon_deg(),
                    "score": fix.score,
                    "confidence": fix.confidence,
                    "support": fix.support,
                    "model_matches_table": matches_table,
                })
            ),
            Ok((fix, drone, sampling)) => println!(
                "{}: {:.7}, {:.7}  tile {} (score {:.4}, confidence {:.4}, {} tiles averaged){}{}",
                path.display(),
                fix.position.lat_deg(),
                fix.position.lon_deg(),
                fix.best_tile,
                fix.score,
                fix.confidence,
                fix.support,
                drone
                    .map(|d| format!("; drone at {:.7}, {:.7}", d.lat_deg(), d.lon_deg()))
                    .unwrap_or_default(),
                sampling
                    .map(|s| format!(
                        "; {s:.2} frame px per input px at the footprint's coarsest point{}",
                        if s < 1.0 { " (under-resolved)" } else { "" }
                    ))
                    .unwrap_or_default()
            ),
            Err(e) => {
                failures += 1;
                if args.json {
                    println!(
                        "{}",
                        serde_json::json!({"image": path.display().to_string(), "error": e})
                    );
                } else {
                    eprintln!("{}: {e}", path.display());
                }
            }
        }
    }
    if failures > 0 {
        return Err(format!("{failures} of {} images gave no fix", args.images.len()).into());
    }
    Ok(())
}
