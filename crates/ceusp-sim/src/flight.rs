//! Continuous flights: a drone flying waypoints at constant ground speed, filming at a
//! fixed frame rate, with per-frame ground truth, for sequential-localization tests.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;

use super::appearance::Vintage;
use super::camera::{Camera, Gimbal, Pose};
use super::layout::{render_camera, write_jpeg, write_tiff, DatasetSpec};
use super::render::{drone_rect, satellite_rect, satellite_view, view_rect, FarField, TileCache};
use super::rng::Rng;
use super::sensor::SensorParams;
use super::world::World;
use super::SimError;
use ceusp_edge::geo::GeoPoint;

/// A waypoint in world metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Metres east.
    pub x: f64,
    /// Metres north.
    pub y: f64,
    /// Height above ground, metres.
    pub alt: f64,
}

/// A flight plan.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightSpec {
    /// At least two waypoints.
    pub waypoints: Vec<Waypoint>,
    /// Ground speed, m/s.
    pub speed_mps: f64,
    /// Frames per second.
    pub fps: f64,
    /// Standard deviation of the heading jitter around the track direction, degrees.
    pub yaw_jitter_deg: f64,
    /// A gimbal camera at this pitch (−90 nadir, −45 half way to the horizon; DJI's
    /// convention, as in `pose.csv`), looking along the heading, with pitch and roll
    /// jitter (σ 1°, within ±3°); the log then carries each frame's attitude. `None`: the nadir camera
    /// with the dataset's small random tilt.
    pub gimbal_pitch_deg: Option<f64>,
}

impl FlightSpec {
    /// A loop over the test area of a dataset (80 → 100 → 90 → 80 m), 10 m/s, 1 frame/s.
    pub fn default_for(spec: &DatasetSpec) -> FlightSpec {
        let m = spec.margin_m + 20.0;
        let (x0, x1) = (spec.area_m * 0.62, spec.area_m - m);
        let (y0, y1) = (m, spec.area_m - m);
        FlightSpec {
            waypoints: vec![
                Waypoint {
                    x: x0,
                    y: y0,
                    alt: 80.0,
                },
                Waypoint {
                    x: x1,
                    y: y0,
                    alt: 100.0,
                },
                Waypoint {
                    x: x1,
                    y: y1,
                    alt: 90.0,
                },
                Waypoint {
                    x: x0,
                    y: y1,
                    alt: 80.0,
                },
                Waypoint {
                    x: x0,
                    y: y0,
                    alt: 80.0,
                },
            ],
            speed_mps: 10.0,
            fps: 1.0,
            yaw_jitter_deg: 3.0,
            gimbal_pitch_deg: None,
        }
    }

    /// Parses `x,y,alt;x,y,alt;…` (world metres).
    pub fn parse_waypoints(s: &str) -> Result<Vec<Waypoint>, SimError> {
        s.split(';')
            .filter(|p| !p.trim().is_empty())
            .map(|p| {
                let v: Vec<f64> = p
                    .split(',')
                    .map(|f| f.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| {
                        SimError::InvalidSpec(format!("bad waypoint `{p}` (want x,y,alt)"))
                    })?;
                match v[..] {
                    [x, y, alt] if x.is_finite() && y.is_finite() && alt > 5.0 && alt < 1000.0 => {
                        Ok(Waypoint { x, y, alt })
                    }
                    _ => Err(SimError::InvalidSpec(format!(
                        "bad waypoint `{p}` (want x,y,alt with 5 < alt < 1000)"
                    ))),
                }
            })
            .collect()
    }

    fn validate(&self) -> Result<(), SimError> {
        if self.waypoints.len() < 2 {
            return Err(SimError::InvalidSpec(
                "a flight needs at least two waypoints".into(),
            ));
        }
        let speed_ok = self.speed_mps > 0.1 && self.speed_mps < 100.0;
        let fps_ok = self.fps > 0.01 && self.fps <= 60.0;
        if !(speed_ok && fps_ok) {
            return Err(SimError::InvalidSpec(
                "speed must be 0.1–100 m/s and fps 0.01–60".into(),
            ));
        }
        if let Some(p) = self.gimbal_pitch_deg {
            // From about −31° up the top of the default 77°, 4:3 frame reaches the
            // horizon, which rectification refuses.
            if !(-90.0..=-30.0).contains(&p) {
                return Err(SimError::InvalidSpec(format!(
                    "gimbal pitch must be between -90 (nadir) and -30 degrees, got {p}"
                )));
            }
        }
        Ok(())
    }
}

