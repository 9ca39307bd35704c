//! The synthetic world of ceusp-edge: a procedural, seeded city with DenseUAV-style
//! satellite and drone views and GPS ground truth, and the readers and writers of the
//! dataset layouts ([`dataset`]) that the same evaluation runs on, sim or real.
//!
//! - [`world`]: the vector scene (roads, blocks, buildings, trees, cars, water) and its
//!   spatial index;
//! - [`appearance`]: epochs (current / `_old` satellite vintages, drone campaign), materials,
//!   and styles (the look of a whole dataset: `DatasetSpec::style`);
//! - [`render`]: orthophoto tiles, satellite crops, perspective drone views;
//! - [`camera`], [`sensor`]: the drone camera (nadir pose or gimbal attitude) and imaging chain;
//! - [`layout`]: location sampling and the DenseUAV-layout writer (with `pose.csv` for
//!   oblique frames);
//! - [`flight`]: continuous trajectories with per-frame ground truth;
//! - [`baseline`]: non-learned descriptors that calibrate the task's difficulty.
//!
//! Everything is a pure function of the seed: each object, tile and image draws from its
//! own keyed generator ([`rng`]), so output is byte-identical across runs and thread counts.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod appearance;
pub mod baseline;
pub mod camera;
pub mod dataset;
mod error;
pub mod flight;
pub mod geom;
pub mod layout;
pub mod noise;
pub mod render;
pub mod rng;
pub mod sensor;
pub mod world;

pub use error::SimError;
pub use layout::{generate_dataset, DatasetSpec, GenerationReport, Preset};
