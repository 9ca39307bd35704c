//! Accuracy of the whole pipeline on a labelled split: encode queries
//! and gallery with an [`Encoder`], rank the gallery exactly in `f32` or through a
//! flash table of any codec, and score the rankings with the core's [`metrics`](ceusp_edge::metrics).
//!
//! This is what `ceusp eval` and `ceusp report` run, and what the host tests use to
//! bound the cost of the int8 model and the int8 / compact table codes.
//!
//! ```no_run
//! use ceusp_encoder::{Encoder, InputContract};
//! use ceusp_cli::eval::{self, Split, TableCodec};
//! let split = Split::denseuav("data/sim".as_ref())?;
//! let enc = Encoder::load("models/bundled/ceusp_edge_f32.onnx".as_ref(), InputContract::new(160))?;
//! let q = eval::encode_items(&enc, &split.queries, None, &|_| {})?;
//! let g = eval::encode_items(&enc, &split.gallery, None, &|_| {})?;
//! let exact = eval::score("f32", &split, &eval::rank_exact(&q, &g));
//! let table = eval::build_table(&split.gallery, &g, TableCodec::Int8, [0; 32])?;
//! let int8 = eval::score("int8 table", &split, &eval::rank_table(&table, &q)?);
//! println!("R@1 {:.4} vs {:.4}", exact.recall[0].1, int8.recall[0].1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod flight;
pub mod relief;
mod shift;
mod split;

use std::fmt;
use std::path::PathBuf;

use rayon::prelude::*;

pub use shift::{PadKind, Shift, SHIFT_PX};
pub use split::{centre, centre_of, Item, Split};

use ceusp_edge::descriptor::{dot_i8, quantize_into};
use ceusp_edge::geo::haversine_m;
use ceusp_edge::metrics::{Evaluator, MA_THRESHOLDS_M, SDM_KS};
use ceusp_edge::search::SearchError;
use ceusp_edge::table::{Codec, Gallery, TableBuilder, TableError, TableMeta, TableView};
use ceusp_edge::track::TrackError;
use ceusp_edge::ErrorKind;
use ceusp_encoder::{preprocess, Encoder, EncoderError};
use ceusp_sim::dataset::DatasetError;

/// Why an evaluation could not run.
#[derive(Debug)]
#[non_exhaustive]
pub enum EvalError {
    /// The dataset layout could not be read.
    Dataset(DatasetError),
    /// A location has no ground-truth position.
    MissingPosition(String),
    /// A listed file does not exist.
    MissingFile(PathBuf),
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line of a coordinates CSV is malformed.
    BadCsv {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// An image or the model failed.
    Encoder(EncoderError),
    /// The table could not be built or read.
    Table(TableError),
    /// A frame has no row in the pose file.
    MissingPose(PathBuf),
    /// A query could not be prepared or searched (its length or the table's codec).
    Search(SearchError),
    /// The tracker refused its configuration or a frame's input.
    Track(TrackError),
    /// The confidence calibration could not be fitted.
    Calibration(TrackError),
    /// Anything else about the inputs.
    BadInput(String),
}

impl fmt::Display for EvalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EvalError::Dataset(e) => write!(f, "dataset: {e}"),
            EvalError::MissingPosition(id) => write!(f, "location {id} has no GPS entry"),
            EvalError::MissingFile(p) => write!(f, "{}: file not found", p.display()),
            EvalError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            EvalError::BadCsv { path, line, reason } => {
                write!(f, "{}:{line}: {reason}", path.display())
            }
            EvalError::Encoder(e) => write!(f, "encoder: {e}"),
            EvalError::Table(e) => write!(f, "table: {e}"),
            EvalError::MissingPose(p) => write!(f, "{}: no row in the pose file", p.display()),
            EvalError::Search(e) => write!(f, "query: {e}"),
            EvalError::Track(e) => write!(f, "tracker: {e}"),
            EvalError::Calibration(e) => write!(f, "calibration: {e}"),
            EvalError::BadInput(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for EvalError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            EvalError::Dataset(e) => Some(e),
            EvalError::Io { source, .. } => Some(source),
            EvalError::Encoder(e) => Some(e),
            EvalError::Table(e) => Some(e),
            EvalError::Search(e) => Some(e),
            EvalError::Track(e) | EvalError::Calibration(e) => Some(e),
            _ => None,
        }
    }
}

