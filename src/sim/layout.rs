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

use super::appearance::Vintage;
use super::camera::{Camera, Pinhole, Pose};
use super::render::{self, drone_rect, satellite_rect, OrthoSpec, TileCache, TileKey};
use super::rng::Rng;
use super::sensor::{self, SensorParams};
use super::world::{World, WorldConfig};
use super::SimError;
use crate::dataset::denseuav::{self, DenseView, Height, SatVintage};
use crate::dataset::gps::{write_entries, GpsEntry};
use crate::geo::{GeoPoint, LocalFrame, LocalPoint};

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
            let along = if line % 2 == 0 { i } else { per_line - 1 - i };
            let index = out.len();
            out.push(Location {
                index,
                id: format!("{index:06}"),
                split,
                line,
                x: x_start + line_in as f64 * spacing,
                y: y0 + along as f64 * spacing,
                heading_deg: if line % 2 == 0 { 0.0 } else { 180.0 },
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
            yaw_deg: if spec.track_heading {
                loc.heading_deg
            } else {
                0.0
            } + clip(r.normal() * spec.max_yaw_deg / 2.0, spec.max_yaw_deg),
            pitch_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
            roll_deg: clip(r.normal() * spec.max_tilt_deg / 2.0, spec.max_tilt_deg),
        }
    })
}

/// The rendered images of one location (RGB8, row-major).
#[derive(Clone, Debug)]
pub struct LocationImages {
    /// Satellite crops `[height][vintage]` (current, old).
    pub satellite: [[Vec<u8>; 2]; 3],
    /// Drone images per height, with their poses and sensor settings.
    pub drone: [(Vec<u8>, Pose, SensorParams); 3],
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
    for pose in drone_poses(spec, loc) {
        let cam = Camera::new(spec.pinhole(), pose);
        keys.extend(cache.keys_for(Vintage::Drone, drone_rect(&cam)));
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
    let cam = Camera::new(pinhole, pose);
    let scene = cache.scene(Vintage::Drone);
    let raw = render::drone_view(&scene, &cache.mosaic(Vintage::Drone), &cam);
    let mut rng = Rng::keyed(cache.scene(Vintage::Drone).world.config.seed, noise_key);
    sensor::develop(
        raw,
        pinhole.width as usize,
        pinhole.height as usize,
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
    let poses = drone_poses(spec, loc);
    let drone = [0usize, 1, 2].map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0x5e75, loc.index as u64, h as u64]);
        let params = SensorParams::draw(&mut r);
        let img = render_drone(
            cache,
            spec.pinhole(),
            poses[h],
            &params,
            &[0x4015e, loc.index as u64, h as u64],
        );
        (img, poses[h], params)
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
    let mut cache = TileCache::new(&world, spec.ortho);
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
