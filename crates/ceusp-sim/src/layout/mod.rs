//! Location sampling and the writer of the DenseUAV layout.
//!
//! Locations lie on north–south flight lines flown in a serpentine, a few tens of metres
//! apart, so neighbouring footprints overlap heavily as in DenseUAV. Training lines fill
//! the west of the survey area and test lines the east, with a gap between them, so the
//! two areas never share a location. The satellite gallery holds every location (train
//! and test), as in DenseUAV's `test/gallery_satellite`.

use std::collections::BTreeSet;
use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use image::codecs::jpeg::JpegEncoder;
use image::codecs::tiff::TiffEncoder;
use image::{ExtendedColorType, ImageEncoder};
use rayon::prelude::*;

use super::appearance::{Style, Vintage};
use super::camera::{Camera, Gimbal, Pinhole, Pose};
use super::render::{
    self, drone_rect, satellite_rect, view_rect, FarField, OrthoSpec, TileCache, TileKey,
};
use super::rng::Rng;
use super::sensor::{self, SensorParams};
use super::world::{World, WorldConfig};
use super::SimError;
use crate::dataset::denseuav::{self, DenseView, Height, SatVintage};
use crate::dataset::gps::{write_entries, GpsEntry};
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

/// Which split a location belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// `train/…`.
    Train,
    /// `test/…`.
    Test,
}

/// One sampled location.
#[derive(Clone, Debug, PartialEq)]
pub struct Location {
    /// Running index (also the id's number).
    pub index: usize,
    /// Zero-padded id (`000000`).
    pub id: String,
    /// Split.
    pub split: Split,
    /// Flight line it belongs to.
    pub line: usize,
    /// Metres east.
    pub x: f64,
    /// Metres north.
    pub y: f64,
    /// Direction of travel on its line, degrees clockwise from north (0 or 180).
    pub heading_deg: f64,
}

/// Places the locations on flight lines (deterministic, no randomness).
pub fn plan_locations(spec: &DatasetSpec) -> Result<Vec<Location>, SimError> {
    spec.validate()?;
    let (x0, y0) = (spec.margin_m, spec.margin_m);
    let side = spec.area_m - 2.0 * spec.margin_m;
    let mut spacing = side;
    let (per_line, train_lines) = loop {
        let per_line = (side / spacing).floor() as usize + 1;
        let tl = spec.train.div_ceil(per_line);
        let el = spec.test.div_ceil(per_line);
        let width = if tl > 0 {
            (tl + el).saturating_sub(2) as f64 * spacing + spec.split_gap_m
        } else {
            el.saturating_sub(1) as f64 * spacing
        };
        if width <= side {
            break (per_line, tl);
        }
        spacing *= 0.99;
        if spacing < 2.0 {
            return Err(SimError::InvalidSpec(format!(
                "{} + {} locations do not fit a {:.0} m survey area",
                spec.train, spec.test, side
            )));
        }
    };
    let mut out = Vec::with_capacity(spec.train + spec.test);
    let mut push = |split: Split, count: usize, first_line: usize, x_start: f64| {
        for k in 0..count {
            let (line_in, i) = (k / per_line, k % per_line);
            let line = first_line + line_in;
            let along = if line.is_multiple_of(2) {
                i
            } else {
                per_line - 1 - i
            };
            let index = out.len();
            out.push(Location {
                index,
                id: format!("{index:06}"),
                split,
                line,
                x: x_start + line_in as f64 * spacing,
                y: y0 + along as f64 * spacing,
                heading_deg: if line.is_multiple_of(2) { 0.0 } else { 180.0 },
            });
        }
    };
    push(Split::Train, spec.train, 0, x0);
    let test_x = x0
        + if train_lines > 0 {
            (train_lines - 1) as f64 * spacing + spec.split_gap_m
        } else {
            0.0
        };
    push(Split::Test, spec.test, train_lines, test_x);
    Ok(out)
}

/// The three drone poses of a location (per-height random altitude error, yaw and tilt).
pub fn drone_poses(spec: &DatasetSpec, loc: &Location) -> [Pose; 3] {
    Height::ALL.map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0xd20e, loc.index as u64, h.metres() as u64]);
        let clip = |v: f64, m: f64| v.clamp(-m, m);
        Pose {
            x: loc.x,
            y: loc.y,
            alt: h.metres() + clip(r.normal() * 0.5, 1.5),
            yaw_deg: heading_base(spec, loc, h)
                + clip(r.normal() * spec.max_yaw_deg / 2.0, spec.max_yaw_deg),
            pitch_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
            roll_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
        }
    })
}