impl ceusp_edge::Error for EvalError {
    fn kind(&self) -> ErrorKind {
        match self {
            EvalError::Dataset(e) => ceusp_edge::Error::kind(e),
            EvalError::Encoder(e) => ceusp_edge::Error::kind(e),
            EvalError::Table(e) => ceusp_edge::Error::kind(e),
            EvalError::Search(e) => ceusp_edge::Error::kind(e),
            EvalError::Track(e) | EvalError::Calibration(e) => ceusp_edge::Error::kind(e),
            _ => ErrorKind::InvalidInput,
        }
    }
}

impl From<DatasetError> for EvalError {
    fn from(e: DatasetError) -> Self {
        EvalError::Dataset(e)
    }
}
impl From<EncoderError> for EvalError {
    fn from(e: EncoderError) -> Self {
        EvalError::Encoder(e)
    }
}
impl From<SearchError> for EvalError {
    fn from(e: SearchError) -> Self {
        EvalError::Search(e)
    }
}
impl From<TrackError> for EvalError {
    fn from(e: TrackError) -> Self {
        EvalError::Track(e)
    }
}
impl From<TableError> for EvalError {
    fn from(e: TableError) -> Self {
        EvalError::Table(e)
    }
}

/// Descriptors of `items`, in order, optionally position-shifted; both cores in parallel
/// (tract runs one image per thread). `progress` is called with the count done so far.
pub fn encode_items(
    encoder: &Encoder,
    items: &[Item],
    shift: Option<Shift>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<Vec<f32>>, EvalError> {
    encode_files(
        encoder,
        items,
        |it| &it.path,
        |_, mut rgb| {
            if let Some(s) = shift {
                s.apply(&mut rgb);
            }
            rgb
        },
        progress,
    )
}

/// Descriptors of posed `items` (oblique frames), each rectified from its row of `poses`
/// to a north-up nadir view before the resize; an item without a pose is an error.
pub fn encode_items_rectified(
    encoder: &Encoder,
    items: &[Item],
    poses: &ceusp_sim::dataset::PoseTable,
    options: ceusp_encoder::preprocess::RectifyOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<Vec<f32>>, EvalError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    items
        .par_iter()
        .map(|it| {
            let pose = poses
                .get(&it.path)
                .ok_or_else(|| EvalError::MissingPose(it.path.clone()))?;
            let (d, _) = encoder.encode_posed(&it.path, &pose.pose, &pose.camera, options)?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok(d)
        })
        .collect()
}

/// How finely each posed item's frame samples its rectified footprint on the model's
/// `cells`×`cells` input grid ([`GroundView::frame_px_per_cell`](ceusp_edge::rectify::GroundView::frame_px_per_cell)),
/// from the image headers alone; `None` where the header or the plan fails (the encoding
/// reports those).
pub fn rectified_sampling(
    items: &[Item],
    poses: &ceusp_sim::dataset::PoseTable,
    options: ceusp_encoder::preprocess::RectifyOptions,
    cells: u32,
) -> Vec<Option<f64>> {
    items
        .par_iter()
        .map(|it| {
            let pose = poses.get(&it.path)?;
            let (w, h) = image::image_dimensions(&it.path).ok()?;
            let view = preprocess::view_of_frame(w, h, &pose.pose, &pose.camera, options).ok()?;
            view.frame_px_per_cell(cells).ok()
        })
        .collect()
}

/// The one encoding loop of the evaluations: for each element, its file (`path`) is
/// loaded, resized to the model's input, altered by `edit` (a shift, a blur) and encoded;
/// both cores in parallel, results in order. `progress` gets the count done so far.
pub(crate) fn encode_files<T: Sync>(
    encoder: &Encoder,
    elements: &[T],
    path: impl Fn(&T) -> &std::path::Path + Sync,
    edit: impl Fn(&T, image::RgbImage) -> image::RgbImage + Sync,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<Vec<f32>>, EvalError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let size = encoder.contract().size;
    elements
        .par_iter()
        .map(|e| {
            let img = preprocess::load_frame(path(e))?;
            let rgb = edit(e, preprocess::rgb_resized(&img, size));
            let d = encoder.encode_rgb8(rgb.as_raw())?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok(d)
        })
        .collect()
}

/// How the gallery is stored in a table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TableCodec {
    /// Full-length int8 codes (codec 1): `D` bytes per tile.
    Int8,
    /// PCA to `dims` components learned on the gallery, then int8 (codec 2).
    Pca {
        /// Projected components (= bytes of code per tile).
        dims: usize,
        /// Square-root whitening ([`PcaParams::whitened`](ceusp_edge::table::PcaParams::whitened)
        /// with power 0.5), learned on the same gallery.
        whiten: bool,
    },
}

