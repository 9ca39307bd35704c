//! `ceusp build-table`: encode a satellite gallery and write the flash table.

use std::path::PathBuf;

use ceusp_cli::eval::{self, Split, TableCodec};
use ceusp_cli::fsio;
use ceusp_cli::imagery::{
    imagery_table, plan_table, Area, GeoTiff, Imagery, ImageryError, ImageryTableSpec, Region,
    XyzTiles,
};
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
          required_unless_present_any = ["tiles", "geotiff", "xyz", "manifest"])]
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
    /// GeoTIFF or XYZ imagery instead of tiles.
    #[command(flatten)]
    pub imagery: ImageryArgs,
    /// The ground grid over the imagery.
    #[command(flatten)]
    pub grid: GridArgs,
    /// A region planned by `ceusp plan` (its area, grid, codec and shared projection;
    /// `--area`, `--spacing-m`, `--tile-m` and `--codec` are the manifest's) …
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// … and one of its shards, `I/N` (0-based; N = the manifest's shard count).
    /// Without it, the whole region.
    #[arg(long, requires = "manifest", value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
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

/// `--geotiff F` or `--xyz DIR --zoom Z`.
#[derive(Debug, Args)]
pub struct ImageryArgs {
    /// A georeferenced orthomosaic (GeoTIFF; 8-bit grey, RGB or RGBA, strips or tiles,
    /// north-up, any EPSG CRS proj4rs projects): cut into crops on a ground grid.
    #[arg(long, conflicts_with = "xyz")]
    pub geotiff: Option<PathBuf>,
    /// A folder of slippy-map tiles `Z/X/Y.{png,jpg}` (Web Mercator, XYZ row order) …
    #[arg(long, requires = "zoom")]
    pub xyz: Option<PathBuf>,
    /// … at this zoom level.
    #[arg(long)]
    pub zoom: Option<u8>,
}

impl ImageryArgs {
    /// Whether imagery was given.
    pub fn given(&self) -> bool {
        self.geotiff.is_some() || self.xyz.is_some()
    }

    /// Opens it.
    pub fn open(&self) -> Result<Box<dyn Imagery>, Box<dyn std::error::Error>> {
        Ok(match (&self.geotiff, &self.xyz, self.zoom) {
            (Some(path), None, _) => Box::new(GeoTiff::open(path)?),
            (None, Some(dir), Some(z)) => Box::new(XyzTiles::open(dir, z)?),
            _ => return Err("give --geotiff FILE, or --xyz DIR with --zoom Z".into()),
        })
    }
}

/// `--spacing-m`, `--tile-m`, `--area`.
#[derive(Debug, Args)]
pub struct GridArgs {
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
}

/// `I/N` → `(I, N)`.
fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard {s:?}: expected I/N with 0 <= I < N, e.g. 3/12");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// The default `--tile-m`: the sim's H90 satellite crop, which the bundled model trained on.
pub fn default_tile_m() -> f64 {
    let spec = ceusp_sim::DatasetSpec::preset(ceusp_sim::Preset::Default, 0);
    spec.sat_crop_px[1] as f64 * spec.ortho.gsd_m
}

/// Runs `ceusp build-table`.
pub fn run(args: BuildTableArgs) -> Result<(), Box<dyn std::error::Error>> {
    if args.imagery.given() {
        return run_imagery(args);
    }
    if args.manifest.is_some() {
        return Err(
            "--manifest needs the region's imagery: --geotiff FILE or --xyz DIR --zoom Z".into(),
        );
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

/// `--geotiff` / `--xyz`: plan the grid (or take a region's shard), cut and encode the
/// crops (resumable), write the table; the checkpoint goes once the table is on disk.
fn run_imagery(mut args: BuildTableArgs) -> Result<(), Box<dyn std::error::Error>> {
    let mut source = args.imagery.open()?;
    let checkpoint = args.checkpoint.clone().unwrap_or_else(|| {
        let mut p = args.out.clone().into_os_string();
        p.push(".ckpt");
        PathBuf::from(p)
    });
    let inputs = [
        Some(&args.model),
        args.imagery.geotiff.as_ref(),
        args.manifest.as_ref(),
    ]
    .into_iter()
    .flatten()
    .map(PathBuf::as_path);
    fsio::refuse_output_over_inputs(&args.out, inputs)?;
    fsio::check_output(&args.out)?;
    let region = args.manifest.as_deref().map(Region::load).transpose()?;
    if let Some(r) = &region {
        args.codec = r.codec;
    }
    let spec = ImageryTableSpec {
        spacing_m: args.grid.spacing_m,
        tile_m: args.grid.tile_m.unwrap_or_else(default_tile_m),
        area: args.grid.area.as_deref().map(Area::parse).transpose()?,
        codec: args.codec,
        checkpoint: checkpoint.clone(),
        save_crops: args.save_crops.clone(),
        strict: args.strict,
    };
    let encoder = open_encoder(&args.model, args.size)?;
    let sha = sha256_file(&args.model)?;
    let pb = std::sync::OnceLock::new();
    let progress = |k: usize, n: usize| pb.get_or_init(|| bar(n, "crops")).set_position(k as u64);
    let (image, plan, outcome) = match &region {
        Some(r) => {
            let plan = r.plan(source.as_ref(), sha, args.shard)?;
            let (image, outcome) = plan_table(
                source.as_mut(),
                &encoder,
                sha,
                &plan,
                &spec,
                r.projection.as_ref(),
                &progress,
            )?;
            if let Some((i, n)) = args.shard {
                let budget = r.manifest.flash_budget_bytes;
                if image.len() > budget {
                    return Err(ImageryError::ShardOverBudget {
                        budget,
                        needed: image.len(),
                    }
                    .into());
                }
                println!("shard {i}/{n} of {}", r.path.display());
            }
            (image, plan, outcome)
        }
        None => imagery_table(source.as_mut(), &encoder, sha, &spec, &progress)?,
    };
    if let Some(pb) = pb.get() {
        pb.finish();
    }
    println!(
        "{}: {} grid points in the area ({} m apart, {:.1} m crops), {} to cut; \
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

#[cfg(test)]
mod tests {
    use super::parse_shard;

    #[test]
    fn shards_are_i_of_n() {
        assert_eq!(parse_shard("3/12"), Ok((3, 12)));
        assert_eq!(parse_shard("0/1"), Ok((0, 1)));
        for bad in ["12/12", "3", "a/b", "-1/3", "3/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }
}
