//! `ceusp build-table`: encode a satellite gallery and write the flash table.

use std::path::PathBuf;

use ceusp_cli::eval::{self, Split, TableCodec};
use ceusp_cli::fsio;
use ceusp_cli::imagery::{imagery_table, Area, GeoTiff, Imagery, ImageryTableSpec, XyzTiles};
use ceusp_edge::table::{Gallery, TableView};
use clap::Args;

use super::common::{hex, open_encoder, sha256_file};
use super::progress::bar;

/// `ceusp build-table --model M (--dataset DIR | --tiles DIR --coords CSV | --geotiff F |
/// --xyz DIR --zoom Z) --out T`.
#[derive(Debug, Args)]
pub struct BuildTableArgs {
    /// Encoder ONNX file (e.g. models/bundled/ceusp_edge_int8.onnx).
    #[arg(long)]
    pub model: PathBuf,
    /// DenseUAV-layout dataset: its `test/gallery_satellite` becomes the table
    /// (tile id = location × 8 + view, view 0–5 = H80, H80_old, H90, H90_old, H100, H100_old).
    #[arg(long, conflicts_with_all = ["tiles", "coords", "geotiff", "xyz"],
          required_unless_present_any = ["tiles", "geotiff", "xyz"])]
    pub dataset: Option<PathBuf>,
    /// A folder of tile images (any layout, e.g. University-1652's `test/gallery_satellite`) …
    #[arg(long, requires = "coords", conflicts_with_all = ["geotiff", "xyz"])]
    pub tiles: Option<PathBuf>,
    /// … and a CSV of `file,lat,lon[,tile_id]` rows, file names relative to `--tiles`.
    #[arg(long, requires = "tiles")]
    pub coords: Option<PathBuf>,
    /// Output table image.
    #[arg(long)]
    pub out: PathBuf,
    /// Code per tile: `int8` (2560 B), `pcaN` (N bytes: PCA learned on this gallery, then int8)
    /// or `pcawN` (the same with square-root whitening; `pcaw64` is the compact choice).
    #[arg(long, default_value = "int8", value_parser = TableCodec::parse)]
    pub codec: TableCodec,
    /// Model input side (default: read from the model).
    #[arg(long)]
    pub size: Option<u32>,
    /// A georeferenced orthomosaic (GeoTIFF; 8-bit grey, RGB or RGBA, any EPSG CRS proj4rs
    /// projects, north-up): cut into crops on a ground grid.
    #[arg(long, conflicts_with = "xyz")]
    pub geotiff: Option<PathBuf>,
    /// A folder of slippy-map tiles `Z/X/Y.{png,jpg}` (Web Mercator, XYZ row order) …
    #[arg(long, requires = "zoom")]
    pub xyz: Option<PathBuf>,
    /// … at this zoom level.
    #[arg(long)]
    pub zoom: Option<u8>,
    /// GeoTIFF/XYZ: grid step between crop centres, metres.
    #[arg(long, default_value_t = 25.0)]
    pub spacing_m: f64,
    /// GeoTIFF/XYZ: ground side of each crop, metres (default: the bundled model's
    /// training footprint, the sim's H90 satellite crop).
    #[arg(long)]
    pub tile_m: Option<f64>,
    /// GeoTIFF/XYZ: the part to tile, `lon_min,lat_min,lon_max,lat_max` or a GeoJSON
    /// (Multi)Polygon file (default: the whole imagery; for XYZ, the tiles present).
    #[arg(long)]
    pub area: Option<String>,
    /// XYZ: a crop that needs a missing tile is an error (default: skipped and counted).
    #[arg(long)]
    pub strict: bool,
    /// GeoTIFF/XYZ: also write each crop to `DIR/tiles/ID.png` and `DIR/tiles.csv`, the
    /// layout `--tiles DIR --coords DIR/tiles.csv` reads back into the same table.
    #[arg(long)]
    pub save_crops: Option<PathBuf>,
    /// GeoTIFF/XYZ: the resume file (default: OUT.ckpt); removed once the table is written.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
}

/// The default `--tile-m`: the sim's H90 satellite crop, which the bundled model trained on.
pub fn default_tile_m() -> f64 {
    let spec = ceusp_sim::DatasetSpec::preset(ceusp_sim::Preset::Default, 0);
    spec.sat_crop_px[1] as f64 * spec.ortho.gsd_m
}

