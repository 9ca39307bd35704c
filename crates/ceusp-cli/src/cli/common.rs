//! Pieces the pipeline subcommands share: opening a model, hashing it, the bundled paths.

use std::path::{Path, PathBuf};

use ceusp_encoder::{Encoder, InputContract};
use sha2::{Digest, Sha256};

/// The bundled int8 encoder, relative to the repository root.
pub const BUNDLED_INT8: &str = "models/bundled/ceusp_edge_int8.onnx";
/// The bundled float encoder, relative to the repository root.
pub const BUNDLED_F32: &str = "models/bundled/ceusp_edge_f32.onnx";

/// A bundled model path: as given if it exists, else relative to the crate's source tree
/// (so `cargo run` works from any directory of a checkout).
pub fn bundled(rel: &str) -> PathBuf {
    let p = PathBuf::from(rel);
    if p.is_file() {
        return p;
    }
    // This crate sits at crates/ceusp-cli of the checkout.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

/// Loads an encoder; the input side comes from the model's declared input unless given.
/// The model is checked first (a regular file of at most
/// [`MAX_MODEL_BYTES`](ceusp_cli::fsio::MAX_MODEL_BYTES)), so a FIFO or a device cannot
/// block or exhaust the loader.
pub fn open_encoder(path: &Path, size: Option<u32>) -> Result<Encoder, Box<dyn std::error::Error>> {
    ceusp_cli::fsio::check_model(path)?;
    let contract = match size {
        Some(s) => InputContract::new(s),
        None => InputContract::from_onnx(path)?,
    };
    Ok(Encoder::load(path, contract)?)
}

/// SHA-256 of a model file (the table header records the model's, so a mismatch can be
/// seen): checked as [`open_encoder`] checks it, then hashed as a stream.
pub fn sha256_file(path: &Path) -> Result<[u8; 32], ceusp_cli::fsio::FileError> {
    ceusp_cli::fsio::check_model(path)?;
    let err = |source| ceusp_cli::fsio::FileError::Io {
        op: "reading",
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(err)?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(err)?;
    Ok(hasher.finalize().into())
}

/// Lower-case hex of a hash.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `--pose` / `--footprint-m`, shared by `ceusp eval` and `ceusp locate`.
#[derive(Clone, Debug, clap::Args)]
pub struct PoseArgs {
    /// Gimbal poses of the frames (`pose.csv`: file, pitch, roll, yaw, agl_m, camera,
    /// files relative to the CSV's folder): each frame is rectified to a north-up nadir
    /// view before encoding (see `ceusp_sim::dataset::pose`).
    #[arg(long)]
    pub pose: Option<std::path::PathBuf>,
    /// Ground side of the rectified view, metres (default: the camera's nadir footprint
    /// at the frame's height).
    #[arg(long)]
    pub footprint_m: Option<f64>,
}

impl PoseArgs {
    /// The pose table (if any) and the rectification options, both checked.
    pub fn load(
        &self,
    ) -> Result<
        (
            Option<ceusp_sim::dataset::PoseTable>,
            ceusp_encoder::preprocess::RectifyOptions,
        ),
        Box<dyn std::error::Error>,
    > {
        if let Some(f) = self.footprint_m {
            if !(f.is_finite() && f > 0.0) {
                return Err(format!("--footprint-m must be a finite number > 0, got {f}").into());
            }
        }
        let poses = match &self.pose {
            Some(p) => Some(ceusp_sim::dataset::PoseTable::read(p)?),
            None => None,
        };
        let options = ceusp_encoder::preprocess::RectifyOptions {
            footprint_m: self.footprint_m,
            out_px: None,
        };
        Ok((poses, options))
    }
}
