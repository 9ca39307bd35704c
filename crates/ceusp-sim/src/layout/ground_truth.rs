//! A location's ground truth as text: its GPS lines (DenseUAV's `Dense_GPS_*.txt`, one
//! per drone image, the image centre's ground point) and, for oblique datasets, its
//! `pose.csv` rows (the gimbal attitude of each frame).

use super::{drone_cameras, drone_poses, DatasetSpec, Location, Split};
use crate::dataset::denseuav::{self, DenseView, Height};
use crate::dataset::gps::GpsEntry;

/// The GPS lines of a location (one per drone image, as DenseUAV).
pub fn gps_entries(spec: &DatasetSpec, loc: &Location) -> Vec<GpsEntry> {
    let geo = spec.georef();
    let dir = match loc.split {
        Split::Train => denseuav::TRAIN_DRONE,
        Split::Test => denseuav::QUERY_DRONE,
    };
    // The image centre's ground point: the drone's position at nadir, the location (not
    // the camera, which stands off) for oblique frames.
    drone_poses(spec, loc)
        .iter()
        .zip(Height::ALL)
        .map(|(pose, h)| GpsEntry {
            path: format!("{dir}/{}/{}", loc.id, DenseView::Drone(h).file_name()),
            position: geo.to_geo(pose.x, pose.y),
            height_m: (pose.alt * 100.0).round() / 100.0,
        })
        .collect()
}

/// Header of `pose.csv`.
pub const POSE_HEADER: &str = "file,pitch,roll,yaw,agl_m,camera";

/// Name of the pose file at the dataset root (oblique datasets).
pub const POSE_FILE: &str = "pose.csv";

/// The `pose.csv` rows of a location (oblique datasets; empty for nadir ones): the file
/// relative to the dataset root, the gimbal pitch, roll and yaw in degrees, the height
/// above ground and the camera (`hfov:<degrees>`).
pub fn pose_rows(spec: &DatasetSpec, loc: &Location) -> Vec<String> {
    let dir = match loc.split {
        Split::Train => denseuav::TRAIN_DRONE,
        Split::Test => denseuav::QUERY_DRONE,
    };
    drone_cameras(spec, loc)
        .iter()
        .zip(Height::ALL)
        .filter_map(|(cam, h)| {
            let g = cam.gimbal?;
            Some(format!(
                "{dir}/{}/{},{:.6},{:.6},{:.6},{:.6},hfov:{}",
                loc.id,
                DenseView::Drone(h).file_name(),
                g.pitch_deg,
                g.roll_deg,
                g.yaw_deg,
                cam.pose.alt,
                spec.hfov_deg
            ))
        })
        .collect()
}
