//! What defines a dataset: [`DatasetSpec`] (with its [`Preset`]s and checks) and the
//! [`GeoRef`] that maps its world metres to WGS-84. Everything else in the layout reads
//! its parameters from here.

use crate::appearance::Style;
use crate::camera::Pinhole;
use crate::render::{OrthoSpec, Relief};
use crate::world::WorldConfig;
use crate::SimError;
use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};

/// Named parameter sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// DenseUAV-like: 1.6 km world, 2,000 train + 800 test locations, 512 px images.
    Default,
    /// For tests and demos: 0.6 km world, 12 + 6 locations, 128 px images.
    Tiny,
}

/// Everything that defines a generated dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSpec {
    /// Master seed.
    pub seed: u64,
    /// Side of the square world, metres.
    pub area_m: f64,
    /// Training locations.
    pub train: usize,
    /// Test locations.
    pub test: usize,
    /// Geographic position of the world's centre.
    pub origin: GeoPoint,
    /// Orthophoto resolution and tiling.
    pub ortho: OrthoSpec,
    /// Satellite crop sides in orthophoto pixels for H80/H90/H100 (DenseUAV: 640/768/896).
    pub sat_crop_px: [u32; 3],
    /// Satellite output side, px (DenseUAV: 512).
    pub sat_px: u32,
    /// Drone image side, px (square).
    pub drone_px: u32,
    /// Drone camera horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Largest random yaw, degrees.
    pub max_yaw_deg: f64,
    /// Largest random tilt (pitch and roll each), degrees.
    pub max_tilt_deg: f64,
    /// Distance kept between locations and the world's edge, metres.
    pub margin_m: f64,
    /// Gap between the training and test areas, metres.
    pub split_gap_m: f64,
    /// Whether image-up follows the direction of travel (serpentine lines: alternate
    /// lines rotated by 180°, as a camera fixed to the airframe sees them); otherwise
    /// image-up is north. The random yaw is added either way.
    pub track_heading: bool,
    /// Appearance style ([`Style::preset`]; 0 = the original temperate look).
    pub style: u8,
    /// Oblique drone frames: the off-nadir angle of each frame is drawn uniformly in
    /// this range (degrees, within 0–60), the camera is placed so that its principal ray
    /// meets the ground at the location, and `pose.csv` records each frame's attitude.
    /// `None`: nadir frames with the small random tilt.
    pub oblique_deg: Option<(f64, f64)>,
    /// Yaw uniform in 0–360° instead of the track / north-up heading rule.
    pub any_heading: bool,
    /// What drone frames see ([`Relief::Flat`]: the orthophoto on flat ground, an
    /// ablation). Satellite tiles are the same either way.
    pub relief: Relief,
}

/// Hangzhou, near DenseUAV's campuses.
pub const DEFAULT_ORIGIN_DEG: (f64, f64) = (30.3200, 120.3500);

impl DatasetSpec {
    /// The parameters of a preset.
    pub fn preset(p: Preset, seed: u64) -> Self {
        let origin =
            GeoPoint::from_degrees(DEFAULT_ORIGIN_DEG.0, DEFAULT_ORIGIN_DEG.1).unwrap_or_default();
        let default = DatasetSpec {
            seed,
            area_m: 1600.0,
            train: 2000,
            test: 800,
            origin,
            ortho: OrthoSpec::default(),
            sat_crop_px: [640, 768, 896],
            sat_px: 512,
            drone_px: 512,
            // 2·atan(64/80): at 80 m the footprint is 128 m = the H80 crop (640 px × 0.2 m).
            hfov_deg: 77.32,
            max_yaw_deg: 10.0,
            max_tilt_deg: 4.0,
            margin_m: 125.0,
            split_gap_m: 60.0,
            track_heading: true,
            style: 0,
            oblique_deg: None,
            any_heading: false,
            relief: Relief::Scene,
        };
        match p {
            Preset::Default => default,
            Preset::Tiny => DatasetSpec {
                area_m: 560.0,
                train: 12,
                test: 6,
                // Same crops in metres at half the resolution: fast to render.
                ortho: OrthoSpec {
                    gsd_m: 0.4,
                    tile_px: 128,
                    supersample: 2,
                },
                sat_crop_px: [320, 384, 448],
                sat_px: 128,
                drone_px: 128,
                ..default
            },
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: &str| Err(SimError::InvalidSpec(m.to_owned()));
        if !(self.area_m.is_finite() && (200.0..=20_000.0).contains(&self.area_m)) {
            return bad("area must be between 200 m and 20 km");
        }
        if self.train + self.test == 0 || self.test == 0 {
            return bad("need at least one test location");
        }
        if !(self.ortho.gsd_m > 0.01 && self.ortho.gsd_m <= 2.0)
            || self.ortho.tile_px < 16
            || self.ortho.supersample == 0
        {
            return bad("orthophoto gsd must be in (0.01, 2] m, tiles ≥ 16 px, supersample ≥ 1");
        }
        if self.sat_px < 8 || self.drone_px < 8 || self.sat_px > 4096 || self.drone_px > 4096 {
            return bad("image sides must be 8–4096 px");
        }
        if self.sat_crop_px.iter().any(|&c| c < 8) {
            return bad("satellite crops must be ≥ 8 px");
        }
        if !(10.0..=150.0).contains(&self.hfov_deg) {
            return bad("field of view must be 10–150°");
        }
        if !(0.0..=30.0).contains(&self.max_tilt_deg) || !(0.0..=180.0).contains(&self.max_yaw_deg)
        {
            return bad("tilt must be 0–30°, yaw 0–180°");
        }
        if self.margin_m < 0.0 || 2.0 * self.margin_m >= self.area_m || self.split_gap_m < 0.0 {
            return bad("margin must be ≥ 0 and leave a survey area");
        }
        if Style::preset(self.style).is_none() {
            return Err(SimError::UnknownStyle(self.style));
        }
        if let Some((lo, hi)) = self.oblique_deg {
            if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 60.0) {
                return bad("oblique angles must satisfy 0 ≤ min ≤ max ≤ 60°");
            }
        }
        Ok(())
    }

