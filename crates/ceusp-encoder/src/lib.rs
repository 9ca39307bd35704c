//! The CEUSP encoder of ceusp-edge: an ONNX model run by tract-onnx, turning images
//! into descriptors.
//!
//! The model is loaded, checked against the input contract (`N×3×S×S` `f32`, output
//! `N×D`), optimised once for a batch of one, and kept; a second plan for a fixed batch
//! is built on first use of [`Encoder::encode_batch`] (gallery building).
//!
//! Optimising runs tract's own passes plus ours ([`rewrite`]): layout rewrites that
//! change no arithmetic, and kernels of our own registered as tract ops, vectorised for
//! the CPU found at run time: the depthwise convolution ([`depthwise`]), the 1×1
//! convolution, quantized with its requantization fused or float ([`pointwise`]), the
//! stem's full convolution over three channels ([`direct`]), the broadcast product
//! ([`broadcast`]), the int8 activation quantizer ([`quantize`]), the int8 GELU
//! lookup table ([`lut`]) and, where tract's own int8 matmul runs, the clamp and the
//! per-channel requantization on its i32 output ([`clamp`], [`scale`]).
//!
//! ```no_run
//! use ceusp_encoder::{Encoder, InputContract};
//! let enc = Encoder::load("models/bundled/ceusp_edge_int8.onnx".as_ref(), InputContract::new(160))?;
//! let descriptor = enc.encode_path("frame.jpg".as_ref())?;   // 2560 components
//! # Ok::<(), ceusp_encoder::EncoderError>(())
//! ```
// Denied except in the native kernels, which call their AVX-512 / AVX2 builds after
// run-time feature detection (`depthwise::kernel`, `pointwise::kernel`, `quantize`, `lut`).
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod broadcast;
pub mod clamp;
pub mod depthwise;
pub mod direct;
mod lanes;
pub mod lut;
pub mod marks;
pub mod pointwise;
pub mod preprocess;
// Calls its AVX-512 / AVX2 variants after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod quantize;
pub mod rewrite;
pub mod scale;

pub use rewrite::{Applied, Rewrites};

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::DynamicImage;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::GenericFactoid;

use ceusp_edge::ErrorKind;

/// What the model expects: the square input side and the descriptor length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InputContract {
    /// Input side S (the model card's `input.size`).
    pub size: u32,
    /// Descriptor components D (CEUSP: 2560).
    pub descriptor_dim: usize,
    /// Images per run of the batch plan.
    pub batch: usize,
}

impl InputContract {
    /// A CEUSP model at `size`×`size` (2560-d output, batch plan of 8).
    pub const fn new(size: u32) -> Self {
        InputContract {
            size,
            descriptor_dim: ceusp_edge::descriptor::CEUSP_DIM,
            batch: 8,
        }
    }
}

impl InputContract {
    /// The contract a model file declares: its input's square side (`N×3×S×S`), its
    /// output's length D when declared (`N×D`; else CEUSP's 2560: baselines such as an
    /// ImageNet GAP embedding have other lengths) and a batch plan of 8. Fails with
    /// [`EncoderError::InputShape`] when the side is not declared as a number.
    pub fn from_onnx(path: &Path) -> Result<Self, EncoderError> {
        if !path.is_file() {
            return Err(EncoderError::MissingFile(path.to_path_buf()));
        }
        let model_err = |e: TractError| EncoderError::Model {
            path: path.to_path_buf(),
            message: chain(e),
        };
        let model = tract_onnx::onnx().model_for_path(path).map_err(model_err)?;
        let fact = model.input_fact(0).map_err(model_err)?.clone();
        let dims: Vec<Option<i64>> = fact
            .shape
            .dims()
            .map(|d| match d {
                GenericFactoid::Only(dim) => dim.to_i64().ok(),
                GenericFactoid::Any => None,
            })
            .collect();
        // The output length: declared in the graph, or found by typing it at batch 1.
        let side = match dims.as_slice() {
            [_, Some(3), Some(h), _] => *h as usize,
            _ => 0,
        };
        let output_dim = model
            .clone()
            .with_input_fact(0, f32::fact([1, 3, side, side]).into())
            .and_then(|m| m.into_typed())
            .ok()
            .and_then(|m| {
                let fact = m.output_fact(0).ok()?;
                match fact.shape.as_concrete()? {
                    [1, d] => Some(*d as i64),
                    _ => None,
                }
            })
            .filter(|d| (1..=1 << 16).contains(d));
        match dims.as_slice() {
            [_, Some(3), Some(h), Some(w)] if h == w && *h > 0 && *h <= 4096 => Ok(InputContract {
                descriptor_dim: output_dim
                    .map_or(ceusp_edge::descriptor::CEUSP_DIM, |d| d as usize),
                ..InputContract::new(*h as u32)
            }),
            _ => Err(EncoderError::InputShape {
                expected: "N×3×S×S f32 with a declared S".into(),
                found: format!("{fact:?}"),
            }),
        }
    }
}

