//! Tables straight from imagery: a georeferenced orthomosaic (GeoTIFF) or a folder of
//! slippy-map tiles (XYZ) is cut into north-up crops on a ground grid and encoded in one
//! streaming pass, resumable from a checkpoint.
//!
//! ```text
//! GeoTIFF / XYZ ─▶ Georef (pixel ↔ map ↔ WGS-84) ─▶ grid over --area ─▶ crop (resampled) ─▶ encoder ─▶ table
//! ```
//!
//! A crop is what `ceusp build-table --tiles` would have read from a file, so
//! `--save-crops` writes them out and the tiles + CSV path rebuilds the same table.

mod build;
mod crop;
mod crs;
mod dsm;
mod error;
mod geotiff;
mod grid;
mod region;
mod source;
mod table;
mod xyz;

pub use build::{build_descriptors, crop_file, Checkpoint, ImageryOutcome, Skipped};
pub use crop::{cut_crop, Crop};
pub use crs::Crs;
pub use dsm::{write_dsm, write_sim_dsm, Dsm, SurfaceAt};
pub use error::ImageryError;
pub use geotiff::{GeoTiff, GeoTiffTags};
pub use grid::{plan_grid, Area, GridPlan, PlannedTile};
pub use region::{
    merge_tables, plan_region, ImageryId, Manifest, ProjectionRef, Region, RegionSpec, ShardCell,
    MANIFEST_FORMAT, PROJECTION_SAMPLE,
};
pub use source::{Affine, Georef, Imagery, PixelRect, Window};
pub use table::{imagery_table, plan_table, ImageryTableSpec};
pub use xyz::XyzTiles;
