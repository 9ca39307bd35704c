//! `ceusp locate`: drone frames → fixes against a flash table.

use std::path::PathBuf;

use ceusp_edge::eval;
use ceusp_edge::localize::Localizer;
use ceusp_edge::search::{top_k, TopK};
use ceusp_edge::table::{Gallery, TableView};
use clap::Args;

use super::common::{hex, open_encoder, sha256_file};

/// Candidates the localizer sees per frame.
const K: usize = 16;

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
}

/// Runs `ceusp locate`.
pub fn run(args: LocateArgs) -> Result<(), Box<dyn std::error::Error>> {
    let bytes = std::fs::read(&args.table).map_err(|e| format!("{}: {e}", args.table.display()))?;
    let table = TableView::parse(&bytes).map_err(|e| format!("{}: {e}", args.table.display()))?;
    let sha = sha256_file(&args.model)?;
    let recorded = table.meta().model_sha256;
    if recorded != [0; 32] && recorded != sha {
        eprintln!(
            "warning: the table was built with model sha256 {}…, not {} ({}…)",
            &hex(&recorded)[..16],
            args.model.display(),
            &hex(&sha)[..16]
        );
    }
    let encoder = open_encoder(&args.model, args.size)?;
    let localizer = Localizer::default();
    let mut failures = 0;
    for path in &args.images {
        let result = encoder
            .encode_path(path)
            .map_err(|e| e.to_string())
            .and_then(|d| eval::query_code(&table, &d).map_err(|e| e.to_string()))
            .and_then(|(codes, scale)| {
                let q =
                    ceusp_edge::descriptor::Query::new(&codes, scale).map_err(|e| e.to_string())?;
                let top: TopK<K> = top_k(&table, &q, None).map_err(|e| e.to_string())?;
                localizer.fix(&top).map_err(|e| e.to_string())
            });
        match result {
            Ok(fix) if args.json => println!(
                "{}",
                serde_json::json!({
                    "image": path.display().to_string(),
                    "lat": fix.position.lat_deg(),
                    "lon": fix.position.lon_deg(),
                    "best_tile": fix.best_tile,
                    "best_lat": fix.best_position.lat_deg(),
                    "best_lon": fix.best_position.lon_deg(),
                    "score": fix.score,
                    "confidence": fix.confidence,
                    "support": fix.support,
                })
            ),
            Ok(fix) => println!(
                "{}: {:.7}, {:.7}  tile {} (score {:.4}, confidence {:.4}, {} tiles averaged)",
                path.display(),
                fix.position.lat_deg(),
                fix.position.lon_deg(),
                fix.best_tile,
                fix.score,
                fix.confidence,
                fix.support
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