/// One frame's ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlightFrame {
    /// Frame number.
    pub index: usize,
    /// Seconds since take-off.
    pub time_s: f64,
    /// Camera pose (for a gimbal camera, as [`Camera::from_gimbal`] sets it).
    pub pose: Pose,
    /// The gimbal attitude, for flights with [`FlightSpec::gimbal_pitch_deg`].
    pub gimbal: Option<Gimbal>,
    /// Geographic position of the camera.
    pub position: GeoPoint,
}

impl FlightFrame {
    /// The frame's camera.
    pub fn camera(&self, dataset: &DatasetSpec) -> Camera {
        let pinhole = dataset.pinhole();
        match self.gimbal {
            None => Camera::new(pinhole, self.pose),
            Some(g) => Camera::from_gimbal(
                pinhole,
                self.pose.x,
                self.pose.y,
                self.pose.alt,
                g.yaw_deg,
                g.pitch_deg,
                g.roll_deg,
            ),
        }
    }

    /// The ground the frame sees, for the tile cache.
    fn view_rect(&self, dataset: &DatasetSpec) -> crate::render::Rect {
        let cam = self.camera(dataset);
        match self.gimbal {
            None => drone_rect(&cam),
            Some(_) => view_rect(&cam, &FarField::for_altitude(cam.pose.alt), dataset.area_m),
        }
    }
}

/// Samples the trajectory: constant ground speed along the legs, linear altitude per leg,
/// image-up along the track with a little jitter and tilt.
pub fn plan_flight(
    dataset: &DatasetSpec,
    flight: &FlightSpec,
) -> Result<Vec<FlightFrame>, SimError> {
    flight.validate()?;
    let geo = dataset.georef();
    let legs: Vec<(Waypoint, Waypoint, f64)> = flight
        .waypoints
        .windows(2)
        .map(|w| {
            (
                w[0],
                w[1],
                ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt(),
            )
        })
        .collect();
    let total: f64 = legs.iter().map(|l| l.2).sum();
    let step = flight.speed_mps / flight.fps;
    let n = (total / step).floor() as usize + 1;
    if n > 100_000 {
        return Err(SimError::InvalidSpec(format!("{n} frames is too many")));
    }
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let mut s = i as f64 * step;
        let mut leg = legs.len() - 1;
        for (k, l) in legs.iter().enumerate() {
            if s <= l.2 || k == legs.len() - 1 {
                leg = k;
                break;
            }
            s -= l.2;
        }
        let (a, b, len) = legs[leg];
        let t = if len > 0.0 {
            (s / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let heading = (b.x - a.x).atan2(b.y - a.y).to_degrees();
        let mut r = Rng::keyed(dataset.seed, &[0xf1, i as u64]);
        let pose = Pose {
            x: a.x + (b.x - a.x) * t,
            y: a.y + (b.y - a.y) * t,
            alt: a.alt + (b.alt - a.alt) * t,
            // Image-up along the track (a fixed camera), or north (a heading-locked
            // gimbal) when the dataset keeps images north-up.
            yaw_deg: if dataset.track_heading { heading } else { 0.0 }
                + r.normal() * flight.yaw_jitter_deg,
            pitch_deg: (r.normal() * dataset.max_tilt_deg / 2.0)
                .clamp(-dataset.max_tilt_deg, dataset.max_tilt_deg),
            roll_deg: (r.normal() * dataset.max_tilt_deg / 2.0)
                .clamp(-dataset.max_tilt_deg, dataset.max_tilt_deg),
        };
        // A gimbal keeps its own (small) pitch and roll errors; its own stream, so the
        // nadir flights' poses are unchanged.
        let gimbal = flight.gimbal_pitch_deg.map(|p| {
            let mut g = Rng::keyed(dataset.seed, &[0xf7, i as u64]);
            Gimbal {
                yaw_deg: pose.yaw_deg.rem_euclid(360.0),
                pitch_deg: (p + g.normal().clamp(-3.0, 3.0)).clamp(-90.0, -30.0),
                roll_deg: g.normal().clamp(-3.0, 3.0),
            }
        });
        let mut frame = FlightFrame {
            index: i,
            time_s: i as f64 / flight.fps,
            pose,
            gimbal,
            position: geo.to_geo(pose.x, pose.y),
        };
        // A gimbal camera's pose is the one `Camera::from_gimbal` sets (same position).
        frame.pose = frame.camera(dataset).pose;
        frames.push(frame);
    }
    Ok(frames)
}

/// The attitude columns of a gimbal flight's `trajectory.csv`, named and meant as in
/// `pose.csv` (`ceusp_sim::dataset::pose`).
pub const GIMBAL_COLUMNS: [&str; 5] = [
    "gimbal_pitch",
    "gimbal_roll",
    "gimbal_yaw",
    "agl_m",
    "camera",
];

/// What a flight run wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightReport {
    /// Frames written.
    pub frames: usize,
    /// Wall-clock seconds.
    pub total_s: f64,
}

