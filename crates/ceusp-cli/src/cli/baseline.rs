//! `ceusp baseline`: non-learned descriptors on a DenseUAV-layout dataset.

use std::path::PathBuf;

use ceusp_sim::baseline::{evaluate, BaselineDescriptor};
use clap::Args;

/// `ceusp baseline --dataset DIR`.
#[derive(Debug, Args)]
pub struct BaselineArgs {
    /// Dataset root (DenseUAV layout: test/query_drone, test/gallery_satellite, Dense_GPS_ALL.txt).
    #[arg(long)]
    pub dataset: PathBuf,
}

/// Runs `ceusp baseline`.
pub fn run(args: BaselineArgs) -> Result<(), Box<dyn std::error::Error>> {
    let reports = evaluate(&args.dataset, &BaselineDescriptor::ALL)?;
    println!(
        "descriptor     queries gallery   R@1     R@5     R@10    AP      SDM@1   SDM@3   mean err"
    );
    for r in reports {
        println!(
            "{:<14} {:>7} {:>7}  {:>6.2}% {:>6.2}% {:>6.2}% {:>6.2}% {:>6.4}  {:>6.4}  {:>7.1} m",
            r.descriptor.name(),
            r.queries,
            r.gallery,
            100.0 * r.recall[0],
            100.0 * r.recall[1],
            100.0 * r.recall[2],
            100.0 * r.ap,
            r.sdm[0],
            r.sdm[1],
            r.mean_error_m
        );
    }
    Ok(())
}
