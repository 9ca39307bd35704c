//! Subcommands of the `ceusp` tool.

pub mod adapt;
pub mod baseline;
pub mod bench;
pub mod common;
pub mod demo;
pub mod eval;
pub mod fly;
pub mod locate;
pub mod progress;
pub mod rectify;
pub mod region;
pub mod report;
pub mod sim;
pub mod table;

use clap::{Parser, Subcommand};

/// GPS-denied UAV geo-localization (CEUSP) on edge boards: data, tables, evaluation.
#[derive(Debug, Parser)]
#[command(name = "ceusp", version, about, propagate_version = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
// Parsed once per process: the size difference between variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole path on a small sim area with the bundled int8 model: table, fixes, scores.
    Demo(demo::DemoArgs),
    /// Encode a satellite gallery (tiles, a GeoTIFF, XYZ tiles) and write the flash table.
    BuildTable(table::BuildTableArgs),
    /// Split an area into shards within a flash budget (manifest + shared projection).
    Plan(region::PlanArgs),
    /// Join shard tables of one region into one table.
    MergeTables(region::MergeArgs),
    /// Localize drone frames against a table.
    Locate(locate::LocateArgs),
    /// A copy of a posed dataset with its frames rectified (the warp `--pose` applies).
    Rectify(rectify::RectifyArgs),
    /// Adapt the encoder to an area from its own satellite tiles (self-supervised; PyTorch).
    Adapt(adapt::AdaptArgs),
    /// Float vs int8 (model and table codes) side by side on a labelled split.
    Eval(eval::EvalArgs),
    /// Fly a flight log through the tracker: per-frame vs tracked error, abstention, plot.
    Fly(fly::FlyArgs),
    /// The quantization accuracy report: markdown + SVG plots, shift robustness.
    Report(report::ReportArgs),
    /// Generate a synthetic DenseUAV-layout dataset (or, with `flight`, a drone flight).
    Sim(sim::SimArgs),
    /// Encoder latency / throughput under tract (the peer of `python -m ceusp.bench`).
    BenchEncoder(bench::BenchArgs),
    /// Evaluate non-learned baseline descriptors on a DenseUAV-layout dataset.
    Baseline(baseline::BaselineArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::BuildTable(a) => table::run(a),
        Command::Plan(a) => region::run_plan(a),
        Command::MergeTables(a) => region::run_merge(a),
        Command::Locate(a) => locate::run(a),
        Command::Rectify(a) => rectify::run(a),
        Command::Adapt(a) => adapt::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Fly(a) => fly::run(a),
        Command::Report(a) => report::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Baseline(a) => baseline::run(a),
        Command::BenchEncoder(a) => bench::run(a),
    }
}