/// Renders a flight into `out/frames/NNNNNN.JPG` and `out/trajectory.csv`
/// (`frame,time_s,lat,lon,alt_m,yaw_deg,pitch_deg,roll_deg,east_m,north_m,file`; a gimbal
/// flight adds the attitude as [`GIMBAL_COLUMNS`], the `pose.csv` convention, with
/// `agl_m` the height above the flat ground).
pub fn render_flight(
    dataset: &DatasetSpec,
    flight: &FlightSpec,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<FlightReport, SimError> {
    let t0 = Instant::now();
    let frames = plan_flight(dataset, flight)?;
    let dir = out.join("frames");
    std::fs::create_dir_all(&dir).map_err(|e| SimError::io(&dir, e))?;
    let world = World::generate(dataset.world_config());
    let mut cache = TileCache::with_style(&world, dataset.ortho, &dataset.appearance());
    let done = std::sync::atomic::AtomicUsize::new(0);
    for chunk in frames.chunks(24) {
        let mut keys = BTreeSet::new();
        for f in chunk {
            keys.extend(cache.keys_for(Vintage::Drone, f.view_rect(dataset)));
        }
        cache.retain_exactly(&keys);
        chunk.par_iter().try_for_each(|f| {
            let mut r = Rng::keyed(dataset.seed, &[0xf5, f.index as u64]);
            let mut params = SensorParams::draw(&mut r);
            params.motion_px = params.motion_px.max(1.0); // the drone is moving
            let cam = f.camera(dataset);
            let img = render_camera(
                &cache,
                &cam,
                &params,
                &[0xf6, f.index as u64],
                dataset.relief,
            );
            write_jpeg(
                &dir.join(format!("{:06}.JPG", f.index)),
                &img,
                cam.intrinsics.width,
                cam.intrinsics.height,
                params.jpeg_quality,
            )?;
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                frames.len(),
            );
            Ok::<(), SimError>(())
        })?;
    }
    let mut csv =
        String::from("frame,time_s,lat,lon,alt_m,yaw_deg,pitch_deg,roll_deg,east_m,north_m,file");
    if flight.gimbal_pitch_deg.is_some() {
        for c in GIMBAL_COLUMNS {
            csv.push(',');
            csv.push_str(c);
        }
    }
    csv.push('\n');
    let half = dataset.area_m / 2.0;
    for f in &frames {
        let _ = write!(
            csv,
            "{},{:.3},{:.7},{:.7},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},frames/{:06}.JPG",
            f.index,
            f.time_s,
            f.position.lat_deg(),
            f.position.lon_deg(),
            f.pose.alt,
            f.pose.yaw_deg,
            f.pose.pitch_deg,
            f.pose.roll_deg,
            f.pose.x - half,
            f.pose.y - half,
            f.index
        );
        if let Some(g) = f.gimbal {
            let _ = write!(
                csv,
                ",{:.6},{:.6},{:.6},{:.6},hfov:{}",
                g.pitch_deg, g.roll_deg, g.yaw_deg, f.pose.alt, dataset.hfov_deg
            );
        }
        csv.push('\n');
    }
    let path = out.join("trajectory.csv");
    std::fs::write(&path, csv).map_err(|e| SimError::io(&path, e))?;
    Ok(FlightReport {
        frames: frames.len(),
        total_s: t0.elapsed().as_secs_f64(),
    })
}

