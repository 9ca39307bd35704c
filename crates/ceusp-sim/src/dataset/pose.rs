//! Per-frame camera poses: the `pose.csv` that goes with oblique drone frames.
//!
//! ```text
//! file,pitch,roll,yaw,agl_m,camera
//! test/query_drone/000012/H90.JPG,-45.000000,0.500000,131.250000,90.000000,hfov:77.32
//! ```
//!
//! - `file`: the frame, relative to the CSV's folder (or absolute), `/`-separated;
//! - `pitch`, `roll`, `yaw`: gimbal attitude in degrees, DJI's convention
//!   ([`ceusp_edge::rectify::GimbalPose`]: pitch −90 looks straight down, yaw is the compass
//!   heading of the optical axis, roll turns image-right down);
//! - `agl_m`: height above the ground seen, metres;
//! - `camera`: `hfov:DEG`, `pinhole:fx:fy:cx:cy` or `pinhole:fx:fy:cx:cy:k1:k2`
//!   ([`ceusp_edge::rectify::CameraModel::parse_spec`]; the frame's pixel size comes from the
//!   image itself).
//!
//! A header row is required (its names are checked), so a shifted column is an error
//! rather than a wrong attitude.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::DatasetError;
use ceusp_edge::rectify::GimbalPose;

/// The header `pose.csv` starts with.
pub const HEADER: [&str; 6] = ["file", "pitch", "roll", "yaw", "agl_m", "camera"];

/// One frame's pose, as read (the camera spec is resolved once the frame's size is known).
#[derive(Clone, Debug, PartialEq)]
pub struct FramePose {
    /// Gimbal attitude and height above ground.
    pub pose: GimbalPose,
    /// The camera spec string (`hfov:…` or `pinhole:…`).
    pub camera: String,
}

impl FramePose {
    /// A checked row: the pose validated, the camera spec not empty (the reason otherwise,
    /// for the caller to put beside its file and line). Shared by `pose.csv` and the
    /// attitude columns of a flight log.
    pub fn checked(pose: GimbalPose, camera: &str) -> Result<FramePose, String> {
        pose.validate().map_err(|e| format!("pose: {e}"))?;
        if camera.is_empty() {
            return Err("camera: empty".into());
        }
        Ok(FramePose {
            pose,
            camera: camera.to_string(),
        })
    }
}

/// The poses of a set of frames, by the frame's path.
#[derive(Clone, Debug, Default)]
pub struct PoseTable {
    by_path: HashMap<PathBuf, FramePose>,
}

impl PoseTable {
    /// Reads `path`; frame paths are resolved against its folder.
    pub fn read(path: &Path) -> Result<PoseTable, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        PoseTable::parse(&text, base, path)
    }

    /// Parses CSV text (`source` names it in errors; paths are joined to `base`).
    pub fn parse(text: &str, base: &Path, source: &Path) -> Result<PoseTable, DatasetError> {
        let bad = |line: usize, reason: String| DatasetError::MalformedPose {
            path: source.to_path_buf(),
            line,
            reason,
        };
        let mut lines = text
            .trim_start_matches('\u{feff}')
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty());
        let (n, header) = lines
            .next()
            .ok_or_else(|| bad(1, "empty pose file".into()))?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names != HEADER {
            return Err(bad(
                n,
                format!("header must be `{}`, got `{header}`", HEADER.join(",")),
            ));
        }
        let mut by_path = HashMap::new();
        for (n, line) in lines {
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            if cols.len() != HEADER.len() {
                return Err(bad(
                    n,
                    format!("{} columns, want {}", cols.len(), HEADER.len()),
                ));
            }
            let number = |i: usize| -> Result<f64, DatasetError> {
                cols[i]
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        bad(
                            n,
                            format!("{}: not a finite number: {:?}", HEADER[i], cols[i]),
                        )
                    })
            };
            let pose = GimbalPose {
                pitch_deg: number(1)?,
                roll_deg: number(2)?,
                yaw_deg: number(3)?,
                agl_m: number(4)?,
            };
            let row = FramePose::checked(pose, cols[5]).map_err(|reason| bad(n, reason))?;
            let file = base.join(cols[0]);
            if by_path.insert(file, row).is_some() {
                return Err(bad(n, format!("{} listed twice", cols[0])));
            }
        }
        Ok(PoseTable { by_path })
    }

    /// The pose of a frame, by the same path the dataset lists it under.
    pub fn get(&self, frame: &Path) -> Option<&FramePose> {
        self.by_path.get(frame)
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.by_path.len()
    }

    /// Whether no frame has a pose.
    pub fn is_empty(&self) -> bool {
        self.by_path.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PoseTable, DatasetError> {
        PoseTable::parse(text, Path::new("/d"), Path::new("pose.csv"))
    }

    #[test]
    fn reads_rows_by_path() {
        let t = parse("file,pitch,roll,yaw,agl_m,camera\na/b.JPG,-45,0.5,131.25,90,hfov:77.32\n\n")
            .unwrap();
        let p = t.get(Path::new("/d/a/b.JPG")).unwrap();
        assert_eq!(p.pose.pitch_deg, -45.0);
        assert_eq!(p.pose.yaw_deg, 131.25);
        assert_eq!(p.camera, "hfov:77.32");
        assert_eq!(t.len(), 1);
    }

    #[test]
    fn refuses_what_only_looks_valid() {
        let h = "file,pitch,roll,yaw,agl_m,camera\n";
        for (text, want) in [
            ("", "empty"),
            ("file,roll,pitch,yaw,agl_m,camera\n", "header"),
            ("a.jpg,-45,0,0,90,hfov:70\n", "header"),
            (&format!("{h}a.jpg,-45,0,0,90\n"), "columns"),
            (&format!("{h}a.jpg,nan,0,0,90,hfov:70\n"), "pitch"),
            (&format!("{h}a.jpg,-45,0,x,90,hfov:70\n"), "yaw"),
            (&format!("{h}a.jpg,10,0,0,90,hfov:70\n"), "pose"),
            (&format!("{h}a.jpg,-45,0,0,-3,hfov:70\n"), "pose"),
            (&format!("{h}a.jpg,-45,0,0,90,\n"), "camera"),
            (
                &format!("{h}a.jpg,-45,0,0,90,hfov:70\na.jpg,-40,0,0,90,hfov:70\n"),
                "twice",
            ),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