/// The heading the random yaw is added to: the track or north, or with `any_heading` a
/// uniform draw in 0–360° (its own stream, per image).
fn heading_base(spec: &DatasetSpec, loc: &Location, h: Height) -> f64 {
    if spec.any_heading {
        Rng::keyed(spec.seed, &[0xa11d, loc.index as u64, h.metres() as u64]).range(0.0, 360.0)
    } else if spec.track_heading {
        loc.heading_deg
    } else {
        0.0
    }
}

/// The gimbal attitudes of a location's three oblique frames (`None` for nadir
/// datasets): off-nadir angle α uniform in the range, pitch θ = α − 90, yaw ψ uniform in
/// 0–360° with `any_heading`, else the heading rule plus the usual random yaw, roll φ
/// N(0, 1°) clipped to ±3°.
pub fn drone_gimbals(spec: &DatasetSpec, loc: &Location) -> Option<[Gimbal; 3]> {
    let (lo, hi) = spec.oblique_deg?;
    Some(Height::ALL.map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0x0b1e, loc.index as u64, h.metres() as u64]);
        let alpha = r.range(lo, hi);
        let yaw = if spec.any_heading {
            r.range(0.0, 360.0)
        } else {
            let j =
                (r.normal() * spec.max_yaw_deg / 2.0).clamp(-spec.max_yaw_deg, spec.max_yaw_deg);
            (heading_base(spec, loc, h) + j).rem_euclid(360.0)
        };
        let roll = r.normal().clamp(-3.0, 3.0);
        Gimbal {
            yaw_deg: yaw,
            pitch_deg: alpha - 90.0,
            roll_deg: roll,
        }
    }))
}

/// The three drone cameras of a location. Nadir datasets: [`drone_poses`] through
/// [`Camera::new`]. Oblique datasets: [`drone_gimbals`] through [`Camera::from_gimbal`],
/// the altitude of [`drone_poses`], and the camera `alt·tan α` from the location,
/// opposite to the yaw heading, so that the image centre's ray meets the ground at the
/// location (whose GPS line and satellite crops stay the image centre's ground truth).
pub fn drone_cameras(spec: &DatasetSpec, loc: &Location) -> [Camera; 3] {
    let poses = drone_poses(spec, loc);
    match drone_gimbals(spec, loc) {
        None => poses.map(|p| Camera::new(spec.pinhole(), p)),
        Some(g) => [0usize, 1, 2].map(|h| {
            let (g, alt) = (g[h], poses[h].alt);
            let d = alt * g.off_nadir_deg().to_radians().tan();
            let psi = g.yaw_deg.to_radians();
            Camera::from_gimbal(
                spec.pinhole(),
                loc.x - psi.sin() * d,
                loc.y - psi.cos() * d,
                alt,
                g.yaw_deg,
                g.pitch_deg,
                g.roll_deg,
            )
        }),
    }
}

/// The rendered images of one location (RGB8, row-major).
#[derive(Clone, Debug)]
pub struct LocationImages {
    /// Satellite crops `[height][vintage]` (current, old).
    pub satellite: [[Vec<u8>; 2]; 3],
    /// Drone images per height, with their cameras and sensor settings.
    pub drone: [(Vec<u8>, Camera, SensorParams); 3],
}

/// The tile keys a location's views read.
pub fn tile_keys(
    spec: &DatasetSpec,
    cache: &TileCache<'_>,
    loc: &Location,
    keys: &mut BTreeSet<TileKey>,
) {
    let crop = spec.sat_crop_px.iter().copied().max().unwrap_or(0);
    let r = satellite_rect(&spec.ortho, loc.x, loc.y, crop);
    keys.extend(cache.keys_for(Vintage::Current, r));
    keys.extend(cache.keys_for(Vintage::Old, r));
    for cam in drone_cameras(spec, loc) {
        let rect = match cam.gimbal {
            None => drone_rect(&cam),
            Some(_) => view_rect(&cam, &FarField::for_altitude(cam.pose.alt), spec.area_m),
        };
        keys.extend(cache.keys_for(Vintage::Drone, rect));
    }
}

