//! `ceusp sim`: the synthetic world.

use std::path::PathBuf;

use ceusp_edge::geo::GeoPoint;
use ceusp_sim::flight::{render_flight, render_tile_grid, FlightSpec, TileGrid};
use ceusp_sim::{generate_dataset, DatasetSpec, Preset};
use clap::{Args, Subcommand, ValueEnum};

use super::common::num;
use super::progress::bar;
use ceusp_cli::fsio;

/// Parameter presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// 1.6 km world, 2,000 train + 800 test locations, 512 px images.
    Default,
    /// 0.6 km world, 12 + 6 locations, 128 px images (tests, demos).
    Tiny,
}

/// World and image options shared by the dataset and flight modes.
#[derive(Clone, Debug, Args)]
pub struct WorldArgs {
    /// World seed (same seed → byte-identical output).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Parameter preset; the options below override it.
    #[arg(long, value_enum, default_value_t = PresetArg::Default)]
    pub preset: PresetArg,
    /// Side of the square world, metres.
    #[arg(long, value_parser = num::positive)]
    pub area_m: Option<f64>,
    /// Geographic centre of the world as `lat,lon` (default: Hangzhou, 30.32,120.35).
    #[arg(long, value_parser = parse_origin)]
    pub origin: Option<GeoPoint>,
    /// Drone image side, px.
    #[arg(long)]
    pub drone_px: Option<u32>,
    /// Satellite image side, px.
    #[arg(long)]
    pub sat_px: Option<u32>,
    /// Keep drone images north-up (± the small random yaw) instead of turning with the
    /// direction of travel along the serpentine flight lines.
    #[arg(long)]
    pub north_up: bool,
    /// Appearance style: 0 temperate (the original look), 1 Mediterranean dry summer,
    /// 2 northern snow-free winter, 3 arid sandy town with a low sun and dusty haze
    /// (meant to be held out of training). Geometry stays the seed's.
    #[arg(long, default_value_t = 0)]
    pub style: u8,
}

impl WorldArgs {
    fn spec(&self) -> DatasetSpec {
        let preset = match self.preset {
            PresetArg::Default => Preset::Default,
            PresetArg::Tiny => Preset::Tiny,
        };
        let mut s = DatasetSpec::preset(preset, self.seed);
        if let Some(a) = self.area_m {
            s.area_m = a;
        }
        if let Some(o) = self.origin {
            s.origin = o;
        }
        if let Some(p) = self.drone_px {
            s.drone_px = p;
        }
        if let Some(p) = self.sat_px {
            s.sat_px = p;
        }
        if self.north_up {
            s.track_heading = false;
        }
        s.style = self.style;
        s
    }
}

fn parse_origin(s: &str) -> Result<GeoPoint, String> {
    let (lat, lon) = s.split_once(',').ok_or("expected lat,lon")?;
    let lat: f64 = lat.trim().parse().map_err(|_| "bad latitude")?;
    let lon: f64 = lon.trim().parse().map_err(|_| "bad longitude")?;
    GeoPoint::from_degrees(lat, lon).map_err(|e| e.to_string())
}

/// `ceusp sim --out DIR [options]` writes a dataset; `ceusp sim flight --out DIR` a flight.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SimArgs {
    /// Output directory (DenseUAV layout). Written to a staging directory beside it and
    /// renamed into place when complete.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Replace a non-empty `--out` whole (without it, a non-empty one is refused).
    #[arg(long)]
    pub force: bool,
    /// World and image options.
    #[command(flatten)]
    pub world: WorldArgs,
    /// Training locations.
    #[arg(long)]
    pub train: Option<usize>,
    /// Test locations.
    #[arg(long)]
    pub test: Option<usize>,
    /// Oblique drone frames: off-nadir angle drawn per image in `MIN..MAX` degrees
    /// (0 ≤ MIN ≤ MAX ≤ 60), the image centre on the location; writes `pose.csv`.
    #[arg(long, value_parser = parse_oblique)]
    pub oblique: Option<(f64, f64)>,
    /// Drone yaw uniform in 0–360° instead of the track / north-up heading.
    #[arg(long)]
    pub any_heading: bool,
    /// Drone frames of the orthophoto draped on flat ground (no relief displacement, no
    /// façades; satellite tiles unchanged): an ablation of what relief costs rectified
    /// oblique frames.
    #[arg(long)]
    pub flat_ground: bool,
    /// Also write `dsm.tif`: the world's surface model (first surface from above: ground,
    /// roofs, crowns; metres above the ground plane, float GeoTIFF in EPSG:4326) at this
    /// many metres per pixel, for `ceusp eval --dsm` / `ceusp locate --dsm`.
    #[arg(long, value_parser = num::positive)]
    pub dsm: Option<f64>,
    /// Another mode.
    #[command(subcommand)]
    pub mode: Option<SimMode>,
}

