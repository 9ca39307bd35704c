//! The DenseUAV layout.
//!
//! ```text
//! Dense_GPS_ALL.txt  Dense_GPS_train.txt  Dense_GPS_test.txt
//! train/drone/<id>/H80.JPG H90.JPG H100.JPG
//! train/satellite/<id>/H80.tif H80_old.tif H90.tif H90_old.tif H100.tif H100_old.tif
//! test/query_drone/<id>/…          (test locations only)
//! test/gallery_satellite/<id>/…    (train and test locations)
//! ```

use std::path::{Path, PathBuf};

use super::{list_locations, DatasetError, GpsTable, Location};
use ceusp_edge::geo::GeoPoint;

/// DenseUAV's three flight heights (and the matching satellite scales).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Height {
    /// 80 m.
    H80,
    /// 90 m.
    H90,
    /// 100 m.
    H100,
}

impl Height {
    /// All heights, low to high.
    pub const ALL: [Height; 3] = [Height::H80, Height::H90, Height::H100];

    /// The nominal height in metres.
    pub fn metres(self) -> f64 {
        match self {
            Height::H80 => 80.0,
            Height::H90 => 90.0,
            Height::H100 => 100.0,
        }
    }

    /// The file-name stem (`H80`).
    pub fn stem(self) -> &'static str {
        match self {
            Height::H80 => "H80",
            Height::H90 => "H90",
            Height::H100 => "H100",
        }
    }

    /// DenseUAV's satellite crop side for this height, in source pixels.
    pub fn satellite_crop_px(self) -> u32 {
        match self {
            Height::H80 => 640,
            Height::H90 => 768,
            Height::H100 => 896,
        }
    }
}

/// Satellite vintage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SatVintage {
    /// `H80.tif`.
    Current,
    /// `H80_old.tif`.
    Old,
}

/// What one DenseUAV image file shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DenseView {
    /// A drone image at a height (`H80.JPG`).
    Drone(Height),
    /// A satellite crop at a height's scale (`H80.tif`, `H80_old.tif`).
    Satellite(Height, SatVintage),
}

impl DenseView {
    /// The file name DenseUAV uses.
    pub fn file_name(self) -> String {
        match self {
            DenseView::Drone(h) => format!("{}.JPG", h.stem()),
            DenseView::Satellite(h, SatVintage::Current) => format!("{}.tif", h.stem()),
            DenseView::Satellite(h, SatVintage::Old) => format!("{}_old.tif", h.stem()),
        }
    }

    /// Recognises a DenseUAV file name (case-insensitive extension).
    pub fn parse(file_name: &str) -> Option<DenseView> {
        let (stem, ext) = file_name.rsplit_once('.')?;
        let (hs, old) = match stem.strip_suffix("_old") {
            Some(s) => (s, true),
            None => (stem, false),
        };
        let h = Height::ALL.into_iter().find(|h| h.stem() == hs)?;
        match ext.to_ascii_lowercase().as_str() {
            "jpg" | "jpeg" if !old => Some(DenseView::Drone(h)),
            "tif" | "tiff" => Some(DenseView::Satellite(
                h,
                if old {
                    SatVintage::Old
                } else {
                    SatVintage::Current
                },
            )),
            _ => None,
        }
    }

    /// The six satellite views of a location, in DenseUAV's order.
    pub fn satellites() -> [DenseView; 6] {
        let mut v = [DenseView::Drone(Height::H80); 6];
        for (i, h) in Height::ALL.into_iter().enumerate() {
            v[2 * i] = DenseView::Satellite(h, SatVintage::Current);
            v[2 * i + 1] = DenseView::Satellite(h, SatVintage::Old);
        }
        v
    }
}

/// Relative directories of the four DenseUAV folders.
pub const TRAIN_DRONE: &str = "train/drone";
/// Training satellite crops.
pub const TRAIN_SATELLITE: &str = "train/satellite";
/// Test drone queries.
pub const QUERY_DRONE: &str = "test/query_drone";
/// The satellite gallery (train + test locations).
pub const GALLERY_SATELLITE: &str = "test/gallery_satellite";
/// GPS files.
pub const GPS_ALL: &str = "Dense_GPS_ALL.txt";
/// GPS of the training locations.
pub const GPS_TRAIN: &str = "Dense_GPS_train.txt";
/// GPS of the test locations.
pub const GPS_TEST: &str = "Dense_GPS_test.txt";

/// A DenseUAV-layout dataset on disk.
#[derive(Clone, Debug)]
pub struct DenseUav {
    /// The dataset root.
    pub root: PathBuf,
    /// `train/drone`.
    pub train_drone: Vec<Location>,
    /// `train/satellite`.
    pub train_satellite: Vec<Location>,
    /// `test/query_drone`.
    pub query_drone: Vec<Location>,
    /// `test/gallery_satellite`.
    pub gallery_satellite: Vec<Location>,
    /// `Dense_GPS_ALL.txt`.
    pub gps: GpsTable,
}

impl DenseUav {
    /// Opens a dataset: lists the four folders and parses `Dense_GPS_ALL.txt`.
    pub fn open(root: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let root = root.as_ref().to_path_buf();
        if !root.is_dir() {
            return Err(DatasetError::MissingDir(root));
        }
        Ok(DenseUav {
            train_drone: list_locations(&root.join(TRAIN_DRONE))?,
            train_satellite: list_locations(&root.join(TRAIN_SATELLITE))?,
            query_drone: list_locations(&root.join(QUERY_DRONE))?,
            gallery_satellite: list_locations(&root.join(GALLERY_SATELLITE))?,
            gps: GpsTable::read(&root.join(GPS_ALL))?,
            root,
        })
    }

    /// The ground-truth position of a location id.
    pub fn position(&self, id: &str) -> Option<GeoPoint> {
        self.gps.position(id)
    }

    /// The images of a location that show a given view.
    pub fn view(loc: &Location, view: DenseView) -> Option<&Path> {
        loc.images
            .iter()
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .and_then(DenseView::parse)
                    == Some(view)
            })
            .map(PathBuf::as_path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_names_round_trip() {
        for h in Height::ALL {
            for v in [
                DenseView::Drone(h),
                DenseView::Satellite(h, SatVintage::Current),
                DenseView::Satellite(h, SatVintage::Old),
            ] {
                assert_eq!(DenseView::parse(&v.file_name()), Some(v));
            }
        }
        assert_eq!(
            DenseView::parse("H80.jpg"),
            Some(DenseView::Drone(Height::H80))
        );
        assert_eq!(DenseView::parse("H80_old.JPG"), None);
        assert_eq!(DenseView::parse("H85.tif"), None);
        assert_eq!(DenseView::parse("noext"), None);
    }

    #[test]
    fn missing_root_is_a_typed_error() {
        let e = DenseUav::open("/nonexistent/denseuav").unwrap_err();
        assert!(matches!(e, DatasetError::MissingDir(_)));
        assert_eq!(
            ceusp_edge::Error::kind(&e),
            ceusp_edge::ErrorKind::InvalidInput
        );
    }
}
