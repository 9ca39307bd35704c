//! `ceusp adapt`: self-supervised adaptation of the encoder to an area from the satellite
//! tiles its table is built from. The training itself is PyTorch (`models/ceusp/adapt.py`);
//! this drives it with the toolchain's pinned venv, so the real-area recipe is one tool.

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Args;

use super::common::bundled;

/// `ceusp adapt (--tiles DIR --coords CSV | --dataset ROOT) --out DIR`.
#[derive(Debug, Args)]
pub struct AdaptArgs {
    /// A folder of tiles (the table's `file,lat,lon` CSV in `--coords` names them).
    #[arg(long, conflicts_with = "dataset", requires = "coords")]
    pub tiles: Option<PathBuf>,
    /// The tiles' CSV (`file,lat,lon`, files relative to `--tiles`).
    #[arg(long, requires = "tiles")]
    pub coords: Option<PathBuf>,
    /// A DenseUAV-layout root: its `test/gallery_satellite` are the tiles.
    #[arg(long, required_unless_present = "tiles")]
    pub dataset: Option<PathBuf>,
    /// Output folder: the adapted f32 and int8 ONNX, `config.json` (tiles' SHA-256, steps,
    /// every setting), `log.jsonl`, the resume state.
    #[arg(long)]
    pub out: PathBuf,
    /// The trained encoder to start from (a `*.head.pt` or `model.pt`).
    #[arg(long, default_value = "models/bundled/ceusp_edge.head.pt")]
    pub checkpoint: PathBuf,
    /// Adaptation steps (batches of tiles).
    #[arg(long)]
    pub steps: Option<u32>,
    /// A labelled split of the area (DenseUAV layout): R@1 is logged while adapting, to
    /// choose the steps.
    #[arg(long)]
    pub eval_data: Option<PathBuf>,
    /// Continue an interrupted run in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Further `python -m ceusp.adapt` options, after `--` (e.g. `-- --lr 1e-4 --anchor 1`).
    #[arg(last = true)]
    pub extra: Vec<String>,
}

/// Runs `ceusp adapt`.
pub fn run(args: AdaptArgs) -> Result<(), Box<dyn std::error::Error>> {
    let models = bundled("models/ceusp/adapt.py")
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .filter(|m| m.join("ceusp/adapt.py").is_file())
        .ok_or("models/ceusp/adapt.py not found: run ceusp adapt from a checkout of ceusp-edge")?;
    let venv = std::env::var_os("CEUSP_VENV")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/ceusp-edge/venv")))
        .ok_or("set CEUSP_VENV (or HOME) to find the toolchain's venv")?;
    // setup.sh is idempotent (a hash check when the venv is current).
    let status = Command::new("bash")
        .arg(models.join("setup.sh"))
        .env("CEUSP_VENV", &venv)
        .status()?;
    if !status.success() {
        return Err(format!("models/setup.sh failed ({status})").into());
    }
    let checkpoint = if args.checkpoint.is_file() {
        args.checkpoint.clone()
    } else {
        bundled(&args.checkpoint.to_string_lossy())
    };
    let mut cmd = Command::new(venv.join("bin/python"));
    cmd.args(["-m", "ceusp.adapt", "--export", "--checkpoint"])
        .arg(absolute(&checkpoint)?)
        .arg("--out")
        .arg(absolute(&args.out)?);
    if let Some(d) = &args.dataset {
        cmd.arg("--dataset").arg(absolute(d)?);
    }
    if let (Some(t), Some(c)) = (&args.tiles, &args.coords) {
        cmd.arg("--tiles")
            .arg(absolute(t)?)
            .arg("--coords")
            .arg(absolute(c)?);
    }
    if let Some(s) = args.steps {
        cmd.arg("--steps").arg(s.to_string());
    }
    if let Some(e) = &args.eval_data {
        cmd.arg("--eval-data").arg(absolute(e)?);
    }
    if args.resume {
        cmd.arg("--resume");
    }
    cmd.args(&args.extra).env("PYTHONPATH", &models);
    let status = cmd.status()?;
    if !status.success() {
        return Err(format!("python -m ceusp.adapt failed ({status})").into());
    }
    println!(
        "adapted encoder: {} (int8: {}); rebuild the table with it",
        args.out.join("ceusp_adapted_f32.onnx").display(),
        args.out.join("ceusp_adapted_int8.onnx").display()
    );
    Ok(())
}

/// The path made absolute (Python runs with its own working directory semantics).
fn absolute(p: &Path) -> Result<PathBuf, std::io::Error> {
    std::path::absolute(p)
}
