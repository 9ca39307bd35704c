//! `ceusp bench-encoder`: encoder latency and throughput under tract, one JSON line, the
//! peer of `python -m ceusp.bench` (onnxruntime). `benches/encoder.sh` runs the series.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use rayon::prelude::*;

use ceusp_encoder::{Encoder, InputContract, Rewrites};

/// `ceusp bench-encoder --model M --image P [--threads N] [--runs R]`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Encoder ONNX file.
    #[arg(long)]
    pub model: PathBuf,
    /// An image already at the model's input size (timing excludes decoding and resizing).
    #[arg(long)]
    pub image: PathBuf,
    /// 1: latency of one image at a time. N > 1: throughput with N images in flight, one
    /// per thread (how `ceusp eval` uses the cores; tract runs each image on one thread).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Timed runs per thread, after 3 warm-ups.
    #[arg(long, default_value_t = 30)]
    pub runs: usize,
    /// Also write the image's descriptor here (JSON array), to compare architectures.
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// Also time each operator type (one image at a time, `--runs` runs): `"ops"` in the
    /// output, `[name, nodes, ms per image]`, slowest first.
    #[arg(long)]
    pub profile: bool,
    /// Also time each node (one image at a time, `--runs` runs): `"nodes"` in the output,
    /// `[ms per image, operator, name, output shape, tract's description, plan id]`, the N
    /// slowest.
    #[arg(long, value_name = "N")]
    pub profile_nodes: Option<usize>,
    /// With `--profile-nodes`: bracket each node of the timed runs with marker system
    /// calls (`ceusp_encoder::marks`) for an instruction counter outside the process
    /// (`benches/aarch64.sh` under QEMU), and list the nodes in plan order, each with its
    /// plan id last.
    #[arg(long, requires = "profile_nodes")]
    pub mark_nodes: bool,
    /// Stock tract: none of our graph rewrites (`ceusp_encoder::rewrite`), to
    /// measure what they buy.
    #[arg(long)]
    pub stock_tract: bool,
    /// Our rewrites except the native kernels (tract's own matmuls, `DepthWiseConv`,
    /// broadcasting `Mul`, `QuantizeLinearI8` and `LookupTable` run), to measure what those
    /// kernels buy.
    #[arg(long, conflicts_with = "stock_tract")]
    pub no_native_kernels: bool,
    /// All rewrites but these (repeatable), to measure one kernel: `native-pointwise`,
    /// `native-pointwise-f32`, `native-depthwise`, `planar-depthwise` (wide channel-first
    /// depthwise maps transposed for the channel-last kernel instead), `native-direct-conv`
    /// (the stem through tract's im2col matmul), `native-broadcast-mul`,
    /// `native-quantize`, `native-lut`, `zero-weight-offsets`, `native-clamp`, `native-scale`.
    #[arg(long, value_name = "REWRITE", conflicts_with_all = ["stock_tract", "no_native_kernels"])]
    pub without: Vec<String>,
}

/// [`Rewrites::ALL`] less the named rewrites.
fn all_but(names: &[String]) -> Result<Rewrites, String> {
    let mut r = Rewrites::ALL;
    for name in names {
        match name.as_str() {
            "native-pointwise" => r.native_pointwise = false,
            "native-pointwise-f32" => r.native_pointwise_f32 = false,
            "native-depthwise" => r.native_depthwise = false,
            "planar-depthwise" => r.planar_depthwise = false,
            "native-direct-conv" => r.native_direct_conv = false,
            "native-broadcast-mul" => r.native_broadcast_mul = false,
            "native-quantize" => r.native_quantize = false,
            "native-lut" => r.native_lut = false,
            "zero-weight-offsets" => r.zero_weight_offsets = false,
            "native-clamp" => r.native_clamp = false,
            "native-scale" => r.native_scale = false,
            other => return Err(format!("--without {other}: not a rewrite this flag knows")),
        }
    }
    Ok(r)
}