/// Renders a drone frame with a pose (tiles must be resident) and develops it.
pub fn render_drone(
    cache: &TileCache<'_>,
    pinhole: Pinhole,
    pose: Pose,
    sensor: &SensorParams,
    noise_key: &[u64],
) -> Vec<u8> {
    render_camera(cache, &Camera::new(pinhole, pose), sensor, noise_key)
}

/// Renders a drone frame from a camera (tiles must be resident) and develops it. Gimbal
/// cameras get the oblique far-field rule ([`FarField::for_altitude`]).
pub fn render_camera(
    cache: &TileCache<'_>,
    cam: &Camera,
    sensor: &SensorParams,
    noise_key: &[u64],
) -> Vec<u8> {
    let scene = cache.scene(Vintage::Drone);
    let far = cam.gimbal.map(|_| FarField::for_altitude(cam.pose.alt));
    let raw = render::drone_view_with(&scene, &cache.mosaic(Vintage::Drone), cam, far.as_ref());
    let mut rng = Rng::keyed(cache.scene(Vintage::Drone).world.config.seed, noise_key);
    sensor::develop(
        raw,
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
        sensor,
        &mut rng,
    )
}

/// Renders a location's nine images (its tiles must be resident).
pub fn render_location(
    spec: &DatasetSpec,
    cache: &TileCache<'_>,
    loc: &Location,
) -> LocationImages {
    let sat = |h: usize, v: Vintage| {
        render::satellite_view(
            &cache.mosaic(v),
            loc.x,
            loc.y,
            spec.sat_crop_px[h],
            spec.sat_px,
        )
    };
    let satellite = [0, 1, 2].map(|h| [sat(h, Vintage::Current), sat(h, Vintage::Old)]);
    let cams = drone_cameras(spec, loc);
    let drone = [0usize, 1, 2].map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0x5e75, loc.index as u64, h as u64]);
        let params = SensorParams::draw(&mut r);
        let img = render_camera(
            cache,
            &cams[h],
            &params,
            &[0x4015e, loc.index as u64, h as u64],
        );
        (img, cams[h], params)
    });
    LocationImages { satellite, drone }
}

/// Encodes RGB8 as JPEG.
pub fn write_jpeg(path: &Path, rgb: &[u8], w: u32, h: u32, quality: u8) -> Result<(), SimError> {
    let f = fs::File::create(path).map_err(|e| SimError::io(path, e))?;
    JpegEncoder::new_with_quality(BufWriter::new(f), quality)
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::image(path, e))
}

/// Encodes RGB8 as an uncompressed TIFF (as DenseUAV's satellite crops).
pub fn write_tiff(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), SimError> {
    let f = fs::File::create(path).map_err(|e| SimError::io(path, e))?;
    TiffEncoder::new(BufWriter::new(f))
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::image(path, e))
}

fn mkdir(p: &Path) -> Result<(), SimError> {
    fs::create_dir_all(p).map_err(|e| SimError::io(p, e))
}

/// A hard link (the gallery repeats the training crops), or a copy where links fail.
fn link_or_copy(src: &Path, dst: &Path) -> Result<(), SimError> {
    if dst.exists() {
        fs::remove_file(dst).map_err(|e| SimError::io(dst, e))?;
    }
    if fs::hard_link(src, dst).is_err() {
        fs::copy(src, dst).map_err(|e| SimError::io(dst, e))?;
    }
    Ok(())
}

/// What a generation run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GenerationReport {
    /// Training locations written.
    pub train: usize,
    /// Test locations written.
    pub test: usize,
    /// Image files written (links included).
    pub images: usize,
    /// Orthophoto tiles rendered.
    pub tiles: usize,
    /// Location spacing along and across flight lines, metres.
    pub spacing_m: f64,
    /// Seconds spent generating the vector scene.
    pub world_s: f64,
    /// Seconds spent rendering tiles.
    pub tiles_s: f64,
    /// Seconds spent rendering and writing views.
    pub views_s: f64,
    /// Wall-clock seconds in all.
    pub total_s: f64,
}

