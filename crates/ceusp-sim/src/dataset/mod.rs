//! Readers (and the GPS writer) for the DenseUAV and University-1652 dataset layouts
//! (feature `std`; no image decoding here: they list locations and image paths).
//!
//! The same table-building and evaluation code runs on the synthetic world (which is
//! written in DenseUAV's layout by [`crate::layout`]) and on the real datasets.
//!
//! - [`denseuav`]: `train/{drone,satellite}/<id>/`, `test/{query_drone,gallery_satellite}/<id>/`
//!   and the `Dense_GPS_*.txt` ground truth;
//! - [`university1652`]: `train/{drone,satellite,street,google}/<id>/` and
//!   `test/{query,gallery}_{drone,satellite,street}/<id>/`;
//! - [`gps`]: the `<path> E<lon> N<lat> <height>` line format;
//! - [`pose`]: the per-frame gimbal poses of oblique frames (`pose.csv`).

pub mod denseuav;
pub mod gps;
pub mod pose;
pub mod university1652;

use std::fmt;
use std::path::{Path, PathBuf};

use ceusp_edge::ErrorKind;

pub use denseuav::{DenseUav, DenseView, Height, SatVintage};
pub use gps::{GpsEntry, GpsTable};
pub use pose::{FramePose, PoseTable};
pub use university1652::University1652;

/// Why a dataset could not be read.
#[derive(Debug)]
#[non_exhaustive]
pub enum DatasetError {
    /// A required directory is missing.
    MissingDir(PathBuf),
    /// A required file is missing.
    MissingFile(PathBuf),
    /// A directory or file could not be read.
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A line of a GPS file does not parse.
    MalformedGps {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A line of a pose file does not parse.
    MalformedPose {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A location folder name is not valid UTF-8.
    BadName(PathBuf),
}

impl fmt::Display for DatasetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatasetError::MissingDir(p) => write!(f, "{}: directory not found", p.display()),
            DatasetError::MissingFile(p) => write!(f, "{}: file not found", p.display()),
            DatasetError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            DatasetError::MalformedGps { path, line, reason } => {
                write!(f, "{}:{line}: malformed GPS line: {reason}", path.display())
            }
            DatasetError::MalformedPose { path, line, reason } => {
                write!(f, "{}:{line}: malformed pose row: {reason}", path.display())
            }
            DatasetError::BadName(p) => write!(f, "{}: name is not valid UTF-8", p.display()),
        }
    }
}

impl std::error::Error for DatasetError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            DatasetError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl ceusp_edge::Error for DatasetError {
    fn kind(&self) -> ErrorKind {
        match self {
            DatasetError::MissingDir(_) | DatasetError::MissingFile(_) => ErrorKind::InvalidInput,
            DatasetError::MalformedGps { .. }
            | DatasetError::MalformedPose { .. }
            | DatasetError::BadName(_) => ErrorKind::Corrupt,
            DatasetError::Io { .. } => ErrorKind::Other,
        }
    }
}

/// One location folder: its id (the folder name) and its image files, sorted by name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// Folder name (DenseUAV: zero-padded index; University-1652: building id).
    pub id: String,
    /// The folder.
    pub dir: PathBuf,
    /// Image files in the folder, sorted by file name.
    pub images: Vec<PathBuf>,
}

const IMAGE_EXTENSIONS: [&str; 6] = ["jpg", "jpeg", "png", "tif", "tiff", "bmp"];

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let io = |source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut v = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        v.push(entry.map_err(io)?.path());
    }
    v.sort();
    Ok(v)
}

/// Lists the location folders under `dir` (each sub-directory is one location).
///
/// Fails with [`DatasetError::MissingDir`] when `dir` does not exist.
pub fn list_locations(dir: &Path) -> Result<Vec<Location>, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::MissingDir(dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for sub in read_dir_sorted(dir)? {
        if !sub.is_dir() {
            continue;
        }
        let id = sub
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| DatasetError::BadName(sub.clone()))?
            .to_owned();
        let images = read_dir_sorted(&sub)?
            .into_iter()
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        out.push(Location {
            id,
            dir: sub,
            images,
        });
    }
    Ok(out)
}
