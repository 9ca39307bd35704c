//! Errors of the generator.

use std::fmt;
use std::path::PathBuf;

use ceusp_edge::ErrorKind;

/// Why generating or reading synthetic data failed.
#[derive(Debug)]
#[non_exhaustive]
pub enum SimError {
    /// A parameter is out of its domain (the message says which).
    InvalidSpec(String),
    /// A file could not be written or read.
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An image could not be encoded or decoded.
    Image {
        /// The path involved.
        path: PathBuf,
        /// The codec's message.
        message: String,
    },
    /// A dataset reader failed.
    Dataset(crate::dataset::DatasetError),
    /// A location has no entry in the GPS file.
    MissingGps(String),
    /// `DatasetSpec::style` names no style (`appearance::Style::preset`).
    UnknownStyle(u8),
}

impl SimError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn image(path: impl Into<PathBuf>, e: impl fmt::Display) -> Self {
        SimError::Image {
            path: path.into(),
            message: e.to_string(),
        }
    }
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::InvalidSpec(m) => write!(f, "invalid simulation parameters: {m}"),
            SimError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            SimError::Image { path, message } => {
                write!(f, "{}: image codec: {message}", path.display())
            }
            SimError::Dataset(e) => write!(f, "{e}"),
            SimError::MissingGps(id) => write!(f, "location {id} has no GPS entry"),
            SimError::UnknownStyle(n) => write!(
                f,
                "unknown appearance style {n} (known: 0–{})",
                super::appearance::Style::COUNT - 1
            ),
        }
    }
}

impl std::error::Error for SimError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SimError::Io { source, .. } => Some(source),
            SimError::Dataset(e) => Some(e),
            _ => None,
        }
    }
}

impl ceusp_edge::Error for SimError {
    fn kind(&self) -> ErrorKind {
        match self {
            SimError::InvalidSpec(_) | SimError::UnknownStyle(_) => ErrorKind::InvalidInput,
            SimError::Io { .. } | SimError::Image { .. } => ErrorKind::Other,
            SimError::Dataset(e) => ceusp_edge::Error::kind(e),
            SimError::MissingGps(_) => ErrorKind::Corrupt,
        }
    }
}

impl From<crate::dataset::DatasetError> for SimError {
    fn from(e: crate::dataset::DatasetError) -> Self {
        SimError::Dataset(e)
    }
}