/// Runs `ceusp build-table`.
pub fn run(args: BuildTableArgs) -> Result<(), Box<dyn std::error::Error>> {
    if args.geotiff.is_some() || args.xyz.is_some() {
        return run_imagery(args);
    }
    let items = match (&args.dataset, &args.tiles, &args.coords) {
        (Some(d), _, _) => Split::denseuav(d)?.gallery,
        (None, Some(t), Some(c)) => Split::tiles(t, c)?,
        _ => return Err("give --dataset, or --tiles with --coords".into()),
    };
    // Before any work: `--out` must be none of the inputs (it is replaced atomically, so
    // overwriting one would lose it whole, not just tear it).
    let inputs = [Some(&args.model), args.coords.as_ref()]
        .into_iter()
        .flatten()
        .map(PathBuf::as_path)
        .chain(items.iter().map(|i| i.path.as_path()));
    fsio::refuse_output_over_inputs(&args.out, inputs)?;
    fsio::check_output(&args.out)?;
    let mut seen = std::collections::HashMap::new();
    for it in &items {
        if let Some(other) = seen.insert(it.tile_id, &it.path) {
            return Err(format!(
                "tile id {} is given to both {} and {}",
                it.tile_id,
                other.display(),
                it.path.display()
            )
            .into());
        }
    }
    let encoder = open_encoder(&args.model, args.size)?;
    // The codec's shape against the model's, before the gallery is encoded.
    let dim = encoder.contract().descriptor_dim;
    if let TableCodec::Pca { dims, .. } = args.codec {
        if dims > dim {
            return Err(format!(
                "--codec {}: {dims} components from a {dim}-d descriptor (at most {dim})",
                args.codec.name()
            )
            .into());
        }
        if items.len() < 2 {
            return Err(format!(
                "--codec {}: a PCA needs at least 2 tiles, the gallery has {}",
                args.codec.name(),
                items.len()
            )
            .into());
        }
    }
    let sha = sha256_file(&args.model)?;
    let pb = bar(items.len(), "tiles");
    let descriptors = eval::encode_items(&encoder, &items, None, &|n| pb.set_position(n as u64))?;
    pb.finish();
    let image = eval::build_table(&items, &descriptors, args.codec, sha)?;
    write_and_report(&args, &image, sha)
}

/// `--geotiff` / `--xyz`: plan the grid, cut and encode the crops (resumable), write the
/// table; the checkpoint goes once the table is on disk.
fn run_imagery(args: BuildTableArgs) -> Result<(), Box<dyn std::error::Error>> {
    let mut source: Box<dyn Imagery> = match (&args.geotiff, &args.xyz, args.zoom) {
        (Some(path), None, _) => Box::new(GeoTiff::open(path)?),
        (None, Some(dir), Some(z)) => Box::new(XyzTiles::open(dir, z)?),
        _ => return Err("give --geotiff FILE, or --xyz DIR with --zoom Z".into()),
    };
    let checkpoint = args.checkpoint.clone().unwrap_or_else(|| {
        let mut p = args.out.clone().into_os_string();
        p.push(".ckpt");
        PathBuf::from(p)
    });
    let inputs = [Some(&args.model), args.geotiff.as_ref()]
        .into_iter()
        .flatten()
        .map(PathBuf::as_path);
    fsio::refuse_output_over_inputs(&args.out, inputs)?;
    fsio::check_output(&args.out)?;
    let area = args.area.as_deref().map(Area::parse).transpose()?;
    let spec = ImageryTableSpec {
        spacing_m: args.spacing_m,
        tile_m: args.tile_m.unwrap_or_else(default_tile_m),
        area,
        codec: args.codec,
        checkpoint: checkpoint.clone(),
        save_crops: args.save_crops.clone(),
        strict: args.strict,
    };
    let encoder = open_encoder(&args.model, args.size)?;
    let sha = sha256_file(&args.model)?;
    let pb = std::sync::OnceLock::new();
    let (image, plan, outcome) = imagery_table(source.as_mut(), &encoder, sha, &spec, &|k, n| {
        pb.get_or_init(|| bar(n, "crops")).set_position(k as u64);
    })?;
    if let Some(pb) = pb.get() {
        pb.finish();
    }
    println!(
        "{}: {} grid points in the area ({} m apart, {:.1} m crops), {} inside the imagery; \
         {} encoded ({} from the checkpoint), skipped: {} without imagery, {} with missing tiles, {} flat",
        source.describe(),
        plan.in_area,
        plan.spacing_m,
        plan.tile_m,
        plan.tiles.len(),
        outcome.tiles.len(),
        outcome.resumed,
        outcome.skipped.no_imagery,
        outcome.skipped.missing_tiles,
        outcome.skipped.no_content
    );
    write_and_report(&args, &image, sha)?;
    std::fs::remove_file(&checkpoint).ok();
    Ok(())
}

/// Writes the table atomically and prints its size.
fn write_and_report(
    args: &BuildTableArgs,
    image: &[u8],
    sha: [u8; 32],
) -> Result<(), Box<dyn std::error::Error>> {
    let view = TableView::parse(image)?;
    fsio::write_atomic(&args.out, image)?;
    let (stride, per_tile) = eval::bytes_per_tile(image)?;
    println!(
        "{}: {} tiles, codec {}, {} B per tile record ({} B of code), {:.1} B per tile with header and params, \
         {} B in all; model sha256 {}",
        args.out.display(),
        view.len(),
        args.codec.name(),
        stride,
        view.code_len(),
        per_tile,
        image.len(),
        &hex(&sha)[..16]
    );
    Ok(())
}