/// The satellite tiles a user would put in the flash table for a flight: a square grid
/// over the flight's corridor, each point rendered at the dataset's three satellite crops
/// (H80/H90/H100 scales, current vintage).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TileGrid {
    /// Grid step, metres.
    pub spacing_m: f64,
    /// Points within this distance of the flight path are tiled, metres.
    pub corridor_m: f64,
    /// Frames `(start, end)` (end exclusive) flown over ground missing from the table:
    /// no point within `corridor_m` of their positions is tiled (a stretch the
    /// tracker must coast through and recover from).
    pub gap_frames: Option<(usize, usize)>,
}

impl Default for TileGrid {
    /// 25 m steps (DenseUAV's tile spacing is about 20–30 m), 200 m either side.
    fn default() -> Self {
        TileGrid {
            spacing_m: 25.0,
            corridor_m: 200.0,
            gap_frames: None,
        }
    }
}

/// Distance from `(x, y)` to the segment `a`–`b`, metres.
fn segment_distance(x: f64, y: f64, a: Waypoint, b: Waypoint) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((x - a.x) * dx + (y - a.y) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((x - a.x - t * dx).powi(2) + (y - a.y - t * dy).powi(2)).sqrt()
}

/// Grid points (world metres) within the corridor of `flight`, row by row, kept where the
/// largest satellite crop fits inside the world.
pub fn plan_tile_grid(
    dataset: &DatasetSpec,
    flight: &FlightSpec,
    grid: TileGrid,
) -> Result<Vec<(f64, f64)>, SimError> {
    flight.validate()?;
    let spacing_ok = grid.spacing_m >= 1.0 && grid.spacing_m.is_finite();
    let corridor_ok = grid.corridor_m >= 0.0 && grid.corridor_m.is_finite();
    if !(spacing_ok && corridor_ok) {
        return Err(SimError::InvalidSpec(
            "tile grid spacing must be >= 1 m and the corridor >= 0 m".into(),
        ));
    }
    let crop = dataset.sat_crop_px.iter().copied().max().unwrap_or(0);
    let half = crop as f64 * dataset.ortho.gsd_m / 2.0 + 4.0 * dataset.ortho.gsd_m;
    let (lo, hi) = (half, dataset.area_m - half);
    let steps = ((hi - lo) / grid.spacing_m).floor().max(0.0) as usize + 1;
    let gap: Vec<(f64, f64)> = match grid.gap_frames {
        Some((a, b)) => plan_flight(dataset, flight)?
            .iter()
            .filter(|f| (a..b).contains(&f.index))
            .map(|f| (f.pose.x, f.pose.y))
            .collect(),
        None => Vec::new(),
    };
    let mut points = Vec::new();
    for j in 0..steps {
        let y = lo + j as f64 * grid.spacing_m;
        for i in 0..steps {
            let x = lo + i as f64 * grid.spacing_m;
            let near = flight
                .waypoints
                .windows(2)
                .any(|w| segment_distance(x, y, w[0], w[1]) <= grid.corridor_m);
            let in_gap = gap
                .iter()
                .any(|&(gx, gy)| (gx - x).hypot(gy - y) <= grid.corridor_m);
            if near && !in_gap {
                points.push((x, y));
            }
        }
    }
    if points.len() > 200_000 {
        return Err(SimError::InvalidSpec(format!(
            "{} tile grid points is too many",
            points.len()
        )));
    }
    Ok(points)
}

