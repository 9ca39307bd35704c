//! Location sampling and the writer of the DenseUAV layout.
//!
//! Locations lie on north–south flight lines flown in a serpentine, a few tens of metres
//! apart, so neighbouring footprints overlap heavily as in DenseUAV. Training lines fill
//! the west of the survey area and test lines the east, with a gap between them, so the
//! two areas never share a location. The satellite gallery holds every location (train
//! and test), as in DenseUAV's `test/gallery_satellite`.
//!
//! Split by concept: the dataset's parameters ([`DatasetSpec`], [`GeoRef`]), the location
//! plan ([`plan_locations`]), the drone cameras of a location ([`drone_cameras`]), the
//! rendering of its images ([`render_location`]), its ground truth as text
//! ([`gps_entries`], [`pose_rows`]) and the writer that puts it all on disk
//! ([`generate_dataset`]).

mod cameras;
mod ground_truth;
mod locations;
mod spec;
mod views;
mod writer;

pub use cameras::{drone_cameras, drone_gimbals, drone_poses};
pub use ground_truth::{gps_entries, pose_rows, POSE_FILE, POSE_HEADER};
pub use locations::{plan_locations, Location, Split};
pub use spec::{DatasetSpec, GeoRef, Preset, DEFAULT_ORIGIN_DEG};
pub use views::{render_camera, render_drone, render_location, tile_keys, LocationImages};
pub use writer::{generate_dataset, image_path, write_jpeg, write_tiff, GenerationReport};