    /// The world this dataset is drawn from.
    pub fn world_config(&self) -> WorldConfig {
        WorldConfig {
            seed: self.seed,
            size_m: self.area_m,
        }
    }

    /// World metres ↔ geographic coordinates.
    pub fn georef(&self) -> GeoRef {
        GeoRef {
            frame: LocalFrame::new(self.origin),
            half: self.area_m / 2.0,
        }
    }

    /// The appearance style (style 0 if `style` is unknown; `validate` rejects that).
    pub fn appearance(&self) -> Style {
        Style::preset(self.style).unwrap_or_else(Style::temperate)
    }

    /// The drone camera intrinsics.
    pub fn pinhole(&self) -> Pinhole {
        Pinhole {
            width: self.drone_px,
            height: self.drone_px,
            hfov_deg: self.hfov_deg,
        }
    }
}

/// Maps world metres (origin at the south-west corner) to WGS-84 and back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoRef {
    frame: LocalFrame,
    half: f64,
}

impl GeoRef {
    /// World → geographic.
    pub fn to_geo(&self, x: f64, y: f64) -> GeoPoint {
        self.frame.to_geo(LocalPoint {
            east_m: x - self.half,
            north_m: y - self.half,
        })
    }

    /// Geographic → world.
    pub fn to_world(&self, p: GeoPoint) -> (f64, f64) {
        let l = self.frame.to_local(p);
        (l.east_m + self.half, l.north_m + self.half)
    }
}

/// A small dataset for the tests: a 420 m world with 3 + 2 locations.
#[cfg(test)]
pub(super) fn small_spec(seed: u64) -> DatasetSpec {
    DatasetSpec {
        area_m: 420.0,
        train: 3,
        test: 2,
        split_gap_m: 40.0,
        ..DatasetSpec::preset(Preset::Tiny, seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::plan_locations;

    #[test]
    fn georef_round_trips() {
        let spec = DatasetSpec::preset(Preset::Default, 1);
        let g = spec.georef();
        let p = g.to_geo(123.4, 1500.0);
        let (x, y) = g.to_world(p);
        assert!((x - 123.4).abs() < 0.02 && (y - 1500.0).abs() < 0.02);
        assert_eq!(g.to_geo(800.0, 800.0), spec.origin);
    }

    #[test]
    fn unknown_style_and_bad_oblique_ranges_are_rejected() {
        let s = DatasetSpec {
            style: Style::COUNT,
            ..DatasetSpec::preset(Preset::Tiny, 1)
        };
        assert!(matches!(s.validate(), Err(SimError::UnknownStyle(4))));
        for bad in [(10.0, 5.0), (-1.0, 5.0), (0.0, 61.0), (f64::NAN, 5.0)] {
            let s = DatasetSpec {
                oblique_deg: Some(bad),
                ..DatasetSpec::preset(Preset::Tiny, 1)
            };
            assert!(
                matches!(s.validate(), Err(SimError::InvalidSpec(_))),
                "{bad:?}"
            );
        }
        for good in [(0.0, 0.0), (0.0, 60.0), (20.0, 20.0)] {
            let s = DatasetSpec {
                oblique_deg: Some(good),
                any_heading: true,
                style: 3,
                ..DatasetSpec::preset(Preset::Tiny, 1)
            };
            s.validate().unwrap();
        }
    }

    #[test]
    fn bad_specs_are_rejected() {
        let mut s = DatasetSpec::preset(Preset::Tiny, 1);
        s.test = 0;
        assert!(s.validate().is_err());
        let mut s = DatasetSpec::preset(Preset::Tiny, 1);
        s.train = 100_000;
        assert!(matches!(plan_locations(&s), Err(SimError::InvalidSpec(_))));
    }
}