/// Why the encoder could not load or run.
#[derive(Debug)]
#[non_exhaustive]
pub enum EncoderError {
    /// The model or image file does not exist.
    MissingFile(PathBuf),
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The image is truncated or corrupt.
    BadImage {
        /// The file, when known.
        path: Option<PathBuf>,
        /// The decoder's message.
        message: String,
    },
    /// The image format is not supported.
    UnsupportedImage(String),
    /// The image announces more pixels than [`preprocess::MAX_IMAGE_PIXELS`] (refused
    /// from its header, before decoding: a decompression bomb costs nothing).
    ImageTooLarge {
        /// The file, when known.
        path: Option<PathBuf>,
        /// Announced width, pixels.
        width: u64,
        /// Announced height, pixels.
        height: u64,
        /// The cap, pixels.
        limit: u64,
    },
    /// The frame has nothing to match: too small, or flat ([`preprocess::check_content`]).
    NoContent {
        /// The file, when known.
        path: Option<PathBuf>,
        /// What is missing.
        reason: String,
    },
    /// tract rejected the model (unsupported operator, malformed graph, …).
    Model {
        /// The model file.
        path: PathBuf,
        /// tract's message chain.
        message: String,
    },
    /// The model's input shape is not `N×3×S×S` for the contract's S.
    InputShape {
        /// What the contract expects.
        expected: String,
        /// What the model declares.
        found: String,
    },
    /// The model's output is not `N×D` for the contract's D.
    OutputShape {
        /// What the contract expects.
        expected: String,
        /// What the model produces.
        found: String,
    },
    /// Running the model failed.
    Run(String),
    /// tract's codegen passes are not the ones the graph rewrites are placed among (another
    /// tract version); [`Rewrites::NONE`] loads without them.
    TractPasses(rewrite::PassListMismatch),
    /// The frame could not be rectified from its pose.
    Rectify {
        /// The frame, when known.
        path: Option<PathBuf>,
        /// Why.
        error: ceusp_edge::rectify::RectifyError,
    },
}

impl EncoderError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            EncoderError::MissingFile(path.to_path_buf())
        } else {
            EncoderError::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    }

    fn from_image(e: image::ImageError) -> Self {
        match e {
            image::ImageError::Unsupported(u) => EncoderError::UnsupportedImage(u.to_string()),
            other => EncoderError::BadImage {
                path: None,
                message: other.to_string(),
            },
        }
    }

    /// The same error naming the file it came from (for errors of in-memory steps, such
    /// as [`preprocess::rectified`], raised while working through files).
    pub fn with_path(self, p: &Path) -> Self {
        match self {
            EncoderError::BadImage { message, .. } => EncoderError::BadImage {
                path: Some(p.to_path_buf()),
                message,
            },
            EncoderError::Rectify { error, .. } => EncoderError::Rectify {
                path: Some(p.to_path_buf()),
                error,
            },
            EncoderError::ImageTooLarge {
                width,
                height,
                limit,
                ..
            } => EncoderError::ImageTooLarge {
                path: Some(p.to_path_buf()),
                width,
                height,
                limit,
            },
            EncoderError::NoContent { reason, .. } => EncoderError::NoContent {
                path: Some(p.to_path_buf()),
                reason,
            },
            e => e,
        }
    }
}

