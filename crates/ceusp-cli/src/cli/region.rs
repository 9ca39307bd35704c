//! `ceusp plan` and `ceusp merge-tables`: an area split into shards within a flash
//! budget, and shard tables joined back.

use std::path::PathBuf;

use ceusp_cli::eval::TableCodec;
use ceusp_cli::fsio;
use ceusp_cli::imagery::{merge_tables, plan_region, Area, RegionSpec};
use ceusp_edge::table::{Gallery, TableView};
use clap::Args;

use super::common::{open_encoder, sha256_file};
use super::progress::bar;
use super::table::{default_tile_m, GridArgs, ImageryArgs};

/// `ceusp plan --model M (--geotiff F | --xyz DIR --zoom Z) --flash-budget B --codec C --out DIR`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Encoder ONNX file (the region's projection is fitted on its descriptors).
    #[arg(long)]
    pub model: PathBuf,
    /// The imagery.
    #[command(flatten)]
    pub imagery: ImageryArgs,
    /// The ground grid.
    #[command(flatten)]
    pub grid: GridArgs,
    /// Most bytes a shard's table may take in flash, e.g. `1MiB`, `512KiB`, `900000`.
    #[arg(long, value_parser = parse_bytes)]
    pub flash_budget: usize,
    /// Code per tile (`pcaw64` is the compact choice; its projection is fitted here once
    /// and shared by every shard).
    #[arg(long, default_value = "pcaw64", value_parser = TableCodec::parse)]
    pub codec: TableCodec,
    /// Model input side (default: read from the model).
    #[arg(long)]
    pub size: Option<u32>,
    /// Output folder: `manifest.json` (+ `projection.bin`).
    #[arg(long)]
    pub out: PathBuf,
}

/// `B`, `kB`/`KiB`, `MB`/`MiB`, `GB`/`GiB` → bytes.
fn parse_bytes(s: &str) -> Result<usize, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let mult: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" => 1e3,
        "kib" => 1024.0,
        "m" | "mb" => 1e6,
        "mib" => 1048576.0,
        "g" | "gb" => 1e9,
        "gib" => 1073741824.0,
        _ => {
            return Err(format!(
                "--flash-budget {s:?}: unknown unit (B, KiB, MiB, GiB, kB, MB, GB)"
            ))
        }
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("--flash-budget {s:?}: not a size"))?;
    let bytes = v * mult;
    if !(bytes.is_finite() && (1.0..=1e12).contains(&bytes)) {
        return Err(format!("--flash-budget {s:?}: out of range"));
    }
    Ok(bytes as usize)
}

/// Runs `ceusp plan`.
pub fn run_plan(args: PlanArgs) -> Result<(), Box<dyn std::error::Error>> {
    let mut source = args.imagery.open()?;
    let area = match &args.grid.area {
        Some(a) => Area::parse(a)?,
        None => Area::of_imagery(source.georef())?,
    };
    let spec = RegionSpec {
        area,
        spacing_m: args.grid.spacing_m,
        tile_m: args.grid.tile_m.unwrap_or_else(default_tile_m),
        codec: args.codec,
        flash_budget_bytes: args.flash_budget,
    };
    let encoder = open_encoder(&args.model, args.size)?;
    let sha = sha256_file(&args.model)?;
    let pb = std::sync::OnceLock::new();
    let m = plan_region(source.as_mut(), &encoder, sha, &spec, &args.out, &|k, n| {
        pb.get_or_init(|| bar(n, "projection sample"))
            .set_position(k as u64);
    })?;
    if let Some(pb) = pb.get() {
        pb.finish();
    }
    let tiles: usize = m.shards.iter().map(|s| s.tiles).sum();
    let largest = m
        .shards
        .iter()
        .map(|s| s.max_image_bytes)
        .max()
        .unwrap_or(0);
    println!(
        "{}: {} shards ({} × {} grid steps of {} m), {tiles} crops, codec {}, largest shard table {largest} B \
         of a {} B budget{}",
        args.out.join("manifest.json").display(),
        m.shards.len(),
        m.cell_steps,
        m.cell_steps,
        m.spacing_m,
        m.codec,
        m.flash_budget_bytes,
        m.projection
            .as_ref()
            .map(|p| format!("; projection fitted on {} crops", p.sample_tiles))
            .unwrap_or_default()
    );
    println!(
        "next: ceusp build-table --model {} --manifest {} --shard I/{} <imagery> --out shard_I.bin, for I in 0..{}",
        args.model.display(),
        args.out.join("manifest.json").display(),
        m.shards.len(),
        m.shards.len()
    );
    Ok(())
}

/// `ceusp merge-tables --out T SHARD...`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shard tables (any order).
    #[arg(required = true)]
    pub tables: Vec<PathBuf>,
    /// The merged table.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `ceusp merge-tables`.
pub fn run_merge(args: MergeArgs) -> Result<(), Box<dyn std::error::Error>> {
    fsio::refuse_output_over_inputs(&args.out, args.tables.iter().map(PathBuf::as_path))?;
    fsio::check_output(&args.out)?;
    let images = args
        .tables
        .iter()
        .map(|p| Ok((p.clone(), fsio::read_table(p)?)))
        .collect::<Result<Vec<_>, Box<dyn std::error::Error>>>()?;
    let merged = merge_tables(&images)?;
    let view = TableView::parse(&merged)?;
    fsio::write_atomic(&args.out, &merged)?;
    println!(
        "{}: {} tiles from {} tables, {} B",
        args.out.display(),
        view.len(),
        images.len(),
        merged.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_bytes;

    #[test]
    fn flash_budgets_parse_with_units() {
        assert_eq!(parse_bytes("1MiB"), Ok(1 << 20));
        assert_eq!(parse_bytes("512 KiB"), Ok(512 << 10));
        assert_eq!(parse_bytes("2MB"), Ok(2_000_000));
        assert_eq!(parse_bytes("900000"), Ok(900_000));
        for bad in ["", "1XB", "MiB", "-1", "0", "1e99"] {
            assert!(parse_bytes(bad).is_err(), "{bad}");
        }
    }
}
