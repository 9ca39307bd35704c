//! The evaluation layer of ceusp-edge and the `ceusp` command-line tool (the binary of
//! this package).
//!
//! [`eval`] measures the whole pipeline on a labelled split: encode queries and gallery
//! with a [`ceusp_encoder::Encoder`], rank exactly or through a flash table of any codec,
//! score with the core's metrics. `ceusp eval` / `ceusp report` run it, and so do the host
//! tests.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod eval;
pub mod fsio;
pub mod imagery;
pub mod mavlink_out;
