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

/// `--allow-model-mismatch`, shared by the commands that take a model and a table.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct ModelTableArgs {
    /// Use the model even if its SHA-256 differs from the one the table was built with
    /// (another model's descriptors give wrong fixes, often tens of metres off).
    #[arg(long)]
    pub allow_model_mismatch: bool,
}

impl ModelTableArgs {
    /// Whether `model` is the one `table` was built with: `Some(true)`, `Some(false)`
    /// (an error unless `--allow-model-mismatch`, then a warning), or `None` when the
    /// table records no model (all-zero hash). Checked before any frame is encoded.
    pub fn check(
        &self,
        model: &Path,
        table_path: &Path,
        table: &ceusp_edge::table::TableView<'_>,
    ) -> Result<Option<bool>, Box<dyn std::error::Error>> {
        let recorded = ceusp_edge::table::Gallery::meta(table).model_sha256;
        if recorded == [0; 32] {
            return Ok(None);
        }
        let sha = sha256_file(model)?;
        if recorded == sha {
            return Ok(Some(true));
        }
        let what = format!(
            "{} was built with model sha256 {}…, not {} ({}…)",
            table_path.display(),
            &hex(&recorded)[..16],
            model.display(),
            &hex(&sha)[..16]
        );
        if !self.allow_model_mismatch {
            return Err(format!(
                "{what}: another model's descriptors give wrong fixes; rebuild the table with \
                 this model, or pass --allow-model-mismatch"
            )
            .into());
        }
        eprintln!("warning: {what} (--allow-model-mismatch)");
        Ok(Some(false))
    }
}

/// clap value parsers for numeric flags: NaN, infinities and out-of-range values are
/// refused at parse time, and clap's message names the flag
/// (`invalid value 'nan' for '--odometry-sigma <ODOMETRY_SIGMA>': …`).
pub mod num {
    fn parse<T: std::str::FromStr + Into<f64> + Copy>(s: &str) -> Result<(T, f64), String> {
        let v: T = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a number"))?;
        let x: f64 = v.into();
        if !x.is_finite() {
            return Err(format!("{s} is not a finite number"));
        }
        Ok((v, x))
    }

    /// A finite number > 0.
    pub fn positive(s: &str) -> Result<f64, String> {
        match parse::<f64>(s)? {
            (v, x) if x > 0.0 => Ok(v),
            _ => Err(format!("must be > 0, got {s}")),
        }
    }

    /// A finite number ≥ 0.
    pub fn non_negative(s: &str) -> Result<f64, String> {
        match parse::<f64>(s)? {
            (v, x) if x >= 0.0 => Ok(v),
            _ => Err(format!("must be ≥ 0, got {s}")),
        }
    }

    /// A rate in (0, 1].
    pub fn rate(s: &str) -> Result<f32, String> {
        match parse::<f32>(s)? {
            (v, x) if x > 0.0 && x <= 1.0 => Ok(v),
            _ => Err(format!("must be a rate in (0, 1], got {s}")),
        }
    }

    /// A cosine margin in [0, 2] (the difference of two cosines).
    pub fn margin(s: &str) -> Result<f32, String> {
        match parse::<f32>(s)? {
            (v, x) if (0.0..=2.0).contains(&x) => Ok(v),
            _ => Err(format!("must be a cosine margin in [0, 2], got {s}")),
        }
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn non_finite_and_out_of_range_are_refused() {
            for bad in ["nan", "NaN", "inf", "-inf", "1e400", "-1", "0", "x", ""] {
                assert!(super::positive(bad).is_err(), "{bad}");
            }
            assert_eq!(super::positive("1e3"), Ok(1000.0));
            assert_eq!(super::non_negative("0"), Ok(0.0));
            assert!(super::non_negative("-0.1").is_err());
            for bad in ["2", "0", "-0.5", "nan", "1.0001"] {
                assert!(super::rate(bad).is_err(), "{bad}");
            }
            assert_eq!(super::rate("1"), Ok(1.0));
            assert!(super::margin("2.5").is_err() && super::margin("nan").is_err());
            assert_eq!(super::margin("0"), Ok(0.0));
        }
    }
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
    #[arg(long, value_parser = num::positive)]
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
            // Also parsed with `num::positive`; checked here for callers that build it.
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

/// `--dsm` / `--rerank` / `--flat-weight`, shared by `ceusp eval`, `locate` and `fly`
/// (frames with a gimbal attitude).
#[derive(Clone, Debug, clap::Args)]
pub struct SurfaceArgs {
    /// Surface model of the area (a single-band GeoTIFF of heights in metres, any EPSG
    /// CRS): each posed frame's best flat-ground candidates are scored again with the
    /// frame rectified over the heights at each, the ground it could not see masked.
    #[arg(long)]
    pub dsm: Option<std::path::PathBuf>,
    /// Candidates re-scored over the surface model per frame (`locate` and `fly`: at most
    /// 32).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub rerank: u32,
    /// Each re-scored candidate ranks by the mean of its surface score and its flat-ground
    /// score, the latter with this weight (0: the surface score alone).
    #[arg(long, default_value_t = 1.0, value_parser = num::non_negative)]
    pub flat_weight: f64,
    /// Also try each candidate placed this many metres off its tile centre (a 3 × 3
    /// grid, 9 encodes per candidate), keeping its best score: for tables whose tiles lie
    /// farther apart than a few metres.
    #[arg(long, default_value_t = 0.0, value_parser = num::non_negative)]
    pub dsm_search_m: f64,
    /// Side of each surface view before the resize to the model's input, pixels, at most
    /// the frame's shorter side (default: twice the model's input side; 0: the frame's
    /// shorter side, as the flat rectification).
    #[arg(long)]
    pub rerank_px: Option<u32>,
}

impl SurfaceArgs {
    /// The surface model, if one was given; `posed` says whether the frames have gimbal
    /// poses, without which there is nothing to re-rank.
    pub fn load(
        &self,
        posed: bool,
    ) -> Result<Option<ceusp_cli::imagery::Dsm>, Box<dyn std::error::Error>> {
        match &self.dsm {
            Some(_) if !posed => Err("--dsm re-ranks posed frames: give their poses \
                 (--pose pose.csv, or a flight log with the gimbal attitude)"
                .into()),
            Some(p) => Ok(Some(ceusp_cli::imagery::Dsm::open(p)?)),
            None => Ok(None),
        }
    }

    /// The re-rank over `dsm` these arguments ask for, at most `max_k` candidates, for a
    /// model of `input_px`² input.
    pub fn rerank<'a>(
        &self,
        dsm: &'a ceusp_cli::imagery::Dsm,
        max_k: usize,
        input_px: u32,
    ) -> ceusp_cli::eval::relief::SurfaceRerank<'a> {
        ceusp_cli::eval::relief::SurfaceRerank {
            dsm,
            top_k: (self.rerank as usize).min(max_k),
            flat_weight: self.flat_weight as f32,
            search_m: self.dsm_search_m,
            misplace_m: 0.0,
            warp_px: match self.rerank_px {
                Some(0) => None,
                Some(px) => Some(px),
                None => Some(2 * input_px),
            },
        }
    }
}
