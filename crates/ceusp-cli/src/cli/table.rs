//! `ceusp build-table`: encode a satellite gallery and write the flash table.

use std::path::PathBuf;

use ceusp_cli::eval::{self, Split, TableCodec};
use ceusp_cli::fsio;
use ceusp_edge::table::{Gallery, TableView};
use clap::Args;

use super::common::{hex, open_encoder, sha256_file};
use super::progress::bar;

/// `ceusp build-table --model M (--dataset DIR | --tiles DIR --coords CSV) --out T`.
#[derive(Debug, Args)]
pub struct BuildTableArgs {
    /// Encoder ONNX file (e.g. models/bundled/ceusp_edge_int8.onnx).
    #[arg(long)]
    pub model: PathBuf,
    /// DenseUAV-layout dataset: its `test/gallery_satellite` becomes the table
    /// (tile id = location × 8 + view, view 0–5 = H80, H80_old, H90, H90_old, H100, H100_old).
    #[arg(long, conflicts_with_all = ["tiles", "coords"], required_unless_present = "tiles")]
    pub dataset: Option<PathBuf>,
    /// A folder of tile images (any layout, e.g. University-1652's `test/gallery_satellite`) …
    #[arg(long, requires = "coords")]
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
}

/// Runs `ceusp build-table`.
pub fn run(args: BuildTableArgs) -> Result<(), Box<dyn std::error::Error>> {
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
    let view = TableView::parse(&image)?;
    fsio::write_atomic(&args.out, &image)?;
    let (stride, per_tile) = eval::bytes_per_tile(&image)?;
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