/// Modes of `ceusp sim` other than the dataset.
#[derive(Debug, Subcommand)]
pub enum SimMode {
    /// Fly a continuous trajectory: frames + trajectory.csv with the true positions.
    Flight(FlightArgs),
}

/// `ceusp sim flight`.
#[derive(Debug, Args)]
pub struct FlightArgs {
    /// Output directory (frames/ and trajectory.csv), written as `ceusp sim --out` is.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace a non-empty `--out` whole.
    #[arg(long)]
    pub force: bool,
    /// World and image options (use the dataset's to fly over the same world).
    #[command(flatten)]
    pub world: WorldArgs,
    /// Waypoints in world metres from the south-west corner, `x,y,alt;x,y,alt;…`
    /// (default: a loop over the test area at 80–100 m).
    #[arg(long)]
    pub waypoints: Option<String>,
    /// Ground speed, m/s.
    #[arg(long, default_value_t = 10.0, value_parser = num::positive)]
    pub speed: f64,
    /// Frames per second.
    #[arg(long, default_value_t = 1.0, value_parser = num::positive)]
    pub fps: f64,
    /// A forward-looking gimbal camera at this pitch (−90 nadir … −30; e.g. −45), its
    /// attitude logged per frame in `trajectory.csv` for `ceusp fly` to rectify from.
    #[arg(long, allow_hyphen_values = true)]
    pub gimbal_pitch: Option<f64>,
    /// Satellite tile grid step for the flight's table (`tiles/` + `tiles.csv`), metres.
    #[arg(long, default_value_t = TileGrid::default().spacing_m, value_parser = num::positive)]
    pub tile_spacing: f64,
    /// Tiles are rendered within this distance of the path, metres.
    #[arg(long, default_value_t = TileGrid::default().corridor_m, value_parser = num::non_negative)]
    pub corridor: f64,
    /// Leave the ground under frames START..END out of the tile grid (a stretch missing
    /// from the table).
    #[arg(long, value_parser = parse_gap)]
    pub tile_gap: Option<(usize, usize)>,
    /// Skip the tile grid (frames and trajectory only).
    #[arg(long)]
    pub no_tiles: bool,
    /// Also write `dsm.tif`, the world's surface model at this many metres per pixel
    /// (as `ceusp sim --dsm`), for `ceusp fly --dsm`.
    #[arg(long, value_parser = num::positive)]
    pub dsm: Option<f64>,
}

fn parse_oblique(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once("..").unwrap_or((s, s));
    let num = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("bad angle `{v}` (want MIN..MAX degrees, e.g. 0..50)"))
    };
    let (lo, hi) = (num(a)?, num(b)?);
    if !(0.0 <= lo && lo <= hi && hi <= 60.0) {
        return Err(format!("want 0 ≤ MIN ≤ MAX ≤ 60, got {lo}..{hi}"));
    }
    Ok((lo, hi))
}

fn parse_gap(s: &str) -> Result<(usize, usize), String> {
    ceusp_cli::eval::flight::parse_range(s).map(|r| (r.start, r.end))
}