fn pick(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Runs `ceusp bench-encoder`.
pub fn run(args: BenchArgs) -> Result<(), Box<dyn std::error::Error>> {
    let rewrites = if args.stock_tract {
        Rewrites::NONE
    } else if args.no_native_kernels {
        Rewrites {
            native_pointwise: false,
            native_pointwise_f32: false,
            native_depthwise: false,
            native_direct_conv: false,
            native_broadcast_mul: false,
            native_quantize: false,
            native_clamp: false,
            native_scale: false,
            native_lut: false,
            ..Rewrites::ALL
        }
    } else {
        all_but(&args.without)?
    };
    ceusp_cli::fsio::check_model(&args.model)?;
    let enc = Encoder::load_with(
        &args.model,
        InputContract::from_onnx(&args.model)?,
        rewrites,
    )?;
    let size = enc.contract().size;
    let img = ceusp_encoder::preprocess::load(&args.image)?.to_rgb8();
    if img.dimensions() != (size, size) {
        return Err(format!(
            "{}: {}×{}, the model wants {size}×{size}",
            args.image.display(),
            img.width(),
            img.height()
        )
        .into());
    }
    if let Some(path) = &args.dump {
        let d = enc.encode_rgb8(img.as_raw())?;
        ceusp_cli::fsio::write_atomic(path, serde_json::to_string(&d)?.as_bytes())?;
    }
    let threads = args.threads.max(1);
    let runs = args.runs.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let raw = img.as_raw();
    let (mut times, wall) = pool.install(|| -> Result<(Vec<f64>, f64), String> {
        (0..threads)
            .into_par_iter()
            .try_for_each(|_| (0..3).try_for_each(|_| enc.encode_rgb8(raw).map(|_| ())))
            .map_err(|e| e.to_string())?;
        let t0 = Instant::now();
        let per_thread: Vec<Vec<f64>> = (0..threads)
            .into_par_iter()
            .map(|_| {
                (0..runs)
                    .map(|_| {
                        let t = Instant::now();
                        enc.encode_rgb8(raw)
                            .map(|_| t.elapsed().as_secs_f64() * 1e3)
                            .map_err(|e| e.to_string())
                    })
                    .collect::<Result<Vec<f64>, String>>()
            })
            .collect::<Result<_, _>>()?;
        Ok((per_thread.concat(), t0.elapsed().as_secs_f64()))
    })?;
    times.sort_by(f64::total_cmp);
    let ops = if args.profile {
        enc.profile_ops(raw, runs)?
    } else {
        Vec::new()
    };
    let nodes: Vec<serde_json::Value> = match args.profile_nodes {
        Some(n) => {
            let mut nodes = if args.mark_nodes {
                enc.profile_nodes_marked(raw, runs)?
            } else {
                enc.profile_nodes(raw, runs)?
            };
            if !args.mark_nodes {
                nodes.sort_by(|a, b| b.ms.total_cmp(&a.ms));
            }
            nodes
                .into_iter()
                .take(n)
                .map(|t| serde_json::json!([t.ms, t.op, t.name, t.shape, t.info, t.id]))
                .collect()
        }
        None => Vec::new(),
    };
    println!(
        "{}",
        serde_json::json!({
            "runtime": format!("tract 0.23.10 ({})", ceusp_encoder::kernel_isa()),
            "rewrites": format!("{:?}", enc.rewrites_applied()),
            "model": args.model.display().to_string(),
            "threads": threads,
            "runs": runs,
            "median_ms": pick(&times, 0.5),
            "p10_ms": pick(&times, 0.1),
            "p90_ms": pick(&times, 0.9),
            "images_per_s": (threads * runs) as f64 / wall,
            "matmul_kernels": enc.matmul_kernels(),
            "ops": ops,
            "nodes": nodes,
        })
    );
    Ok(())
}
