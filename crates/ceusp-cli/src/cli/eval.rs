//! `ceusp eval`: float vs int8, model and table, side by side on a labelled split.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ceusp_cli::eval::relief::SurfaceRerank;
use ceusp_cli::eval::{self, PadKind, Scores, Shift, Split, TableCodec, SHIFT_PX};
use ceusp_encoder::preprocess::RectifyOptions;
use ceusp_encoder::Encoder;
use ceusp_sim::dataset::PoseTable;
use clap::Args;
use serde::Serialize;

use super::common::{
    bundled, hex, open_encoder, sha256_file, PoseArgs, SurfaceArgs, BUNDLED_F32, BUNDLED_INT8,
};
use super::progress::bar;

/// `ceusp eval --dataset DIR [--model F32] [--model-int8 Q8] [--codec …]`.
#[derive(Clone, Debug, Args)]
pub struct EvalArgs {
    /// DenseUAV-layout dataset (the sim's output or the real DenseUAV).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The float encoder: the reference.
    #[arg(long, default_value = BUNDLED_F32)]
    pub model: PathBuf,
    /// The int8 encoder.
    #[arg(long, default_value = BUNDLED_INT8)]
    pub model_int8: PathBuf,
    /// Table codecs to evaluate (repeatable): int8, pcaN, pcawN (whitened PCA).
    #[arg(long = "codec", value_parser = TableCodec::parse, default_values = ["int8", "pcaw64"])]
    pub codecs: Vec<TableCodec>,
    /// Keep every N-th query (1 = all).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Model input side (default: read from the model).
    #[arg(long)]
    pub size: Option<u32>,
    /// Rectify the queries from their gimbal poses first.
    #[command(flatten)]
    pub pose: PoseArgs,
    /// Re-rank over a surface model (adds a row per model).
    #[command(flatten)]
    pub surface: SurfaceArgs,
    /// With `--dsm`: measure what a misplaced surface costs, each candidate's surface
    /// model placed this many metres off its tile centre (a table's tile spacing leaves
    /// up to half of it between a frame's true centre and the nearest tile).
    #[arg(long, default_value_t = 0.0, value_parser = super::common::num::non_negative, requires = "dsm")]
    pub dsm_misplace_m: f64,
    /// Score the queries that have a gallery tile of their location and report the rest
    /// (without it, an incomplete gallery is an error).
    #[arg(long)]
    pub allow_missing: bool,
}

/// One model file as measured.
#[derive(Clone, Debug, Serialize)]
pub struct ModelInfo {
    /// `f32` or `int8`.
    pub precision: String,
    /// The file.
    pub path: String,
    /// File size.
    pub bytes: u64,
    /// SHA-256, hex.
    pub sha256: String,
    /// Median single-image encode time (tract, one thread, this machine), ms.
    pub median_ms: f64,
    /// Images per second over the whole split (both cores).
    pub split_img_per_s: f64,
}

/// One table as built.
#[derive(Clone, Debug, Serialize)]
pub struct TableInfo {
    /// Which descriptors (model precision).
    pub model: String,
    /// Codec name.
    pub codec: String,
    /// Entry record bytes (16 B id/position/scale + code).
    pub record_bytes: usize,
    /// Whole image over tiles, including header and codec parameters.
    pub bytes_per_tile: f64,
    /// Image bytes.
    pub image_bytes: usize,
}

/// Configuration vs reference.
#[derive(Clone, Debug, Serialize)]
pub struct Agreement {
    /// Configuration.
    pub config: String,
    /// Share of queries with the reference's top-1 tile.
    pub top1_agreement: f64,
    /// R@1 minus the reference's, points.
    pub r1_gap_points: f64,
    /// SDM@1 minus the reference's, points.
    pub sdm1_gap_points: f64,
}

/// One position-shift setting.
#[derive(Clone, Debug, Serialize)]
pub struct ShiftRow {
    /// Model precision.
    pub model: String,
    /// The shift.
    pub shift: Shift,
    /// Queries.
    pub queries: usize,
    /// R@1.
    pub recall1: f64,
    /// AP.
    pub ap: f64,
    /// SDM@1.
    pub sdm1: f64,
}