/// Writes one location's images into the DenseUAV folders.
fn write_location(
    spec: &DatasetSpec,
    out: &Path,
    loc: &Location,
    imgs: &LocationImages,
) -> Result<usize, SimError> {
    let (drone_dir, sat_dir) = match loc.split {
        Split::Train => (denseuav::TRAIN_DRONE, denseuav::TRAIN_SATELLITE),
        Split::Test => (denseuav::QUERY_DRONE, denseuav::GALLERY_SATELLITE),
    };
    let (dd, sd) = (
        out.join(drone_dir).join(&loc.id),
        out.join(sat_dir).join(&loc.id),
    );
    mkdir(&dd)?;
    mkdir(&sd)?;
    let mut n = 0;
    for (h, height) in Height::ALL.into_iter().enumerate() {
        let (img, _, params) = &imgs.drone[h];
        write_jpeg(
            &dd.join(DenseView::Drone(height).file_name()),
            img,
            spec.drone_px,
            spec.drone_px,
            params.jpeg_quality,
        )?;
        n += 1;
        for (k, v) in [SatVintage::Current, SatVintage::Old]
            .into_iter()
            .enumerate()
        {
            let name = DenseView::Satellite(height, v).file_name();
            write_tiff(
                &sd.join(&name),
                &imgs.satellite[h][k],
                spec.sat_px,
                spec.sat_px,
            )?;
            n += 1;
            if loc.split == Split::Train {
                let gd = out.join(denseuav::GALLERY_SATELLITE).join(&loc.id);
                mkdir(&gd)?;
                link_or_copy(&sd.join(&name), &gd.join(&name))?;
                n += 1;
            }
        }
    }
    Ok(n)
}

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

