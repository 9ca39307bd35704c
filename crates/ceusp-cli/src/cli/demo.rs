//! `ceusp demo`: the whole path on a fresh clone — a small sim area, its table built
//! with the bundled int8 model, the drone frames localized, scores and fixes printed.

use std::path::PathBuf;
use std::time::Instant;

use ceusp_cli::eval::{self, Split, TableCodec};
use ceusp_edge::descriptor::Query;
use ceusp_edge::geo::haversine_m;
use ceusp_edge::localize::Localizer;
use ceusp_edge::search::{top_k, TopK};
use ceusp_edge::table::{Gallery, TableView};
use ceusp_sim::{generate_dataset, DatasetSpec, Preset};
use clap::Args;

use super::common::{bundled, open_encoder, sha256_file, BUNDLED_INT8};
use super::progress::bar;

/// `ceusp demo [--out DIR]`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where the sim area and its table go.
    #[arg(long, default_value = "target/ceusp-demo")]
    pub out: PathBuf,
    /// Encoder (default: the bundled int8 model).
    #[arg(long, default_value = BUNDLED_INT8)]
    pub model: PathBuf,
    /// Test locations of the sim area (3 drone frames each).
    #[arg(long, default_value_t = 60)]
    pub locations: usize,
    /// Table codec.
    #[arg(long, default_value = "int8", value_parser = TableCodec::parse)]
    pub codec: TableCodec,
    /// Fixes to print.
    #[arg(long, default_value_t = 8)]
    pub show: usize,
}

/// Runs `ceusp demo`.
pub fn run(args: DemoArgs) -> Result<(), Box<dyn std::error::Error>> {
    let t0 = Instant::now();
    let model = if args.model.as_path() == std::path::Path::new(BUNDLED_INT8) {
        bundled(BUNDLED_INT8)
    } else {
        args.model.clone()
    };
    // The bundled model's world (seed 1, default preset), fewer locations: the test
    // locations lie in the held-out part of the world the model never saw.
    let data = args.out.join("sim");
    let mut spec = DatasetSpec::preset(Preset::Default, 1);
    spec.train = args.locations / 2;
    spec.test = args.locations;
    spec.validate()?;
    if !data.join("Dense_GPS_ALL.txt").is_file() {
        eprintln!(
            "1/4 sim area: {} + {} locations → {}",
            spec.train,
            spec.test,
            data.display()
        );
        let pb = bar(spec.train + spec.test, "locations");
        // The demo's own folder: a run cut short left no GPS file, so it is replaced whole.
        ceusp_cli::fsio::replace_dir(&data, Some(true), |dir| {
            generate_dataset(&spec, dir, &|done, _| pb.set_position(done as u64))
        })?;
        pb.finish_and_clear();
    } else {
        eprintln!("1/4 sim area: reusing {}", data.display());
    }
    let split = Split::denseuav(&data)?;
    let encoder = open_encoder(&model, None)?;

    eprintln!(
        "2/4 table: {} satellite tiles with {}",
        split.gallery.len(),
        model.display()
    );
    let pb = bar(split.gallery.len(), "tiles");
    let g = eval::encode_items(&encoder, &split.gallery, None, &|n| {
        pb.set_position(n as u64)
    })?;
    pb.finish_and_clear();
    let image = eval::build_table(&split.gallery, &g, args.codec, sha256_file(&model)?)?;
    let table_path = args.out.join("table.bin");
    ceusp_cli::fsio::write_atomic(&table_path, &image)?;
    let table = TableView::parse(&image)?;
    let (record, per_tile) = eval::bytes_per_tile(&image)?;

    eprintln!("3/4 localize: {} drone frames", split.queries.len());
    let pb = bar(split.queries.len(), "frames");
    let q = eval::encode_items(&encoder, &split.queries, None, &|n| {
        pb.set_position(n as u64)
    })?;
    pb.finish_and_clear();
    let localizer = Localizer::default();
    let mut fixes = Vec::with_capacity(q.len());
    for d in &q {
        let (codes, scale) = eval::query_code(&table, d)?;
        let top: TopK<16> = top_k(&table, &Query::new(&codes, scale)?, None)?;
        fixes.push(localizer.fix(&top)?);
    }
    let scores = eval::score("demo", &split, &eval::rank_table(&image, &q)?);

    println!("4/4 results ({:.0} s)", t0.elapsed().as_secs_f64());
    println!(
        "table {}: {} tiles, codec {}, {} B per record ({:.1} B per tile in all), {:.1} KiB",
        table_path.display(),
        table.len(),
        args.codec.name(),
        record,
        per_tile,
        image.len() as f64 / 1024.0
    );
    println!(
        "{} queries: R@1 {:.2} %  R@5 {:.2} %  AP {:.2} %  SDM@1 {:.2} %  SDM@3 {:.2} %",
        scores.queries,
        100.0 * scores.r1(),
        100.0 * scores.recall[1].1,
        100.0 * scores.ap,
        100.0 * scores.sdm1(),
        100.0 * scores.sdm[1].1
    );
    let errors: Vec<f64> = split
        .queries
        .iter()
        .zip(&fixes)
        .map(|(it, f)| haversine_m(it.position, f.position))
        .collect();
    println!(
        "fix error: median {:.1} m, 95th percentile {:.1} m (best tile alone: median {:.1} m)",
        eval::percentile(&errors, 0.5),
        eval::percentile(&errors, 0.95),
        scores.median_error_m
    );
    let step = (split.queries.len() / args.show.max(1)).max(1);
    for (it, f) in split
        .queries
        .iter()
        .zip(&fixes)
        .step_by(step)
        .take(args.show)
    {
        println!(
            "  {:<40} fix {:.6}, {:.6}  error {:>6.1} m  (tile {}, confidence {:.3})",
            it.path.strip_prefix(&data).unwrap_or(&it.path).display(),
            f.position.lat_deg(),
            f.position.lon_deg(),
            haversine_m(it.position, f.position),
            f.best_tile,
            f.confidence
        );
    }
    Ok(())
}