/// Runs `ceusp sim`.
pub fn run(args: SimArgs) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(SimMode::Flight(f)) = args.mode {
        return run_flight(f);
    }
    let out = args.out.ok_or("--out is required")?;
    let mut spec = args.world.spec();
    if let Some(n) = args.train {
        spec.train = n;
    }
    if let Some(n) = args.test {
        spec.test = n;
    }
    spec.oblique_deg = args.oblique;
    spec.any_heading = args.any_heading;
    if args.flat_ground {
        spec.relief = ceusp_sim::render::Relief::Flat;
    }
    spec.validate()?;
    eprintln!(
        "world {:.0} m × {:.0} m at {:.2} m/px, seed {}, style {} ({}), {} train + {} test \
         locations{} → {}",
        spec.area_m,
        spec.area_m,
        spec.ortho.gsd_m,
        spec.seed,
        spec.style,
        spec.appearance().name,
        spec.train,
        spec.test,
        match spec.oblique_deg {
            Some((lo, hi)) => format!(", oblique {lo}–{hi}° (pose.csv)"),
            None => String::new(),
        } + if args.flat_ground {
            ", flat ground"
        } else {
            ""
        },
        out.display()
    );
    let pb = bar(spec.train + spec.test, "locations");
    let report = fsio::replace_dir(&out, Some(args.force), |dir| {
        let report = generate_dataset(&spec, dir, &|done, _| pb.set_position(done as u64))?;
        if let Some(spacing) = args.dsm {
            ceusp_cli::imagery::write_sim_dsm(&spec, spacing, &dir.join("dsm.tif"))?;
        }
        Ok::<_, Box<dyn std::error::Error>>(report)
    })?;
    pb.finish();
    println!(
        "wrote {} images for {} train + {} test locations (spacing {:.1} m) in {:.1} s \
         (scene {:.2} s, {} orthophoto tiles {:.1} s, views {:.1} s)",
        report.images,
        report.train,
        report.test,
        report.spacing_m,
        report.total_s,
        report.world_s,
        report.tiles,
        report.tiles_s,
        report.views_s
    );
    Ok(())
}

fn run_flight(args: FlightArgs) -> Result<(), Box<dyn std::error::Error>> {
    let spec = args.world.spec();
    spec.validate()?;
    let mut flight = FlightSpec::default_for(&spec);
    if let Some(w) = &args.waypoints {
        flight.waypoints = FlightSpec::parse_waypoints(w)?;
    }
    flight.speed_mps = args.speed;
    flight.fps = args.fps;
    flight.gimbal_pitch_deg = args.gimbal_pitch;
    let n = ceusp_sim::flight::plan_flight(&spec, &flight)?.len();
    let grid = TileGrid {
        spacing_m: args.tile_spacing,
        corridor_m: args.corridor,
        gap_frames: args.tile_gap,
    };
    let pb = bar(n, "frames");
    // Frames, trajectory and tiles in one staging directory: all or nothing.
    let (report, tiles) = fsio::replace_dir(&args.out, Some(args.force), |dir| {
        let report = render_flight(&spec, &flight, dir, &|done, _| pb.set_position(done as u64))?;
        pb.finish();
        if let Some(spacing) = args.dsm {
            ceusp_cli::imagery::write_sim_dsm(&spec, spacing, &dir.join("dsm.tif"))?;
        }
        let tiles = if args.no_tiles {
            None
        } else {
            let t0 = std::time::Instant::now();
            let n = ceusp_sim::flight::plan_tile_grid(&spec, &flight, grid)?.len();
            let tb = bar(n, "tile points");
            let tiles = render_tile_grid(&spec, &flight, grid, dir, &|done, _| {
                tb.set_position(done as u64)
            })?;
            tb.finish();
            Some((tiles, n, t0.elapsed().as_secs_f64()))
        };
        Ok::<_, Box<dyn std::error::Error>>((report, tiles))
    })?;
    println!(
        "wrote {} frames and trajectory.csv to {} in {:.1} s",
        report.frames,
        args.out.display(),
        report.total_s
    );
    if let Some((tiles, n, seconds)) = tiles {
        println!(
            "wrote {tiles} satellite tiles ({n} points every {:.0} m within {:.0} m of the path) \
             and tiles.csv in {seconds:.1} s; build the flight's table with \
             `ceusp build-table --tiles {dir} --coords {dir}/tiles.csv --out table.bin`",
            grid.spacing_m,
            grid.corridor_m,
            dir = args.out.display()
        );
    }
    Ok(())
}