/// The current-vintage orthophoto at geographic points, bilinear, 0–255 per channel: for
/// imagery with a georeferencing of its own (GeoTIFF or XYZ fixtures); points off the
/// world are mid grey.
pub fn ortho_samples(dataset: &DatasetSpec, points: &[GeoPoint]) -> Vec<[f32; 3]> {
    let geo = dataset.georef();
    let world_xy: Vec<(f64, f64)> = points.iter().map(|&p| geo.to_world(p)).collect();
    let Some(rect) = world_xy
        .iter()
        .fold(None, |r: Option<(f64, f64, f64, f64)>, &(x, y)| {
            Some(r.map_or((x, y, x, y), |(a, b, c, d)| {
                (a.min(x), b.min(y), c.max(x), d.max(y))
            }))
        })
    else {
        return Vec::new();
    };
    let world = World::generate(dataset.world_config());
    let mut cache = TileCache::with_style(&world, dataset.ortho, &dataset.appearance());
    let keys: BTreeSet<_> = cache.keys_for(Vintage::Current, rect).collect();
    cache.retain_exactly(&keys);
    let mosaic = cache.mosaic(Vintage::Current);
    world_xy
        .par_iter()
        .map(|&(x, y)| mosaic.sample_world(x, y))
        .collect()
}