impl fmt::Display for EncoderError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncoderError::MissingFile(p) => write!(f, "{}: file not found", p.display()),
            EncoderError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            EncoderError::BadImage {
                path: Some(p),
                message,
            } => write!(f, "{}: corrupt image: {message}", p.display()),
            EncoderError::BadImage {
                path: None,
                message,
            } => write!(f, "corrupt image: {message}"),
            EncoderError::UnsupportedImage(m) => write!(f, "unsupported image: {m}"),
            EncoderError::ImageTooLarge {
                path,
                width,
                height,
                limit,
            } => write!(
                f,
                "{}image too large ({width}×{height} > {limit} pixels)",
                path.as_ref()
                    .map(|p| format!("{}: ", p.display()))
                    .unwrap_or_default()
            ),
            EncoderError::NoContent { path, reason } => write!(
                f,
                "{}no content: {reason}",
                path.as_ref()
                    .map(|p| format!("{}: ", p.display()))
                    .unwrap_or_default()
            ),
            EncoderError::Model { path, message } => {
                write!(f, "{}: model rejected by tract: {message}", path.display())
            }
            EncoderError::InputShape { expected, found } => {
                write!(f, "model input is {found}, the contract expects {expected}")
            }
            EncoderError::OutputShape { expected, found } => {
                write!(
                    f,
                    "model output is {found}, the contract expects {expected}"
                )
            }
            EncoderError::Run(m) => write!(f, "encoder run failed: {m}"),
            EncoderError::TractPasses(m) => write!(f, "cannot rewrite the model: {m}"),
            EncoderError::Rectify {
                path: Some(p),
                error,
            } => write!(f, "{}: cannot rectify: {error}", p.display()),
            EncoderError::Rectify { path: None, error } => write!(f, "cannot rectify: {error}"),
        }
    }
}

impl std::error::Error for EncoderError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            EncoderError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl ceusp_edge::Error for EncoderError {
    fn kind(&self) -> ErrorKind {
        match self {
            EncoderError::MissingFile(_) => ErrorKind::InvalidInput,
            EncoderError::Io { .. } | EncoderError::Run(_) => ErrorKind::Other,
            EncoderError::BadImage { .. } => ErrorKind::Corrupt,
            EncoderError::ImageTooLarge { .. } => ErrorKind::Capacity,
            EncoderError::NoContent { .. } => ErrorKind::InvalidInput,
            EncoderError::UnsupportedImage(_) | EncoderError::Model { .. } => {
                ErrorKind::Unsupported
            }
            EncoderError::TractPasses(_) => ErrorKind::Unsupported,
            EncoderError::InputShape { .. } | EncoderError::OutputShape { .. } => {
                ErrorKind::DimensionMismatch
            }
            EncoderError::Rectify { error, .. } => ceusp_edge::Error::kind(error),
        }
    }
}

type Plan = std::sync::Arc<TypedRunnableModel>;

/// One node of the optimised plan and its time ([`Encoder::profile_nodes`]).
#[derive(Clone, Debug)]
pub struct NodeTime {
    /// The node's id in the plan (what [`marks`] report).
    pub id: usize,
    /// The node's name (from the ONNX graph, with tract's suffixes).
    pub name: String,
    /// The operator, e.g. `OptMatMul`, `DepthWiseConv`.
    pub op: String,
    /// Its first output's type and shape.
    pub shape: String,
    /// tract's description of the operator (matmul geometry and kernel, …).
    pub info: String,
    /// Mean milliseconds per image.
    pub ms: f64,
}

/// A loaded, optimised encoder.
pub struct Encoder {
    path: PathBuf,
    contract: InputContract,
    rewrites: Rewrites,
    applied: Applied,
    single: Plan,
    batched: OnceLock<Result<Plan, String>>,
}

fn chain(e: TractError) -> String {
    format!("{e:#}")
}

/// The tract ISA edit applied on x86-64 before the first model is loaded, unless the
/// environment sets `TRACT_CPU_ISA` itself: no AMX int8 kernels.
///
/// tract 0.23.10's Intel AMX int8 matmul kernel (`avx512amx_mmm_i32_16x16`, picked on
/// Sapphire Rapids and later for the int8 model's QLinearConv/MatMul) segfaults
/// intermittently on a `tileloaddt1` of its packed operand — about once per 20,000 int8
/// images here (2 of 3 full `ceusp report` runs; caught under gdb). The AVX-512 VNNI
/// kernels are used instead; the int8 descriptors are the same integers either way.
pub const TRACT_ISA_EDIT: &str = "-amx-int8";

fn avoid_faulty_kernels() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // x86-64 only: tract rejects (panics on) a token of another architecture.
        if cfg!(target_arch = "x86_64") && std::env::var_os("TRACT_CPU_ISA").is_none() {
            tract_onnx::prelude::tract_linalg::knobs::TRACT_CPU_ISA
                .set(Some(TRACT_ISA_EDIT.to_string()));
        }
    });
}