/// Whitening power of the `pcawN` codecs.
pub const WHITEN_POWER: f32 = 0.5;

impl TableCodec {
    /// A short name (`int8`, `pca64`).
    pub fn name(&self) -> String {
        match self {
            TableCodec::Int8 => "int8".into(),
            TableCodec::Pca {
                dims,
                whiten: false,
            } => format!("pca{dims}"),
            TableCodec::Pca { dims, whiten: true } => format!("pcaw{dims}"),
        }
    }

    /// Parses `int8`, `pcaN` or `pcawN` (whitened).
    pub fn parse(s: &str) -> Result<Self, String> {
        if s == "int8" {
            return Ok(TableCodec::Int8);
        }
        let (rest, whiten) = match s.strip_prefix("pcaw") {
            Some(r) => (Some(r), true),
            None => (s.strip_prefix("pca"), false),
        };
        rest.and_then(|n| n.parse::<usize>().ok())
            .filter(|&n| n > 0)
            .map(|dims| TableCodec::Pca { dims, whiten })
            .ok_or_else(|| {
                format!("unknown codec {s:?} (expected int8, pcaN or pcawN, e.g. pcaw64)")
            })
    }
}

/// The table's creation time: `SOURCE_DATE_EPOCH` when set (reproducible builds: the
/// same inputs give the same bytes), else now.
pub fn created_unix_s() -> u64 {
    std::env::var("SOURCE_DATE_EPOCH")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0)
        })
}

/// Writes a flash table of `items` with their `descriptors` (same order); a PCA codec's
/// projection is fitted on these descriptors.
pub fn build_table(
    items: &[Item],
    descriptors: &[Vec<f32>],
    codec: TableCodec,
    model_sha256: [u8; 32],
) -> Result<Vec<u8>, EvalError> {
    let projection = fit_projection(descriptors, codec)?;
    build_table_with(items, descriptors, codec, model_sha256, projection.as_ref())
}

/// The projection a PCA codec learns from `descriptors` (`None` for int8): PCA, then
/// square-root whitening for `pcawN`.
pub fn fit_projection<S: AsRef<[f32]>>(
    descriptors: &[S],
    codec: TableCodec,
) -> Result<Option<ceusp_edge::table::PcaParams>, EvalError> {
    match codec {
        TableCodec::Int8 => Ok(None),
        TableCodec::Pca { dims, whiten } => {
            let mut params = ceusp_edge::table::PcaParams::fit(descriptors, dims)?;
            if whiten {
                params = params.whitened(descriptors, WHITEN_POWER)?;
            }
            Ok(Some(params))
        }
    }
}