/// Renders the tile grid into `out/tiles/PPPPPP_H.tif` and `out/tiles.csv`
/// (`file,lat,lon,tile_id`, tile id = point × 3 + crop index): the layout
/// `ceusp build-table --tiles DIR --coords CSV` reads. Returns the number of tiles.
pub fn render_tile_grid(
    dataset: &DatasetSpec,
    flight: &FlightSpec,
    grid: TileGrid,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<usize, SimError> {
    let points = plan_tile_grid(dataset, flight, grid)?;
    let dir = out.join("tiles");
    std::fs::create_dir_all(&dir).map_err(|e| SimError::io(&dir, e))?;
    let world = World::generate(dataset.world_config());
    let mut cache = TileCache::with_style(&world, dataset.ortho, &dataset.appearance());
    let crop = dataset.sat_crop_px.iter().copied().max().unwrap_or(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    for (c, chunk) in points.chunks(32).enumerate() {
        let mut keys = BTreeSet::new();
        for &(x, y) in chunk {
            keys.extend(
                cache.keys_for(Vintage::Current, satellite_rect(&dataset.ortho, x, y, crop)),
            );
        }
        cache.retain_exactly(&keys);
        let mosaic = cache.mosaic(Vintage::Current);
        chunk.par_iter().enumerate().try_for_each(|(k, &(x, y))| {
            let p = c * 32 + k;
            for (h, &crop_px) in dataset.sat_crop_px.iter().enumerate() {
                let img = satellite_view(&mosaic, x, y, crop_px, dataset.sat_px);
                write_tiff(
                    &dir.join(format!("{p:06}_{h}.tif")),
                    &img,
                    dataset.sat_px,
                    dataset.sat_px,
                )?;
            }
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                points.len(),
            );
            Ok::<(), SimError>(())
        })?;
    }
    let geo = dataset.georef();
    let mut csv = String::from("file,lat,lon,tile_id\n");
    for (p, &(x, y)) in points.iter().enumerate() {
        let g = geo.to_geo(x, y);
        for h in 0..dataset.sat_crop_px.len() {
            let _ = writeln!(
                csv,
                "tiles/{p:06}_{h}.tif,{:.7},{:.7},{}",
                g.lat_deg(),
                g.lon_deg(),
                p * 3 + h
            );
        }
    }
    let path = out.join("tiles.csv");
    std::fs::write(&path, csv).map_err(|e| SimError::io(&path, e))?;
    Ok(points.len() * dataset.sat_crop_px.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Preset;

    #[test]
    fn frames_follow_the_legs_at_constant_speed() {
        let ds = DatasetSpec::preset(Preset::Tiny, 3);
        let f = FlightSpec {
            waypoints: FlightSpec::parse_waypoints("100,100,80; 300,100,100; 300,300,90").unwrap(),
            speed_mps: 10.0,
            fps: 2.0,
            yaw_jitter_deg: 0.0,
            gimbal_pitch_deg: None,
        };
        let frames = plan_flight(&ds, &f).unwrap();
        assert_eq!(frames.len(), 81);
        assert!(
            (frames[10].pose.x - 150.0).abs() < 1e-9 && (frames[10].pose.alt - 85.0).abs() < 1e-9
        );
        assert!((frames[10].pose.yaw_deg - 90.0).abs() < 1e-9);
        assert!((frames[60].pose.y - 200.0).abs() < 1e-9 && frames[60].pose.yaw_deg.abs() < 1e-9);
        assert!(FlightSpec::parse_waypoints("1,2").is_err());
        assert!(FlightSpec::parse_waypoints("1,2,x").is_err());
    }

    #[test]
    fn gimbal_flights_look_ahead_along_the_track_and_keep_the_nadir_poses() {
        let ds = DatasetSpec::preset(Preset::Tiny, 3);
        let nadir = FlightSpec {
            waypoints: FlightSpec::parse_waypoints("100,100,80; 300,100,80").unwrap(),
            ..FlightSpec::default_for(&ds)
        };
        let oblique = FlightSpec {
            gimbal_pitch_deg: Some(-45.0),
            ..nadir.clone()
        };
        let (a, b) = (
            plan_flight(&ds, &nadir).unwrap(),
            plan_flight(&ds, &oblique).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        for (n, o) in a.iter().zip(&b) {
            assert!(n.gimbal.is_none());
            let g = o.gimbal.expect("a gimbal flight has attitudes");
            assert!((g.pitch_deg + 45.0).abs() <= 3.0 && g.roll_deg.abs() <= 3.0);
            // Same position and heading as the nadir flight: only the camera differs.
            assert_eq!(
                (n.pose.x, n.pose.y, n.pose.alt),
                (o.pose.x, o.pose.y, o.pose.alt)
            );
            assert_eq!(n.pose.yaw_deg.rem_euclid(360.0), g.yaw_deg);
            // Flying east, the image centre meets the ground about alt·tan 45° ahead.
            let (gx, gy) = o.camera(&ds).principal_ground_point().unwrap();
            let ahead = gx - o.pose.x;
            assert!((60.0..100.0).contains(&ahead), "{ahead}");
            assert!((gy - o.pose.y).abs() < 15.0);
        }
        for bad in [-95.0, -20.0, f64::NAN] {
            let f = FlightSpec {
                gimbal_pitch_deg: Some(bad),
                ..nadir.clone()
            };
            assert!(plan_flight(&ds, &f).is_err(), "{bad}");
        }
    }

    #[test]
    fn tile_grid_covers_the_corridor_and_leaves_the_gap_out() {
        let ds = DatasetSpec::preset(Preset::Default, 1);
        let f = FlightSpec {
            waypoints: FlightSpec::parse_waypoints("300,300,80; 900,300,80").unwrap(),
            ..FlightSpec::default_for(&ds)
        };
        let (a, b) = (f.waypoints[0], f.waypoints[1]);
        let g = TileGrid {
            spacing_m: 25.0,
            corridor_m: 50.0,
            gap_frames: None,
        };
        let pts = plan_tile_grid(&ds, &f, g).unwrap();
        assert!(pts
            .iter()
            .all(|&(x, y)| segment_distance(x, y, a, b) <= 50.0));
        let frames = plan_flight(&ds, &f).unwrap();
        // Every frame has a tile centre within half a grid diagonal.
        assert!(frames.iter().all(|fr| pts
            .iter()
            .any(|&(x, y)| (x - fr.pose.x).hypot(y - fr.pose.y) <= 17.7)));
        let gapped = plan_tile_grid(
            &ds,
            &f,
            TileGrid {
                gap_frames: Some((20, 40)),
                ..g
            },
        )
        .unwrap();
        assert!(gapped.len() < pts.len());
        for fr in &frames[20..40] {
            assert!(gapped
                .iter()
                .all(|&(x, y)| (x - fr.pose.x).hypot(y - fr.pose.y) > 50.0));
        }
        for bad in [0.0, f64::NAN] {
            let g = TileGrid {
                spacing_m: bad,
                ..g
            };
            assert!(plan_tile_grid(&ds, &f, g).is_err());
        }
    }
}
