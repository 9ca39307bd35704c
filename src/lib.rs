//! # ceusp-edge
//!
//! GPS-denied UAV self-positioning on edge boards, after *CEUSP* (Context-Enhanced
//! cross-view geo-localization for UAV Self-Positioning). Data flows one way:
//!
//! ```text
//! oblique frame + gimbal pose ──rectify──▶ north-up nadir drone frame
//!                             (rectify)
//!
//! drone frame ──encoder──▶ descriptor ──quantize──▶ query code ──search──▶ top-K ──localize──▶ Fix
//!                          (descriptor)             (descriptor)           (search)            (localize)
//!                                       satellite tiles ──▶ flash table (table)
//!
//! Fix per frame ──track──▶ Estimate, or abstain; the prediction narrows the next search
//!                 (track)
//! ```
//!
//! The core (everything re-exported at the top level) is `#![no_std]` with no allocator:
//! fixed capacities as const generics, capacity errors as values, no panics on any input.
//!
//! ```
//! use ceusp_edge::{descriptor, geo::GeoPoint, localize, search, table::{RamTable, TableMeta}};
//!
//! // A 4-d toy gallery of three tiles (the CEUSP descriptor is 2560-d).
//! let mut table: RamTable<8, 4> = RamTable::new(TableMeta::new(GeoPoint::from_degrees(30.0, 120.0)?));
//! table.insert(1, GeoPoint::from_degrees(30.0000, 120.0000)?, &[1.0, 0.0, 0.0, 0.0])?;
//! table.insert(2, GeoPoint::from_degrees(30.0010, 120.0000)?, &[0.0, 1.0, 0.0, 0.0])?;
//! table.insert(3, GeoPoint::from_degrees(30.0020, 120.0000)?, &[0.0, 0.0, 1.0, 0.0])?;
//!
//! // A drone descriptor close to tile 2.
//! let query = descriptor::QueryCode::<4>::quantize(&[0.1, 0.9, 0.05, 0.0])?;
//! let top: search::TopK<3> = search::top_k(&table, &query.as_query(), None)?;
//! assert_eq!(top[0].tile_id, 2);
//!
//! let fix = localize::Localizer::default().fix(&top)?;
//! assert_eq!(fix.best_tile, 2);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## Features
//! - `std` (default): the table builder that writes a `Vec<u8>`, `std::error` integration.
//! - `defmt`: `defmt::Format` on the public types, for firmware logs.
//! - `mavlink`: `GPS_INPUT` frames for PX4 / ArduPilot from the tracker's output.
//!
//! ## The other crates of the workspace
//! - `ceusp-encoder`: the ONNX encoder (tract-onnx) and the image preprocessing of the
//!   model's input contract;
//! - `ceusp-sim`: the synthetic world (procedural city, satellite and drone views) and the
//!   DenseUAV / University-1652 dataset readers;
//! - `ceusp-cli`: pipeline accuracy on a labelled split (`ceusp_cli::eval`) and the `ceusp`
//!   command-line tool.
#![cfg_attr(not(feature = "std"), no_std)]
// Denied everywhere; the exceptions are the table scan's kernels and builds: SIMD loads and
// `asm!` (`search::kernel`), and the calls of target-feature builds after run-time feature
// detection (`search::variants`), each with its SAFETY comment.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod descriptor;
mod error;
pub mod geo;
pub mod localize;
#[cfg(feature = "mavlink")]
pub mod mavlink;
pub mod metrics;
pub mod protocol;
pub mod rectify;
pub mod search;
pub mod table;
pub mod track;

pub use error::{Error, ErrorKind};
