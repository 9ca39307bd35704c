//! `ceusp report`: the quantization accuracy report (markdown + SVG plots).

use std::path::{Path, PathBuf};

use clap::Args;
use plotters::prelude::*;

use super::eval::{evaluate, markdown_agreement, markdown_table, EvalArgs, EvalRun, ShiftOptions};
use ceusp_cli::eval::PadKind;

/// `ceusp report --dataset DIR --out DIR [eval options]`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// What to evaluate.
    #[command(flatten)]
    pub eval: EvalArgs,
    /// Output directory: report.md, eval.json and the SVG plots.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep every N-th query for the position-shift runs (14 settings × 2 models).
    #[arg(long, default_value_t = 3)]
    pub shift_every: usize,
    /// Skip the position-shift robustness runs.
    #[arg(long)]
    pub no_shift: bool,
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn lines_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    series: &[(String, Vec<(f64, f64)>)],
) -> PlotResult {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 440)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (i, (name, pts)) in series.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let style = ShapeStyle::from(&c).stroke_width(2);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), style))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()?;
        root.present()?;
    }
    ceusp_cli::fsio::write_atomic(path, svg.as_bytes())?;
    Ok(())
}

/// A metric-vs-K chart in %, its y axis from 5 points below the lowest value to 100.
fn percent_chart(
    path: &Path,
    metric: &str,
    k_range: (f64, f64),
    series: &[(String, Vec<(f64, f64)>)],
) -> PlotResult {
    let lo = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.1))
        .fold(100.0f64, f64::min);
    lines_chart(
        path,
        metric,
        "K",
        &format!("{metric} (%)"),
        k_range,
        ((lo - 5.0).max(0.0), 100.0),
        series,
    )
}

fn histogram(path: &Path, title: &str, values: &[f64]) -> PlotResult {
    let lo = values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(0.999);
    let lo = (lo * 1000.0).floor() / 1000.0;
    let bins = 40usize;
    let width = (1.0 - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in values {
        let b = (((v - lo) / width) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 400)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(lo..1.0, 0.0..top)?;
        chart
            .configure_mesh()
            .x_desc("centred cosine, f32 vs int8 model")
            .y_desc("images")
            .draw()?;
        chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = lo + i as f64 * width;
            Rectangle::new(
                [(x0, 0.0), (x0 + width * 0.9, c as f64)],
                COLOURS[0].filled(),
            )
        }))?;
        root.present()?;
    }
    ceusp_cli::fsio::write_atomic(path, svg.as_bytes())?;
    Ok(())
}

fn cdf(errors: &[f64], max_m: f64) -> Vec<(f64, f64)> {
    let mut e: Vec<f64> = errors.iter().copied().filter(|v| v.is_finite()).collect();
    e.sort_by(f64::total_cmp);
    let n = e.len().max(1) as f64;
    let mut pts = vec![(0.0, 0.0)];
    for (i, v) in e.iter().enumerate() {
        if *v > max_m {
            break;
        }
        pts.push((*v, (i + 1) as f64 / n));
    }
    let last = pts.last().map_or(0.0, |p| p.1);
    pts.push((max_m, last));
    pts
}