/// Everything `ceusp eval` measured (and `ceusp report` draws).
#[derive(Clone, Debug, Serialize)]
pub struct EvalRun {
    /// Dataset root.
    pub dataset: String,
    /// Query images found.
    pub queries: usize,
    /// Queries scored: those with a gallery tile of their location (all of them unless
    /// `--allow-missing`).
    pub queries_scored: usize,
    /// Gallery images.
    pub gallery: usize,
    /// The models.
    pub models: Vec<ModelInfo>,
    /// Tables built.
    pub tables: Vec<TableInfo>,
    /// Scores, reference first.
    pub configs: Vec<Scores>,
    /// Each configuration against the reference.
    pub agreement: Vec<Agreement>,
    /// Centred cosine between the f32 and int8 models' descriptors, per image (queries then gallery).
    pub centred_cosine: Vec<f64>,
    /// Per-query top-1 errors of each configuration, metres (for the CDF).
    pub errors_m: Vec<Vec<f64>>,
    /// Position-shift robustness (only `ceusp report`).
    pub shifts: Vec<ShiftRow>,
    /// With `--pose`: how finely the query frames sample their rectified footprints.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rectified_sampling: Option<Sampling>,
    /// Seconds the evaluation took.
    pub seconds: f64,
}

/// Frame pixels per model-input pixel at each posed frame's coarsest footprint point
/// ([`GroundView::frame_px_per_cell`](ceusp_edge::rectify::GroundView::frame_px_per_cell)):
/// below 1 the rectified view's far side is upsampled, detail the encoder cannot get.
#[derive(Clone, Debug, Serialize)]
pub struct Sampling {
    /// The model input's side, px (the cells of the footprint).
    pub input_px: u32,
    /// Frames planned.
    pub frames: usize,
    /// Median over those frames.
    pub median: f64,
    /// The lowest.
    pub min: f64,
    /// Frames below 1.
    pub below_one: usize,
}

impl Sampling {
    /// The summary of `values` (unplannable frames left out), `None` if there are none.
    pub fn of(values: &[Option<f64>], input_px: u32) -> Option<Sampling> {
        let mut v: Vec<f64> = values.iter().flatten().copied().collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(Sampling {
            input_px,
            frames: v.len(),
            median: v[v.len() / 2],
            min: v[0],
            below_one: v.iter().filter(|&&x| x < 1.0).count(),
        })
    }

    /// One line for the log, counting `what` (queries, frames).
    pub fn line(&self, what: &str) -> String {
        format!(
            "rectified: frame px per input px at the footprint's coarsest point: median {:.2}, \
             min {:.2}; {} of {} {what} below 1",
            self.median, self.min, self.below_one, self.frames
        )
    }
}