/// [`build_table`] with a projection fitted elsewhere (a region's, shared by its shards).
pub fn build_table_with(
    items: &[Item],
    descriptors: &[Vec<f32>],
    codec: TableCodec,
    model_sha256: [u8; 32],
    projection: Option<&ceusp_edge::table::PcaParams>,
) -> Result<Vec<u8>, EvalError> {
    if items.len() != descriptors.len() || items.is_empty() {
        return Err(EvalError::BadInput(format!(
            "{} tiles but {} descriptors",
            items.len(),
            descriptors.len()
        )));
    }
    let mut meta = TableMeta::new(centre(items));
    meta.model_sha256 = model_sha256;
    meta.created_unix_s = created_unix_s();
    let dim = descriptors[0].len();
    let mut builder = match (codec, projection) {
        (TableCodec::Int8, _) => TableBuilder::new(meta, dim),
        (TableCodec::Pca { dims, .. }, Some(p))
            if p.output_dim() == dims && p.input_dim() == dim =>
        {
            TableBuilder::with_pca(meta, p.clone())
        }
        (TableCodec::Pca { .. }, Some(p)) => {
            return Err(EvalError::BadInput(format!(
                "codec {} with a {}→{} projection",
                codec.name(),
                p.input_dim(),
                p.output_dim()
            )))
        }
        (TableCodec::Pca { .. }, None) => {
            return Err(EvalError::BadInput(format!(
                "codec {} needs a projection",
                codec.name()
            )))
        }
    };
    for (it, d) in items.iter().zip(descriptors) {
        builder.push(it.tile_id, it.position, d)?;
    }
    Ok(builder.build()?)
}

/// The query code a table wants for a descriptor (projected first for codec 2).
pub fn query_code(table: &TableView<'_>, descriptor: &[f32]) -> Result<(Vec<i8>, f32), EvalError> {
    let q = ceusp_edge::search::QueryBuf::prepare(table, descriptor)?;
    Ok((q.codes().to_vec(), q.scale()))
}

fn sorted_ranking(scores: &[f32]) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..scores.len() as u32).collect();
    // Highest first, ties to the lower index: the order of `search::top_k`.
    idx.sort_by(|&a, &b| {
        scores[b as usize]
            .total_cmp(&scores[a as usize])
            .then(a.cmp(&b))
    });
    idx
}

fn normalised(v: &[f32]) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let inv = if n > 0.0 { 1.0 / n } else { 0.0 };
    v.iter().map(|x| x * inv).collect()
}

/// Dot product in eight independent lanes (so the compiler vectorises it).
fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Full rankings of the gallery for every query by exact cosine similarity (the float reference).
pub fn rank_exact(queries: &[Vec<f32>], gallery: &[Vec<f32>]) -> Vec<Vec<u32>> {
    let g: Vec<Vec<f32>> = gallery.iter().map(|v| normalised(v)).collect();
    queries
        .par_iter()
        .map(|q| {
            let q = normalised(q);
            let scores: Vec<f32> = g.iter().map(|t| dot_f32(&q, t)).collect();
            sorted_ranking(&scores)
        })
        .collect()
}

/// Full rankings of a flash table's entries for every query, scored exactly as
/// [`ceusp_edge::search::top_k`] scores them (integer dot product × both scales).
pub fn rank_table(table: &[u8], queries: &[Vec<f32>]) -> Result<Vec<Vec<u32>>, EvalError> {
    let view = TableView::parse(table)?;
    queries
        .par_iter()
        .map(|q| {
            let (codes, scale) = query_code(&view, q)?;
            let scores: Vec<f32> = view
                .iter()
                .map(|e| dot_i8(&codes, e.codes).unwrap_or(0) as f32 * e.scale * scale)
                .collect();
            Ok(sorted_ranking(&scores))
        })
        .collect()
}

/// Bytes per tile of a table image (entry record plus its share of header and params).
pub fn bytes_per_tile(table: &[u8]) -> Result<(usize, f64), EvalError> {
    let view = TableView::parse(table)?;
    let stride = ceusp_edge::table::format::entry_stride(view.code_len());
    Ok((stride, table.len() as f64 / view.len() as f64))
}

/// The codec stored in a table image.
pub fn table_codec(table: &[u8]) -> Result<Codec, EvalError> {
    Ok(TableView::parse(table)?.meta().codec)
}