/// Writes the SVGs and report.md for `run` into `out`.
pub fn write_report(run: &EvalRun, out: &Path) -> PlotResult {
    ceusp_cli::fsio::create_dir_all(out)?;
    let names: Vec<String> = run.configs.iter().map(|c| c.name.clone()).collect();
    let recall: Vec<(String, Vec<(f64, f64)>)> = run
        .configs
        .iter()
        .map(|c| {
            let pts = c
                .recall_curve
                .iter()
                .enumerate()
                .map(|(k, v)| ((k + 1) as f64, 100.0 * v))
                .collect();
            (c.name.clone(), pts)
        })
        .collect();
    percent_chart(
        &out.join("recall_at_k.svg"),
        "Recall@K",
        (1.0, 20.0),
        &recall,
    )?;
    let sdm: Vec<(String, Vec<(f64, f64)>)> = run
        .configs
        .iter()
        .map(|c| {
            (
                c.name.clone(),
                c.sdm.iter().map(|(k, v)| (*k as f64, 100.0 * v)).collect(),
            )
        })
        .collect();
    percent_chart(&out.join("sdm_at_k.svg"), "SDM@K", (1.0, 10.0), &sdm)?;
    let max_m = 200.0;
    let cdfs: Vec<(String, Vec<(f64, f64)>)> = names
        .iter()
        .zip(&run.errors_m)
        .map(|(n, e)| {
            (
                n.clone(),
                cdf(e, max_m)
                    .into_iter()
                    .map(|(x, y)| (x, 100.0 * y))
                    .collect(),
            )
        })
        .collect();
    lines_chart(
        &out.join("error_cdf.svg"),
        "Top-1 tile error",
        "distance to the true position (m)",
        "queries within (%)",
        (0.0, max_m),
        (0.0, 100.0),
        &cdfs,
    )?;
    if !run.centred_cosine.is_empty() {
        histogram(
            &out.join("descriptor_agreement.svg"),
            "Descriptor agreement, f32 vs int8 model",
            &run.centred_cosine,
        )?;
    }
    let mut shift_series = Vec::new();
    for model in ["f32", "int8"] {
        for kind in [PadKind::Black, PadKind::Flip] {
            let rows: Vec<_> = run
                .shifts
                .iter()
                .filter(|r| r.model == model && r.shift.kind == kind)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let k = match kind {
                PadKind::Black => "black pad",
                PadKind::Flip => "flip pad",
            };
            shift_series.push((
                format!("{model} {k} · AP"),
                rows.iter()
                    .map(|r| (r.shift.px_at_256 as f64, 100.0 * r.ap))
                    .collect(),
            ));
            shift_series.push((
                format!("{model} {k} · SDM@1"),
                rows.iter()
                    .map(|r| (r.shift.px_at_256 as f64, 100.0 * r.sdm1))
                    .collect(),
            ));
        }
    }
    if !shift_series.is_empty() {
        lines_chart(
            &out.join("position_shift.svg"),
            "Position-shift robustness",
            "shift (px at 256 px)",
            "%",
            (0.0, 60.0),
            (0.0, 100.0),
            &shift_series,
        )?;
    }

    let mut md = String::new();
    md += "# Quantization accuracy report\n\n";
    md += &format!(
        "Dataset `{}`: {} drone queries ({} scored) against {} satellite tiles (DenseUAV \
         protocol). Written by `ceusp report` in {:.0} s; the numbers are in `eval.json`.\n\n",
        run.dataset, run.queries, run.queries_scored, run.gallery, run.seconds
    );
    md += "## Float vs int8, side by side\n\n";
    md += "Metrics in %, except the median top-1 error. *Model*: the encoder's precision; *f32 descriptors*: \
           exact cosine ranking; *int8 / pcaN table*: ranking through the flash table, scored exactly as the \
           firmware scores it.\n\n";
    md += &markdown_table(run);
    md += "\n![Recall@K](recall_at_k.svg)\n![SDM@K](sdm_at_k.svg)\n\n## Agreement with the float reference\n\n";
    md += &markdown_agreement(run);
    md += "\n![descriptor agreement](descriptor_agreement.svg)\n\n## Top-1 error in metres\n\n![error CDF](error_cdf.svg)\n\n";
    md += "| configuration | mean | median | 95th percentile |\n|---|---|---|---|\n";
    for c in &run.configs {
        md += &format!(
            "| {} | {:.1} m | {:.1} m | {:.1} m |\n",
            c.name, c.mean_error_m, c.median_error_m, c.p95_error_m
        );
    }
    md += "\n## Per flight height\n\n| configuration | height | queries | R@1 | SDM@1 |\n|---|---|---|---|---|\n";
    for c in &run.configs {
        for h in &c.per_height {
            md += &format!(
                "| {} | {} m | {} | {:.2} | {:.2} |\n",
                c.name,
                h.height_m,
                h.queries,
                100.0 * h.recall1,
                100.0 * h.sdm1
            );
        }
    }
    if !run.shifts.is_empty() {
        md += "\n## Position-shift robustness\n\nThe query's content moved right by the shift (pixels of a 256-px input, scaled to \
               the model's), the strip filled black or mirrored; exact f32 ranking of each model's descriptors.\n\n\
               | model | fill | shift | queries | R@1 | AP | SDM@1 |\n|---|---|---|---|---|---|---|\n";
        for r in &run.shifts {
            let k = match r.shift.kind {
                PadKind::Black => "black",
                PadKind::Flip => "flip",
            };
            md += &format!(
                "| {} | {k} | {} px | {} | {:.2} | {:.2} | {:.2} |\n",
                r.model,
                r.shift.px_at_256,
                r.queries,
                100.0 * r.recall1,
                100.0 * r.ap,
                100.0 * r.sdm1
            );
        }
        md += "\n![position shift](position_shift.svg)\n";
    }
    md += "\n## Sizes and latency\n\n| model | file | size | median latency (1 thread) | split throughput (2 threads) |\n|---|---|---|---|---|\n";
    for m in &run.models {
        md += &format!(
            "| {} | `{}` | {:.2} MB | {:.1} ms | {:.1} img/s |\n",
            m.precision,
            Path::new(&m.path)
                .file_name()
                .map_or(m.path.clone(), |f| f.to_string_lossy().into_owned()),
            m.bytes as f64 / 1e6,
            m.median_ms,
            m.split_img_per_s
        );
    }
    md += "\n| table | descriptors | record | per tile with header and params | image |\n|---|---|---|---|---|\n";
    for t in &run.tables {
        md += &format!(
            "| {} | {} model | {} B | {:.1} B | {:.2} MB |\n",
            t.codec,
            t.model,
            t.record_bytes,
            t.bytes_per_tile,
            t.image_bytes as f64 / 1e6
        );
    }
    md += "\nLatency is tract on this machine's CPU, one image per call, median of 30 after a warm-up.\n";
    md += &format!(
        "tract chose its kernels from `{}` (AMX int8 is left out: see `ceusp_encoder::TRACT_ISA_EDIT`).\n",
        ceusp_encoder::kernel_isa()
    );
    ceusp_cli::fsio::write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(())
}

/// Runs `ceusp report`.
pub fn run(args: ReportArgs) -> PlotResult {
    let shifts = (!args.no_shift).then_some(ShiftOptions {
        every: args.shift_every,
    });
    let run: EvalRun = evaluate(&args.eval, shifts)?;
    ceusp_cli::fsio::create_dir_all(&args.out)?;
    ceusp_cli::fsio::write_atomic(
        &args.out.join("eval.json"),
        serde_json::to_string_pretty(&run)?.as_bytes(),
    )?;
    write_report(&run, &args.out)?;
    println!("{}", args.out.join("report.md").display());
    Ok(())
}