/// Generates a full dataset into `out` in DenseUAV's layout.
///
/// `progress(done, total)` is called after each location (from worker threads).
pub fn generate_dataset(
    spec: &DatasetSpec,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<GenerationReport, SimError> {
    let t0 = Instant::now();
    let locations = plan_locations(spec)?;
    for d in [
        denseuav::TRAIN_DRONE,
        denseuav::TRAIN_SATELLITE,
        denseuav::QUERY_DRONE,
        denseuav::GALLERY_SATELLITE,
    ] {
        mkdir(&out.join(d))?;
    }
    let world = World::generate(spec.world_config());
    let world_s = t0.elapsed().as_secs_f64();
    let mut cache = TileCache::with_style(&world, spec.ortho, &spec.appearance());
    let total = locations.len();
    let done = AtomicUsize::new(0);
    let images = AtomicUsize::new(0);
    let (mut tiles_s, mut views_s) = (0.0, 0.0);
    let first_error: Mutex<Option<SimError>> = Mutex::new(None);
    let mut start = 0;
    while start < locations.len() {
        let line = locations[start].line;
        let end = locations[start..]
            .iter()
            .position(|l| l.line != line)
            .map_or(locations.len(), |p| start + p);
        let batch = &locations[start..end];
        // Tiles of this line and the next: the cache keeps only those.
        let next_end = locations[end..]
            .iter()
            .position(|l| l.line != line + 1)
            .map_or(locations.len(), |p| end + p);
        let mut keys = BTreeSet::new();
        for loc in &locations[start..next_end.min(locations.len())] {
            tile_keys(spec, &cache, loc, &mut keys);
        }
        let t = Instant::now();
        cache.retain_exactly(&keys);
        tiles_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        batch.par_iter().for_each(|loc| {
            let imgs = render_location(spec, &cache, loc);
            match write_location(spec, out, loc, &imgs) {
                Ok(n) => {
                    images.fetch_add(n, Ordering::Relaxed);
                }
                Err(e) => {
                    let mut g = first_error.lock().unwrap_or_else(|p| p.into_inner());
                    g.get_or_insert(e);
                }
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
        });
        views_s += t.elapsed().as_secs_f64();
        if let Some(e) = first_error.lock().unwrap_or_else(|p| p.into_inner()).take() {
            return Err(e);
        }
        start = end;
    }
    let mut all = Vec::new();
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for loc in &locations {
        let e = gps_entries(spec, loc);
        match loc.split {
            Split::Train => train.extend(e.iter().cloned()),
            Split::Test => test.extend(e.iter().cloned()),
        }
        all.extend(e);
    }
    for (name, entries) in [
        (denseuav::GPS_ALL, &all),
        (denseuav::GPS_TRAIN, &train),
        (denseuav::GPS_TEST, &test),
    ] {
        write_entries(&out.join(name), entries)?;
    }
    if spec.oblique_deg.is_some() {
        let mut csv = String::from(POSE_HEADER);
        csv.push('\n');
        for loc in &locations {
            for row in pose_rows(spec, loc) {
                csv.push_str(&row);
                csv.push('\n');
            }
        }
        let path = out.join(POSE_FILE);
        fs::write(&path, csv).map_err(|e| SimError::io(&path, e))?;
    }
    let spacing_m = if locations.len() > 1 {
        (locations[1].y - locations[0].y).abs()
    } else {
        0.0
    };
    Ok(GenerationReport {
        train: spec.train,
        test: spec.test,
        images: images.into_inner(),
        tiles: cache.rendered(),
        spacing_m,
        world_s,
        tiles_s,
        views_s,
        total_s: t0.elapsed().as_secs_f64(),
    })
}

/// The path of a location's image in the layout.
pub fn image_path(out: &Path, loc: &Location, view: DenseView) -> PathBuf {
    let dir = match (loc.split, view) {
        (Split::Train, DenseView::Drone(_)) => denseuav::TRAIN_DRONE,
        (Split::Train, DenseView::Satellite(..)) => denseuav::TRAIN_SATELLITE,
        (Split::Test, DenseView::Drone(_)) => denseuav::QUERY_DRONE,
        (Split::Test, DenseView::Satellite(..)) => denseuav::GALLERY_SATELLITE,
    };
    out.join(dir).join(&loc.id).join(view.file_name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_plan_fits_and_separates_splits() {
        let spec = DatasetSpec::preset(Preset::Default, 1);
        let locs = plan_locations(&spec).unwrap();
        assert_eq!(locs.len(), 2800);
        let max_train_x = locs
            .iter()
            .filter(|l| l.split == Split::Train)
            .map(|l| l.x)
            .fold(f64::MIN, f64::max);
        let min_test_x = locs
            .iter()
            .filter(|l| l.split == Split::Test)
            .map(|l| l.x)
            .fold(f64::MAX, f64::min);
        assert!(
            min_test_x - max_train_x >= spec.split_gap_m,
            "{max_train_x} {min_test_x}"
        );
        for l in &locs {
            assert!(
                l.x >= spec.margin_m - 1e-9 && l.x <= spec.area_m - spec.margin_m + 1e-9,
                "{l:?}"
            );
            assert!(
                l.y >= spec.margin_m - 1e-9 && l.y <= spec.area_m - spec.margin_m + 1e-9,
                "{l:?}"
            );
        }
        // Dense sampling: neighbours much closer than a footprint (128 m at 80 m).
        let d = (locs[1].y - locs[0].y).abs();
        assert!(d > 5.0 && d < 40.0, "{d}");
    }

    #[test]
    fn georef_round_trips() {
        let spec = DatasetSpec::preset(Preset::Default, 1);
        let g = spec.georef();
        let p = g.to_geo(123.4, 1500.0);
        let (x, y) = g.to_world(p);
        assert!((x - 123.4).abs() < 0.02 && (y - 1500.0).abs() < 0.02);
        assert_eq!(g.to_geo(800.0, 800.0), spec.origin);
    }

    /// FNV-1a over the dataset's files (sorted by path: name, length, bytes).
    fn tree_hash(root: &Path) -> (u64, usize) {
        fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
            for e in fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(root, &p, out);
                } else {
                    let rel = p
                        .strip_prefix(root)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/");
                    out.push((rel, fs::read(&p).unwrap()));
                }
            }
        }
        let mut files = Vec::new();
        walk(root, root, &mut files);
        files.sort();
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |b: &[u8]| {
            for &x in b {
                h = (h ^ x as u64).wrapping_mul(0x100_0000_01b3);
            }
        };
        for (name, bytes) in &files {
            eat(name.as_bytes());
            eat(&(bytes.len() as u64).to_le_bytes());
            eat(bytes);
        }
        (h, files.len())
    }

    fn small_spec(seed: u64) -> DatasetSpec {
        DatasetSpec {
            area_m: 420.0,
            train: 3,
            test: 2,
            split_gap_m: 40.0,
            ..DatasetSpec::preset(Preset::Tiny, seed)
        }
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ceusp-layout-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    /// Style 0, nadir: the files are byte-identical to those of the generator before
    /// styles and oblique frames existed (hash recorded from that version).
    #[test]
    fn style0_nadir_output_is_unchanged() {
        let dir = tmp("ref");
        generate_dataset(&small_spec(7), &dir, &|_, _| {}).unwrap();
        let (h, n) = tree_hash(&dir);
        assert!(!dir.join(POSE_FILE).exists());
        let _ = fs::remove_dir_all(&dir);
        eprintln!("reference: {h:#018x} over {n} files");
        assert_eq!((h, n), (REF_HASH, REF_FILES));
    }

    /// The same for a short flight (its frames and trajectory.csv).
    #[test]
    fn style0_flight_output_is_unchanged() {
        use crate::flight::{render_flight, FlightSpec, Waypoint};
        let spec = small_spec(7);
        let flight = FlightSpec {
            waypoints: vec![
                Waypoint {
                    x: 200.0,
                    y: 180.0,
                    alt: 80.0,
                },
                Waypoint {
                    x: 230.0,
                    y: 200.0,
                    alt: 90.0,
                },
            ],
            ..FlightSpec::default_for(&spec)
        };
        let dir = tmp("flight");
        render_flight(&spec, &flight, &dir, &|_, _| {}).unwrap();
        let (h, n) = tree_hash(&dir);
        let _ = fs::remove_dir_all(&dir);
        eprintln!("flight reference: {h:#018x} over {n} files");
        assert_eq!((h, n), (REF_FLIGHT_HASH, REF_FLIGHT_FILES));
    }

    /// Mean RGB of one location's nine images (two satellite vintages and the drone).
    fn mean_colour(spec: &DatasetSpec, world: &World, loc: &Location) -> [f64; 3] {
        let mut cache = TileCache::with_style(world, spec.ortho, &spec.appearance());
        let mut keys = BTreeSet::new();
        tile_keys(spec, &cache, loc, &mut keys);
        cache.retain_exactly(&keys);
        let imgs = render_location(spec, &cache, loc);
        let mut acc = [0.0f64; 3];
        let mut n = 0usize;
        let all = imgs
            .satellite
            .iter()
            .flatten()
            .chain(imgs.drone.iter().map(|d| &d.0));
        for img in all {
            for p in img.chunks_exact(3) {
                for k in 0..3 {
                    acc[k] += p[k] as f64;
                }
                n += 1;
            }
        }
        acc.map(|v| v / n as f64)
    }

    #[test]
    fn styles_change_the_look_not_the_layout() {
        let base = small_spec(5);
        let world = World::generate(base.world_config());
        let locs = plan_locations(&base).unwrap();
        let loc = &locs[3];
        let means: Vec<[f64; 3]> = (0..Style::COUNT)
            .map(|style| {
                mean_colour(
                    &DatasetSpec {
                        style,
                        ..base.clone()
                    },
                    &world,
                    loc,
                )
            })
            .collect();
        for (i, a) in means.iter().enumerate() {
            for b in &means[i + 1..] {
                let d: f64 = (0..3).map(|k| (a[k] - b[k]).abs()).sum();
                assert!(d > 12.0, "styles too alike: {means:?}");
            }
        }
        // The held-out arid style is sandy and warm: red above blue by a margin.
        let arid = means[3];
        assert!(arid[0] - arid[2] > 20.0, "{arid:?}");
        // Same locations and GPS whatever the style.
        let s3 = DatasetSpec {
            style: 3,
            ..base.clone()
        };
        assert_eq!(plan_locations(&s3).unwrap(), locs);
        assert_eq!(gps_entries(&s3, loc), gps_entries(&base, loc));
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
    fn oblique_cameras_look_at_their_location() {
        let spec = DatasetSpec {
            oblique_deg: Some((5.0, 50.0)),
            any_heading: true,
            ..DatasetSpec::preset(Preset::Default, 3)
        };
        let locs = plan_locations(&spec).unwrap();
        let mut yaws = Vec::new();
        for loc in locs.iter().step_by(37) {
            let poses = drone_poses(&spec, loc);
            for (cam, pose) in drone_cameras(&spec, loc).iter().zip(poses) {
                let g = cam.gimbal.expect("oblique cameras have a gimbal");
                let (gx, gy) = cam.principal_ground_point().unwrap();
                assert!((gx - loc.x).abs() < 1e-6 && (gy - loc.y).abs() < 1e-6);
                assert!((-85.0..=-40.0).contains(&g.pitch_deg), "{g:?}");
                assert!(g.roll_deg.abs() <= 3.0 && (0.0..360.0).contains(&g.yaw_deg));
                assert_eq!(cam.pose.alt, pose.alt);
                let off = ((cam.pose.x - loc.x).powi(2) + (cam.pose.y - loc.y).powi(2)).sqrt();
                let want = pose.alt * g.off_nadir_deg().to_radians().tan();
                assert!((off - want).abs() < 1e-9);
                yaws.push(g.yaw_deg);
            }
        }
        // Any heading: yaws spread over the circle.
        assert!(yaws.iter().any(|&y| y < 90.0) && yaws.iter().any(|&y| y > 270.0));
        // Without any_heading the yaw follows the track (± the random yaw).
        let track = DatasetSpec {
            any_heading: false,
            ..spec.clone()
        };
        for loc in locs.iter().step_by(101) {
            for cam in drone_cameras(&track, loc) {
                let g = cam.gimbal.unwrap();
                let d = (g.yaw_deg - loc.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
                assert!(d.abs() <= spec.max_yaw_deg + 1e-9, "{g:?} {loc:?}");
            }
        }
        // Nadir datasets have no gimbal and no pose rows.
        let nadir = DatasetSpec::preset(Preset::Default, 3);
        assert!(drone_cameras(&nadir, &locs[0])
            .iter()
            .all(|c| c.gimbal.is_none()));
        assert!(pose_rows(&nadir, &locs[0]).is_empty());
    }

    #[test]
    fn oblique_view_rect_covers_every_hit() {
        let spec = DatasetSpec {
            oblique_deg: Some((55.0, 60.0)),
            any_heading: true,
            ..DatasetSpec::preset(Preset::Tiny, 2)
        };
        let world = World::generate(spec.world_config());
        let cache = TileCache::new(&world, spec.ortho);
        let scene = cache.scene(Vintage::Drone);
        for loc in plan_locations(&spec).unwrap().iter().step_by(4) {
            for cam in drone_cameras(&spec, loc) {
                let far = FarField::for_altitude(cam.pose.alt);
                let r = view_rect(&cam, &far, spec.area_m);
                let mut sky = 0;
                for j in (0..spec.drone_px).step_by(7) {
                    for i in (0..spec.drone_px).step_by(7) {
                        let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
                        let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
                        match scene.cast_within(cam.centre(), d, far.max_dist_m / hn) {
                            Some(render::Hit::Top(p)) | Some(render::Hit::Facade { p, .. }) => {
                                let inside_world = (0.0..=spec.area_m).contains(&p[0])
                                    && (0.0..=spec.area_m).contains(&p[1]);
                                let inside_rect =
                                    p[0] >= r.0 && p[0] <= r.2 && p[1] >= r.1 && p[1] <= r.3;
                                assert!(!inside_world || inside_rect, "{p:?} {r:?}");
                            }
                            None => sky += 1,
                        }
                    }
                }
                // At 55–60° off nadir the top of the frame is above the horizon.
                assert!(sky > 0);
            }
        }
    }

    #[test]
    fn oblique_dataset_writes_one_pose_row_per_drone_image() {
        let spec = DatasetSpec {
            oblique_deg: Some((0.0, 50.0)),
            any_heading: true,
            style: 3,
            ..small_spec(9)
        };
        let dir = tmp("oblique");
        let report = generate_dataset(&spec, &dir, &|_, _| {}).unwrap();
        assert_eq!(report.images, 5 * 9 + 3 * 6);
        let text = fs::read_to_string(dir.join(POSE_FILE)).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(POSE_HEADER));
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), (spec.train + spec.test) * 3);
        let gps = fs::read_to_string(dir.join(denseuav::GPS_ALL)).unwrap();
        for row in &rows {
            let f: Vec<&str> = row.split(',').collect();
            assert_eq!(f.len(), 6, "{row}");
            assert!(dir.join(f[0]).is_file(), "{row}");
            assert!(gps.contains(f[0]), "{row}");
            let v: Vec<f64> = f[1..5].iter().map(|x| x.parse().unwrap()).collect();
            assert!((-90.0..=-40.0).contains(&v[0]), "{row}");
            assert!(v[1].abs() <= 3.0 && (0.0..360.0).contains(&v[2]), "{row}");
            assert!((75.0..=105.0).contains(&v[3]), "{row}");
            assert_eq!(f[5], "hfov:77.32");
        }
        assert!(rows.iter().any(|r| r.starts_with("test/query_drone/")));
        let _ = fs::remove_dir_all(&dir);
    }

    const REF_FLIGHT_HASH: u64 = 0x9afb_aca2_05ca_5e9f;
    const REF_FLIGHT_FILES: usize = 5;
    const REF_HASH: u64 = 0x511e_9548_3620_794d;
    const REF_FILES: usize = 66;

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
