//! Subcommands of the `ceusp` tool.

pub mod baseline;
pub mod progress;
pub mod sim;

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
    /// Generate a synthetic DenseUAV-layout dataset (or, with `flight`, a drone flight).
    Sim(sim::SimArgs),
    /// Evaluate non-learned baseline descriptors on a DenseUAV-layout dataset.
    Baseline(baseline::BaselineArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Sim(a) => sim::run(a),
        Command::Baseline(a) => baseline::run(a),
    }
}
