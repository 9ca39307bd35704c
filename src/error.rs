//! The crate's error convention, modelled on embedded-hal: every module has its own small,
//! `Copy` error enum with a precise message, and all of them map onto one coarse
//! [`ErrorKind`] through the [`Error`] trait, so generic code (a firmware main loop, a
//! serial status byte) can react to the class of failure without knowing each enum.

/// The class of a failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ErrorKind {
    /// The bytes are damaged: truncated, bad magic, CRC mismatch, inconsistent fields.
    Corrupt,
    /// Well-formed, but a version, codec or option this build does not support.
    Unsupported,
    /// Sizes disagree: a descriptor of the wrong dimension, a model of the wrong shape.
    DimensionMismatch,
    /// A fixed capacity (buffer, table, top-K) is too small.
    Capacity,
    /// An argument is outside its domain (NaN, out-of-range coordinate, empty input).
    InvalidInput,
    /// An error from the platform (I/O, decoder) that fits no other class.
    Other,
}

/// Implemented by every error type of this crate.
pub trait Error: core::fmt::Debug + core::fmt::Display {
    /// The class of this error.
    fn kind(&self) -> ErrorKind;
}

impl core::fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ErrorKind::Corrupt => "corrupt data",
            ErrorKind::Unsupported => "unsupported",
            ErrorKind::DimensionMismatch => "dimension mismatch",
            ErrorKind::Capacity => "capacity exceeded",
            ErrorKind::InvalidInput => "invalid input",
            ErrorKind::Other => "other error",
        })
    }
}