/// What one query's ranking gave.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct QueryOutcome {
    /// Gallery index of the top-1 tile.
    pub top1: u32,
    /// 0-based rank of the first tile of the right location (`None`: not in the gallery).
    pub first_good_rank: Option<u32>,
    /// Distance from the query's true position to the top-1 tile's, metres.
    pub error_m: f64,
}

/// Recall@1 and SDM@1 of the queries at one flight height.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct HeightScores {
    /// Height, metres.
    pub height_m: u32,
    /// Queries at that height.
    pub queries: usize,
    /// Recall@1.
    pub recall1: f64,
    /// SDM@1.
    pub sdm1: f64,
}

/// Ranks kept for Recall@K (enough for Recall@top1% of galleries up to 102 400 tiles).
const RECALL_RANKS: usize = 1024;

/// The DenseUAV metrics of one configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Scores {
    /// Configuration name.
    pub name: String,
    /// Queries scored.
    pub queries: usize,
    /// Gallery size.
    pub gallery: usize,
    /// (K, Recall@K) for K = 1, 5, 10.
    pub recall: Vec<(usize, f64)>,
    /// Recall@K for K = 1..=20 (the report's curve).
    pub recall_curve: Vec<f64>,
    /// Recall@top1%, `None` past the ranks kept.
    pub recall_top1pct: Option<f64>,
    /// Mean average precision.
    pub ap: f64,
    /// (K, SDM@K) for K in `SDM_KS`.
    pub sdm: Vec<(usize, f64)>,
    /// (metres, MA@m): share of queries whose top-1 tile is within m.
    pub ma: Vec<(f64, f64)>,
    /// Mean top-1 error, metres.
    pub mean_error_m: f64,
    /// Median top-1 error, metres.
    pub median_error_m: f64,
    /// 95th-percentile top-1 error, metres.
    pub p95_error_m: f64,
    /// R@1 and SDM@1 per flight height.
    pub per_height: Vec<HeightScores>,
    /// Per-query outcomes (in query order).
    #[serde(skip)]
    pub outcomes: Vec<QueryOutcome>,
}

impl Scores {
    /// Recall@1.
    pub fn r1(&self) -> f64 {
        self.recall.first().map_or(0.0, |r| r.1)
    }
    /// SDM@1.
    pub fn sdm1(&self) -> f64 {
        self.sdm.first().map_or(0.0, |s| s.1)
    }
    /// Share of queries whose top-1 tile equals `other`'s.
    pub fn top1_agreement(&self, other: &Scores) -> f64 {
        let n = self.outcomes.len().min(other.outcomes.len());
        if n == 0 {
            return 0.0;
        }
        let same = self
            .outcomes
            .iter()
            .zip(&other.outcomes)
            .filter(|(a, b)| a.top1 == b.top1)
            .count();
        same as f64 / n as f64
    }
}

/// Sorted-copy percentile (`q` in [0, 1]) of `v`; 0 for an empty slice.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((s.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    s[i]
}

fn evaluator_over(
    split: &Split,
    rankings: &[Vec<u32>],
    pick: impl Fn(usize) -> bool,
) -> (Evaluator<RECALL_RANKS>, Vec<QueryOutcome>) {
    let mut ev: Evaluator<RECALL_RANKS> = Evaluator::new(split.gallery.len());
    let mut outcomes = Vec::new();
    for (qi, ranking) in rankings.iter().enumerate() {
        if !pick(qi) {
            continue;
        }
        let q = &split.queries[qi];
        let out = ev.add_query(
            ranking,
            |g| split.gallery[g as usize].location == q.location,
            |_| false,
            q.position,
            |g| split.gallery[g as usize].position,
        );
        let top1 = ranking.first().copied().unwrap_or(0);
        outcomes.push(QueryOutcome {
            top1,
            first_good_rank: out.first_good_rank.map(|r| r as u32),
            error_m: split
                .gallery
                .get(top1 as usize)
                .map_or(f64::NAN, |g| haversine_m(q.position, g.position)),
        });
    }
    (ev, outcomes)
}