/// The instruction-set features tract's kernels are chosen from (after
/// [`TRACT_ISA_EDIT`]), e.g. `x86_64+avx+avx2+fma+…`: what `ceusp report` records.
pub fn kernel_isa() -> String {
    avoid_faulty_kernels();
    format!("{:?}", tract_onnx::prelude::tract_linalg::isa::native())
}

impl Encoder {
    /// Loads `path`, checks it against `contract`, optimises it for one image.
    pub fn load(path: &Path, contract: InputContract) -> Result<Self, EncoderError> {
        Self::load_with(path, contract, Rewrites::ALL)
    }

    /// [`Encoder::load`] with a choice of graph rewrites (to measure what they buy).
    pub fn load_with(
        path: &Path,
        contract: InputContract,
        rewrites: Rewrites,
    ) -> Result<Self, EncoderError> {
        avoid_faulty_kernels();
        if !path.is_file() {
            return Err(EncoderError::MissingFile(path.to_path_buf()));
        }
        let (single, applied) = Self::plan(path, contract, rewrites, 1)?;
        Ok(Encoder {
            path: path.to_path_buf(),
            contract,
            rewrites,
            applied,
            single,
            batched: OnceLock::new(),
        })
    }

    fn plan(
        path: &Path,
        c: InputContract,
        rewrites: Rewrites,
        batch: usize,
    ) -> Result<(Plan, Applied), EncoderError> {
        let model_err = |e: TractError| EncoderError::Model {
            path: path.to_path_buf(),
            message: chain(e),
        };
        // Shape annotations of intermediate values (written by onnxruntime's quantization
        // pre-processing with a symbolic batch) would clash with the fixed batch set below.
        let mut model = tract_onnx::onnx()
            .with_ignore_value_info(true)
            .model_for_path(path)
            .map_err(model_err)?;
        let s = c.size as usize;
        let expected = format!("N×3×{s}×{s} f32");
        let declared = model.input_fact(0).map_err(model_err)?.clone();
        let fits = match declared.shape.dims().collect::<Vec<_>>().as_slice() {
            // Unknown or symbolic dims are accepted here; the optimiser checks them below.
            [_, ch, h, w] => [ch, h, w].iter().zip([3, s, s]).all(|(d, want)| match d {
                GenericFactoid::Only(dim) => dim.to_i64().map(|v| v == want as i64).unwrap_or(true),
                GenericFactoid::Any => true,
            }),
            _ => false,
        };
        if !fits {
            return Err(EncoderError::InputShape {
                expected,
                found: format!("{declared:?}"),
            });
        }
        model
            .set_input_fact(0, f32::fact([batch, 3, s, s]).into())
            .map_err(model_err)?;
        let typed = model.into_typed().map_err(model_err)?;
        let (typed, applied) = rewrite::into_optimized(typed, rewrites).map_err(|e| {
            e.downcast()
                .map_or_else(model_err, EncoderError::TractPasses)
        })?;
        let out = typed.output_fact(0).map_err(model_err)?;
        let dims: Vec<Option<i64>> = out.shape.iter().map(|d| d.to_i64().ok()).collect();
        if dims != [Some(batch as i64), Some(c.descriptor_dim as i64)] {
            return Err(EncoderError::OutputShape {
                expected: format!("{batch}×{}", c.descriptor_dim),
                found: format!("{:?}", out.shape),
            });
        }
        Ok((typed.into_runnable().map_err(model_err)?, applied))
    }

    /// What our graph rewrites changed in the single-image plan.
    pub fn rewrites_applied(&self) -> Applied {
        self.applied
    }

