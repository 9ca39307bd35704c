//! The typed errors of the imagery doors.

use std::fmt;
use std::path::PathBuf;

/// Why imagery could not become a table.
#[derive(Debug)]
#[non_exhaustive]
pub enum ImageryError {
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TIFF could not be decoded.
    Tiff {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// The GeoTIFF carries no usable georeferencing (no tie point + pixel scale, no
    /// model transformation, or no GeoKey directory).
    NoGeoreference {
        /// The file.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// The raster is rotated or sheared relative to its CRS: crops would need a
    /// general affine resampling that this reader does not do.
    RotatedTransform {
        /// The file.
        path: PathBuf,
    },
    /// The CRS is unknown to, or not projectable by, the transform library.
    UnsupportedCrs {
        /// The file that names it, where known.
        path: Option<PathBuf>,
        /// The EPSG code (32767 = user-defined).
        epsg: u32,
        /// Why.
        why: String,
    },
    /// The pixel layout is not one this reader decodes (8-bit grey, grey + alpha, RGB or
    /// RGBA, chunky).
    UnsupportedImage {
        /// The file.
        path: PathBuf,
        /// The layout found.
        reason: String,
    },
    /// An XYZ folder has no tiles at the zoom, or tiles of different sizes.
    BadTiles {
        /// The folder.
        dir: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// `--strict`: a crop needs a tile that the folder lacks.
    MissingTile {
        /// The tile's path.
        path: PathBuf,
    },
    /// `--area` could not be read, or is empty.
    BadArea(String),
    /// No grid point of the area has its whole crop inside the imagery.
    AreaOutsideImagery {
        /// Grid points planned in the area.
        planned: usize,
    },
    /// A grid or crop parameter is out of range.
    BadParameter(String),
    /// The checkpoint belongs to another run (other model, imagery or grid).
    CheckpointMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// Which field differs.
        field: String,
    },
    /// The encoder failed on a crop.
    Encoder(ceusp_encoder::EncoderError),
    /// The table could not be built from the descriptors.
    Table(crate::eval::EvalError),
    /// Not even a one-tile table fits the flash budget.
    ShardOverBudget {
        /// The budget, bytes.
        budget: usize,
        /// A one-tile table's size, bytes.
        needed: usize,
    },
    /// A region manifest is malformed, or does not match what it is used with.
    BadManifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// Tables or a region from another encoder model.
    ModelMismatch {
        /// Which.
        what: String,
    },
    /// Shard tables that cannot be merged (codec, dimension, projection, shared tile ids).
    MergeMismatch {
        /// The table that differs.
        path: PathBuf,
        /// How.
        what: String,
    },
}

impl fmt::Display for ImageryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageryError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            ImageryError::Tiff { path, reason } => {
                write!(f, "{}: not a readable TIFF: {reason}", path.display())
            }
            ImageryError::NoGeoreference { path, reason } => {
                write!(f, "{}: no georeferencing: {reason}", path.display())
            }
            ImageryError::RotatedTransform { path } => write!(
                f,
                "{}: the raster is rotated or sheared (ModelTransformation has off-diagonal terms); \
                 warp it north-up first (e.g. gdalwarp)",
                path.display()
            ),
            ImageryError::UnsupportedCrs { path, epsg, why } => {
                if let Some(p) = path {
                    write!(f, "{}: ", p.display())?;
                }
                write!(f, "unsupported CRS EPSG:{epsg}: {why}")
            }
            ImageryError::UnsupportedImage { path, reason } => {
                write!(f, "{}: unsupported pixel layout: {reason}", path.display())
            }
            ImageryError::BadTiles { dir, reason } => write!(f, "{}: {reason}", dir.display()),
            ImageryError::MissingTile { path } => {
                write!(f, "missing tile {} (--strict)", path.display())
            }
            ImageryError::BadArea(why) => write!(f, "--area: {why}"),
            ImageryError::AreaOutsideImagery { planned } => write!(
                f,
                "the area is outside the imagery: none of its {planned} grid points has its crop inside"
            ),
            ImageryError::BadParameter(why) => f.write_str(why),
            ImageryError::CheckpointMismatch { path, field } => write!(
                f,
                "{}: a checkpoint of another run ({field} differs); pass the same arguments, or \
                 delete it to start over",
                path.display()
            ),
            ImageryError::Encoder(e) => write!(f, "encoder: {e}"),
            ImageryError::Table(e) => write!(f, "table: {e}"),
            ImageryError::ShardOverBudget { budget, needed } => write!(
                f,
                "a shard over budget: a one-tile table needs {needed} B, the flash budget is {budget} B"
            ),
            ImageryError::BadManifest { path, why } => write!(f, "{}: {why}", path.display()),
            ImageryError::ModelMismatch { what } => write!(f, "model mismatch: {what}"),
            ImageryError::MergeMismatch { path, what } => {
                write!(f, "{}: cannot merge: {what}", path.display())
            }
        }
    }
}

impl std::error::Error for ImageryError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ImageryError::Io { source, .. } => Some(source),
            ImageryError::Encoder(e) => Some(e),
            ImageryError::Table(e) => Some(e),
            _ => None,
        }
    }
}

impl From<ceusp_encoder::EncoderError> for ImageryError {
    fn from(e: ceusp_encoder::EncoderError) -> Self {
        ImageryError::Encoder(e)
    }
}

impl ImageryError {
    /// A TIFF decoder's or encoder's error on `path`.
    pub(crate) fn tiff(path: &std::path::Path, e: tiff::TiffError) -> Self {
        ImageryError::Tiff {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    }

    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        ImageryError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

impl ceusp_edge::Error for ImageryError {
    fn kind(&self) -> ceusp_edge::ErrorKind {
        use ceusp_edge::ErrorKind as K;
        match self {
            ImageryError::Io { .. } | ImageryError::Encoder(_) | ImageryError::Table(_) => K::Other,
            ImageryError::Tiff { .. } | ImageryError::CheckpointMismatch { .. } => K::Corrupt,
            ImageryError::RotatedTransform { .. }
            | ImageryError::UnsupportedCrs { .. }
            | ImageryError::UnsupportedImage { .. } => K::Unsupported,
            ImageryError::NoGeoreference { .. }
            | ImageryError::BadTiles { .. }
            | ImageryError::MissingTile { .. }
            | ImageryError::BadArea(_)
            | ImageryError::AreaOutsideImagery { .. }
            | ImageryError::BadParameter(_)
            | ImageryError::BadManifest { .. }
            | ImageryError::MergeMismatch { .. } => K::InvalidInput,
            ImageryError::ShardOverBudget { .. } => K::Capacity,
            ImageryError::ModelMismatch { .. } => K::DimensionMismatch,
        }
    }
}