fn median_latency_ms(
    enc: &Encoder,
    sample: &Path,
    runs: usize,
) -> Result<f64, Box<dyn std::error::Error>> {
    let img = ceusp_encoder::preprocess::load(sample)?;
    enc.encode(&img)?; // warm-up
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            enc.encode(&img).map(|_| s.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

type Encoded = (Vec<Vec<f32>>, f64);

/// Encodes `items` with a progress bar; also returns images per second.
fn encode(
    enc: &Encoder,
    items: &[eval::Item],
    shift: Option<Shift>,
    what: &str,
) -> Result<Encoded, Box<dyn std::error::Error>> {
    encode_posed(enc, items, shift, None, what)
}

/// Poses to rectify queries with, and how.
type Rectify<'a> = Option<(&'a PoseTable, RectifyOptions)>;

fn encode_posed(
    enc: &Encoder,
    items: &[eval::Item],
    shift: Option<Shift>,
    rectify: Rectify<'_>,
    what: &str,
) -> Result<Encoded, Box<dyn std::error::Error>> {
    let pb = bar(items.len(), what);
    let t = Instant::now();
    let progress = |n: usize| pb.set_position(n as u64);
    let d = match rectify {
        Some((poses, options)) => {
            eval::encode_items_rectified(enc, items, poses, options, &progress)?
        }
        None => eval::encode_items(enc, items, shift, &progress)?,
    };
    pb.finish_and_clear();
    Ok((d, items.len() as f64 / t.elapsed().as_secs_f64()))
}

/// Options of the shift-robustness part.
#[derive(Clone, Copy, Debug)]
pub struct ShiftOptions {
    /// Keep every N-th query for the shifted runs.
    pub every: usize,
}

/// Runs the evaluation (and, with `shifts`, the position-shift robustness).
pub fn evaluate(
    args: &EvalArgs,
    shifts: Option<ShiftOptions>,
) -> Result<EvalRun, Box<dyn std::error::Error>> {
    let t0 = Instant::now();
    let mut split = Split::denseuav(&args.dataset)?;
    split.every_nth_query(args.every);
    let unscorable = split.unscorable_queries();
    if let Some(first) = unscorable.first() {
        let what = format!(
            "{} of {} queries have no gallery tile of their location (e.g. {}, location {}): \
             the gallery is incomplete",
            unscorable.len(),
            split.queries.len(),
            first.path.display(),
            first.location
        );
        if !args.allow_missing {
            return Err(format!("{what}; pass --allow-missing to score the other queries").into());
        }
        eprintln!(
            "warning: {what}; scoring the other {} (--allow-missing)",
            split.queries.len() - unscorable.len()
        );
    }
    let queries_scored = split.queries.len() - unscorable.len();
    let (poses, options) = args.pose.load()?;
    let rectify = poses.as_ref().map(|p| (p, options));
    let f32_path = bundled_or(&args.model, BUNDLED_F32);
    let int8_path = bundled_or(&args.model_int8, BUNDLED_INT8);
    let mut models = Vec::new();
    let mut rectified_sampling = None;
    let mut descriptors = Vec::new();
    for (precision, path) in [("f32", &f32_path), ("int8", &int8_path)] {
        let enc = open_encoder(path, args.size)?;
        eprintln!(
            "{precision}: {} ({} queries, {} gallery)",
            path.display(),
            split.queries.len(),
            split.gallery.len()
        );
        let (q, ips_q) = encode_posed(
            &enc,
            &split.queries,
            None,
            rectify,
            &format!("{precision} q"),
        )?;
        if let (Some(poses), None) = (&poses, &rectified_sampling) {
            let cells = enc.contract().size;
            let values = eval::rectified_sampling(&split.queries, poses, options, cells);
            rectified_sampling = Sampling::of(&values, cells);
            if let Some(s) = &rectified_sampling {
                eprintln!("  {}", s.line("queries"));
            }
        }
        let (g, ips_g) = encode(&enc, &split.gallery, None, &format!("{precision} g"))?;
        eprintln!("  encoded ({:.0} s)", t0.elapsed().as_secs_f64());
        let median_ms = median_latency_ms(&enc, &split.queries[0].path, 30)?;
        models.push(ModelInfo {
            precision: precision.into(),
            path: path.display().to_string(),
            bytes: std::fs::metadata(path)?.len(),
            sha256: hex(&sha256_file(path)?),
            median_ms,
            split_img_per_s: (ips_q + ips_g) / 2.0,
        });
        descriptors.push((precision, enc, sha256_file(path)?, q, g));
    }
    let mut configs = Vec::new();
    let mut tables = Vec::new();
    for (precision, _, _, q, g) in &descriptors {
        configs.push(eval::score(
            &format!("{precision} model · f32 descriptors"),
            &split,
            &eval::rank_exact(q, g),
        ));
    }
    for codec in &args.codecs {
        for (precision, _, sha, q, g) in &descriptors {
            let image = eval::build_table(&split.gallery, g, *codec, *sha)?;
            let (record_bytes, bytes_per_tile) = eval::bytes_per_tile(&image)?;
            tables.push(TableInfo {
                model: precision.to_string(),
                codec: codec.name(),
                record_bytes,
                bytes_per_tile,
                image_bytes: image.len(),
            });
            let name = format!("{precision} model · {} table", codec.name());
            configs.push(eval::score(&name, &split, &eval::rank_table(&image, q)?));
            eprintln!(
                "  {name}: R@1 {:.4} ({:.0} s)",
                configs[configs.len() - 1].r1(),
                t0.elapsed().as_secs_f64()
            );
        }
    }
    if let (Some(dsm), Some(poses)) = (args.surface.load(poses.is_some())?, poses.as_ref()) {
        for (precision, enc, _, q, g) in &descriptors {
            // Each model's surface views on twice its own input.
            let rerank = SurfaceRerank {
                misplace_m: args.dsm_misplace_m,
                ..args.surface.rerank(&dsm, usize::MAX, enc.contract().size)
            };
            let pb = bar(split.queries.len(), &format!("{precision} dsm"));
            let ranking = rerank.rerank_exact(enc, &split, (poses, options), q, g, &|n| {
                pb.set_position(n as u64)
            })?;
            pb.finish_and_clear();
            let mut name = format!(
                "{precision} model · f32 descriptors · top {} re-ranked over the DSM",
                rerank.top_k
            );
            if rerank.flat_weight != 1.0 {
                name += &format!(" (flat weight {})", rerank.flat_weight);
            }
            if rerank.search_m > 0.0 {
                name += &format!(", placements ±{} m", rerank.search_m);
            }
            if rerank.misplace_m > 0.0 {
                name += &format!(" placed {} m off", rerank.misplace_m);
            }
            configs.push(eval::score(&name, &split, &ranking));
            eprintln!(
                "  {name}: R@1 {:.4} ({:.0} s)",
                configs[configs.len() - 1].r1(),
                t0.elapsed().as_secs_f64()
            );
        }
    }
    let reference = configs[0].clone();
    let agreement = configs
        .iter()
        .skip(1)
        .map(|c| Agreement {
            config: c.name.clone(),
            top1_agreement: c.top1_agreement(&reference),
            r1_gap_points: 100.0 * (c.r1() - reference.r1()),
            sdm1_gap_points: 100.0 * (c.sdm1() - reference.sdm1()),
        })
        .collect();
    let (f, i) = (&descriptors[0], &descriptors[1]);
    let mut centred_cosine = eval::centred_cosines(&f.3, &i.3);
    centred_cosine.extend(eval::centred_cosines(&f.4, &i.4));
    let errors_m = configs
        .iter()
        .map(|c| c.outcomes.iter().map(|o| o.error_m).collect())
        .collect();

    let mut shift_rows = Vec::new();
    if let Some(opts) = shifts {
        let mut sub = split.clone();
        sub.every_nth_query(opts.every);
        for (precision, enc, _, _, g) in &descriptors {
            for kind in [PadKind::Black, PadKind::Flip] {
                for px in SHIFT_PX {
                    if px == 0 && kind == PadKind::Flip {
                        // Zero shift is the same for both fills.
                        let same: Option<ShiftRow> = shift_rows
                            .iter()
                            .find(|r: &&ShiftRow| r.model == *precision && r.shift.px_at_256 == 0)
                            .cloned();
                        if let Some(mut r) = same {
                            r.shift.kind = kind;
                            shift_rows.push(r);
                            continue;
                        }
                    }
                    let shift = Shift {
                        kind,
                        px_at_256: px,
                    };
                    let (q, _) = encode(
                        enc,
                        &sub.queries,
                        Some(shift),
                        &format!("{precision} {px}px"),
                    )?;
                    let s = eval::score("shift", &sub, &eval::rank_exact(&q, g));
                    eprintln!(
                        "  shift {precision} {kind:?} {px} px: AP {:.4} ({:.0} s)",
                        s.ap,
                        t0.elapsed().as_secs_f64()
                    );
                    shift_rows.push(ShiftRow {
                        model: precision.to_string(),
                        shift,
                        queries: s.queries,
                        recall1: s.r1(),
                        ap: s.ap,
                        sdm1: s.sdm1(),
                    });
                }
            }
        }
    }
    Ok(EvalRun {
        dataset: args.dataset.display().to_string(),
        queries: split.queries.len(),
        queries_scored,
        gallery: split.gallery.len(),
        models,
        tables,
        configs,
        agreement,
        centred_cosine,
        errors_m,
        shifts: shift_rows,
        rectified_sampling,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

fn bundled_or(given: &Path, default: &str) -> PathBuf {
    if given == Path::new(default) {
        bundled(default)
    } else {
        given.to_path_buf()
    }
}

/// The side-by-side table, as printed and as put in the report.
pub fn markdown_table(run: &EvalRun) -> String {
    let mut s = String::from(
        "| configuration | R@1 | R@5 | R@10 | R@top1% | AP | SDM@1 | SDM@3 | SDM@5 | SDM@10 | MA@5m | MA@10m | MA@20m | median err |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let p = |v: f64| format!("{:.2}", 100.0 * v);
    for c in &run.configs {
        let r = |k: usize| c.recall.iter().find(|x| x.0 == k).map_or(0.0, |x| x.1);
        let sdm = |k: usize| c.sdm.iter().find(|x| x.0 == k).map_or(0.0, |x| x.1);
        let ma = |m: f64| c.ma.iter().find(|x| x.0 == m).map_or(0.0, |x| x.1);
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} m |\n",
            c.name,
            p(r(1)),
            p(r(5)),
            p(r(10)),
            c.recall_top1pct.map_or("-".into(), p),
            p(c.ap),
            p(sdm(1)),
            p(sdm(3)),
            p(sdm(5)),
            p(sdm(10)),
            p(ma(5.0)),
            p(ma(10.0)),
            p(ma(20.0)),
            c.median_error_m
        );
    }
    s
}

/// Agreement with the reference, as markdown.
pub fn markdown_agreement(run: &EvalRun) -> String {
    let mut s = format!(
        "Reference: **{}**.\n\n| configuration | same top-1 | ΔR@1 (points) | ΔSDM@1 (points) |\n|---|---|---|---|\n",
        run.configs.first().map_or("-", |c| c.name.as_str())
    );
    for a in &run.agreement {
        s += &format!(
            "| {} | {:.2} % | {:+.2} | {:+.2} |\n",
            a.config,
            100.0 * a.top1_agreement,
            a.r1_gap_points,
            a.sdm1_gap_points
        );
    }
    let cc = &run.centred_cosine;
    if !cc.is_empty() {
        s += &format!(
            "\nf32 vs int8 model descriptors, centred cosine over {} images: mean {:.5}, 5th percentile {:.5}, min {:.5}.\n",
            cc.len(),
            cc.iter().sum::<f64>() / cc.len() as f64,
            eval::percentile(cc, 0.05),
            cc.iter().copied().fold(f64::INFINITY, f64::min)
        );
    }
    s
}

/// Runs `ceusp eval`.
pub fn run(args: EvalArgs) -> Result<(), Box<dyn std::error::Error>> {
    let run = evaluate(&args, None)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&run)?);
        return Ok(());
    }
    println!(
        "{} queries found, {} scored × {} gallery tiles, {:.0} s\n",
        run.queries, run.queries_scored, run.gallery, run.seconds
    );
    print!("{}", markdown_table(&run));
    println!();
    print!("{}", markdown_agreement(&run));
    println!();
    for t in &run.tables {
        println!(
            "table {} ({} descriptors): {} B per record, {:.1} B per tile with header and params",
            t.codec, t.model, t.record_bytes, t.bytes_per_tile
        );
    }
    for m in &run.models {
        println!(
            "model {}: {:.1} MB, median {:.1} ms per image (1 thread), {:.1} img/s over the split",
            m.precision,
            m.bytes as f64 / 1e6,
            m.median_ms,
            m.split_img_per_s
        );
    }
    Ok(())
}