    /// The matrix-multiply kernels tract chose for the single-image plan, with how many
    /// operators use each (e.g. `avx512_mmm_f32_16x12`, `arm64simd_mmm_i32_8x8`): what
    /// the int8 model actually runs on a given CPU.
    pub fn matmul_kernels(&self) -> Vec<(String, usize)> {
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        for node in self.single.model().nodes() {
            let Ok(info) = node.op.info() else { continue };
            let mut seen = std::collections::BTreeSet::new();
            for line in info.iter().filter(|l| l.starts_with("Mult")) {
                for token in line.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')) {
                    if token.contains("mmm") || token.contains("mmv") {
                        seen.insert(token.to_string());
                    }
                }
            }
            for k in seen {
                *counts.entry(k).or_default() += 1;
            }
        }
        counts.into_iter().collect()
    }

    /// Where one image's time goes: for each operator type of the optimised single-image
    /// plan, how many nodes it has and its mean milliseconds per image over `runs` runs
    /// (after one warm-up), slowest first. For finding the int8 path's costs.
    pub fn profile_ops(
        &self,
        pixels: &[u8],
        runs: usize,
    ) -> Result<Vec<(String, usize, f64)>, EncoderError> {
        let mut totals = std::collections::BTreeMap::<String, (usize, f64)>::new();
        for node in self.profile_nodes(pixels, runs)? {
            let e = totals.entry(node.op).or_default();
            e.0 += 1;
            e.1 += node.ms;
        }
        let mut out: Vec<(String, usize, f64)> =
            totals.into_iter().map(|(k, (n, ms))| (k, n, ms)).collect();
        out.sort_by(|a, b| b.2.total_cmp(&a.2));
        Ok(out)
    }

    /// [`Encoder::profile_ops`] node by node, in plan order: each node's name, operator,
    /// output shape, tract's description (e.g. the matmul geometry and kernel) and mean
    /// milliseconds per image.
    pub fn profile_nodes(&self, pixels: &[u8], runs: usize) -> Result<Vec<NodeTime>, EncoderError> {
        self.node_by_node(pixels, runs, false)
    }

    /// [`Encoder::profile_nodes`], each node of the timed runs bracketed by [`marks`], so
    /// that an instruction counter outside the process (QEMU's plugin) can attribute its
    /// counts to nodes.
    pub fn profile_nodes_marked(
        &self,
        pixels: &[u8],
        runs: usize,
    ) -> Result<Vec<NodeTime>, EncoderError> {
        self.node_by_node(pixels, runs, true)
    }

    fn node_by_node(
        &self,
        pixels: &[u8],
        runs: usize,
        marked: bool,
    ) -> Result<Vec<NodeTime>, EncoderError> {
        use tract_onnx::tract_core::internal::SimpleState;
        let s = self.contract.size;
        let rgb = self.rgb_image(pixels)?;
        let mut input = Vec::new();
        preprocess::push_tensor(&rgb, &mut input);
        let run_err = |e: TractError| EncoderError::Run(chain(e));
        let tensor =
            Tensor::from_shape(&[1, 3, s as usize, s as usize], &input).map_err(run_err)?;
        let mut state = SimpleState::new(&self.single).map_err(run_err)?;
        let mut ms = vec![0.0f64; self.single.model().nodes().len()];
        let mut ran = vec![false; ms.len()];
        for run in 0..=runs.max(1) {
            let timed = run > 0;
            state
                .run_plan_with_eval(
                    tvec!(tensor.clone().into()),
                    |ctx, op_state, node, inputs| {
                        if marked && timed {
                            marks::mark(node.id, false);
                        }
                        let t = std::time::Instant::now();
                        let out = tract_onnx::tract_core::plan::eval(ctx, op_state, node, inputs);
                        if timed {
                            ms[node.id] += t.elapsed().as_secs_f64() * 1e3;
                            ran[node.id] = true;
                        }
                        if marked && timed {
                            marks::mark(node.id, true);
                        }
                        out
                    },
                )
                .map_err(run_err)?;
        }
        let runs = runs.max(1) as f64;
        Ok(self
            .single
            .model()
            .nodes()
            .iter()
            .filter(|n| ran[n.id])
            .map(|n| NodeTime {
                id: n.id,
                name: n.name.clone(),
                op: n.op.name().to_string(),
                shape: n
                    .outputs
                    .first()
                    .map(|o| format!("{:?}", o.fact))
                    .unwrap_or_default(),
                info: n.op.info().map(|v| v.join("; ")).unwrap_or_default(),
                ms: ms[n.id] / runs,
            })
            .collect())
    }

    /// The contract the encoder was loaded with.
    pub fn contract(&self) -> InputContract {
        self.contract
    }

    /// Descriptor of one decoded image.
    pub fn encode(&self, img: &DynamicImage) -> Result<Vec<f32>, EncoderError> {
        self.encode_one(&preprocess::rgb_resized(img, self.contract.size))
    }

    /// Descriptor of an image file.
    /// A frame without content (too small, flat) is [`EncoderError::NoContent`].
    pub fn encode_path(&self, path: &Path) -> Result<Vec<f32>, EncoderError> {
        self.encode(&preprocess::load_frame(path)?)
    }

    /// Descriptor of a posed frame, rectified to a north-up nadir view first
    /// ([`preprocess::rectified`]), with the rectification plan (for the drone position).
    pub fn encode_posed(
        &self,
        path: &Path,
        pose: &ceusp_edge::rectify::GimbalPose,
        camera: &str,
        options: preprocess::RectifyOptions,
    ) -> Result<(Vec<f32>, ceusp_edge::rectify::GroundView), EncoderError> {
        let img = preprocess::load_frame(path)?;
        let (rgb, view) =
            preprocess::rectified(&img, pose, camera, options).map_err(|e| e.with_path(path))?;
        let resized = preprocess::rgb_resized(&DynamicImage::ImageRgb8(rgb), self.contract.size);
        Ok((self.encode_one(&resized)?, view))
    }

    /// Descriptor of pixels already resized to S×S (row-major RGB, `3·S·S` bytes).
    pub fn encode_rgb8(&self, pixels: &[u8]) -> Result<Vec<f32>, EncoderError> {
        self.encode_one(&self.rgb_image(pixels)?)
    }

    /// `3·S·S` row-major RGB bytes as an image, or the typed size error.
    fn rgb_image(&self, pixels: &[u8]) -> Result<image::RgbImage, EncoderError> {
        let s = self.contract.size;
        image::RgbImage::from_raw(s, s, pixels.to_vec()).ok_or_else(|| EncoderError::InputShape {
            expected: format!("{} bytes ({s}×{s} RGB)", 3 * s * s),
            found: format!("{} bytes", pixels.len()),
        })
    }

    /// One S×S image through the single-image plan.
    fn encode_one(&self, rgb: &image::RgbImage) -> Result<Vec<f32>, EncoderError> {
        let mut input = Vec::new();
        preprocess::push_tensor(rgb, &mut input);
        let mut out = self.run(&self.single, input, 1)?;
        Ok(out.swap_remove(0))
    }

    /// Descriptors of many images, `contract.batch` per graph run (the last run is
    /// padded with blank images, whose outputs are dropped).
    pub fn encode_batch(&self, images: &[DynamicImage]) -> Result<Vec<Vec<f32>>, EncoderError> {
        let b = self.contract.batch.max(1);
        let plan = self
            .batched
            .get_or_init(|| {
                Self::plan(&self.path, self.contract, self.rewrites, b)
                    .map(|(plan, _)| plan)
                    .map_err(|e| e.to_string())
            })
            .as_ref()
            .map_err(|m| EncoderError::Run(m.clone()))?;
        let s = self.contract.size as usize;
        let mut out = Vec::with_capacity(images.len());
        for chunk in images.chunks(b) {
            let mut input = Vec::with_capacity(b * 3 * s * s);
            for img in chunk {
                preprocess::push_tensor(
                    &preprocess::rgb_resized(img, self.contract.size),
                    &mut input,
                );
            }
            input.resize(b * 3 * s * s, 0.0);
            let mut d = self.run(plan, input, b)?;
            d.truncate(chunk.len());
            out.extend(d);
        }
        Ok(out)
    }

    fn run(
        &self,
        plan: &Plan,
        input: Vec<f32>,
        batch: usize,
    ) -> Result<Vec<Vec<f32>>, EncoderError> {
        let s = self.contract.size as usize;
        let run_err = |e: TractError| EncoderError::Run(chain(e));
        let tensor = Tensor::from_shape(&[batch, 3, s, s], &input).map_err(run_err)?;
        let result = plan.run(tvec!(tensor.into())).map_err(run_err)?;
        let out = result[0].clone().into_tensor();
        let view = out.to_plain_array_view::<f32>().map_err(run_err)?;
        let d = self.contract.descriptor_dim;
        let flat: Vec<f32> = view.iter().copied().collect();
        if flat.len() != batch * d {
            return Err(EncoderError::OutputShape {
                expected: format!("{batch}×{d}"),
                found: format!("{:?}", out.shape()),
            });
        }
        Ok(flat.chunks(d).map(<[f32]>::to_vec).collect())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn amx_int8_kernels_are_left_out() {
        // x86-64 only: tract rejects (panics on) a token of another architecture.
        if cfg!(target_arch = "x86_64") && std::env::var_os("TRACT_CPU_ISA").is_none() {
            let isa = super::kernel_isa();
            println!("tract ISA: {isa}");
            assert!(!isa.contains("amx-int8"), "{isa}");
            assert!(
                isa.starts_with("x86_64") || !cfg!(target_arch = "x86_64"),
                "{isa}"
            );
        }
    }
}