/// Scores full rankings (one per query of `split`, indices into `split.gallery`).
pub fn score(name: &str, split: &Split, rankings: &[Vec<u32>]) -> Scores {
    let (ev, outcomes) = evaluator_over(split, rankings, |_| true);
    let s = ev.summary();
    let errors: Vec<f64> = outcomes.iter().map(|o| o.error_m).collect();
    let mut heights: Vec<u32> = split.queries.iter().filter_map(|q| q.height_m).collect();
    heights.sort_unstable();
    heights.dedup();
    let per_height = heights
        .into_iter()
        .map(|h| {
            let (ev, outs) =
                evaluator_over(split, rankings, |qi| split.queries[qi].height_m == Some(h));
            let s = ev.summary();
            HeightScores {
                height_m: h,
                queries: outs.len(),
                recall1: s.recall_at(1).unwrap_or(0.0),
                sdm1: s.sdm_at(1).unwrap_or(0.0),
            }
        })
        .collect();
    Scores {
        name: name.to_owned(),
        queries: s.queries() as usize,
        gallery: split.gallery.len(),
        recall: [1, 5, 10]
            .iter()
            .map(|&k| (k, s.recall_at(k).unwrap_or(0.0)))
            .collect(),
        recall_curve: (1..=20).map(|k| s.recall_at(k).unwrap_or(0.0)).collect(),
        recall_top1pct: s.recall_at_top1_percent(),
        ap: s.ap(),
        sdm: SDM_KS
            .iter()
            .map(|&k| (k, s.sdm_at(k).unwrap_or(0.0)))
            .collect(),
        ma: MA_THRESHOLDS_M
            .iter()
            .map(|&m| (m, s.ma_at(m).unwrap_or(0.0)))
            .collect(),
        mean_error_m: s.mean_top1_error_m(),
        median_error_m: percentile(&errors, 0.5),
        p95_error_m: percentile(&errors, 0.95),
        per_height,
        outcomes,
    }
}

/// Cosine between `a[i]` and `b[i]` after subtracting `a`'s mean descriptor from both
/// (plain cosine of CEUSP descriptors is ≈ 1 everywhere; centring shows the real change).
pub fn centred_cosines(a: &[Vec<f32>], b: &[Vec<f32>]) -> Vec<f64> {
    let Some(first) = a.first() else {
        return Vec::new();
    };
    let mut mean = vec![0.0f64; first.len()];
    for v in a {
        for (m, x) in mean.iter_mut().zip(v) {
            *m += *x as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= a.len() as f64);
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
            for ((xi, yi), m) in x.iter().zip(y).zip(&mean) {
                let (p, q) = (*xi as f64 - m, *yi as f64 - m);
                xy += p * q;
                xx += p * p;
                yy += q * q;
            }
            if xx > 0.0 && yy > 0.0 {
                xy / (xx * yy).sqrt()
            } else {
                0.0
            }
        })
        .collect()
}

/// Int8 code of a descriptor as codec 1 stores it (for callers without a table at hand).
pub fn int8_code(descriptor: &[f32]) -> Result<(Vec<i8>, f32), EvalError> {
    let mut codes = vec![0i8; descriptor.len()];
    let scale = quantize_into(descriptor, &mut codes).map_err(TableError::from)?;
    Ok((codes, scale))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codec_names_round_trip() {
        for c in [
            TableCodec::Int8,
            TableCodec::Pca {
                dims: 64,
                whiten: false,
            },
            TableCodec::Pca {
                dims: 32,
                whiten: true,
            },
        ] {
            assert_eq!(TableCodec::parse(&c.name()), Ok(c));
        }
        assert!(TableCodec::parse("pca0").is_err());
        assert!(TableCodec::parse("pq8").is_err());
    }

    #[test]
    fn ranking_ties_go_to_the_lower_index() {
        assert_eq!(sorted_ranking(&[0.5, 0.9, 0.5, f32::NAN]), [3, 1, 0, 2]);
        let a = [1.0f32; 19];
        assert!((dot_f32(&a, &a) - 19.0).abs() < 1e-6);
    }

    #[test]
    fn percentiles() {
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 0.5), 2.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }
}
