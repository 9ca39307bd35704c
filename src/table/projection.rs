//! The learned projection of codec 2 ([`Codec::PcaInt8`](super::Codec::PcaInt8)), read
//! zero-copy from the codec-parameter section.
//!
//! A 2560-byte Int8 code per tile is too big for a board's flash (a few hundred tiles
//! fill a megabyte); projecting the normalised descriptor onto its top `K` principal
//! directions first keeps most of the ranking information in `K` bytes (`K = 64`: 64
//! bytes per tile). The projection matrix is stored once per table, int8 with one scale
//! per row.

use core::fmt;

use super::format::{self, read_u32};
use super::{Codec, TableError};
use crate::descriptor::{l2_normalize, norm, DescriptorError};

/// Input components normalised per pass of [`Projection::project`] (a stack buffer).
const CHUNK: usize = 64;

/// A validated, borrowed view of a PcaInt8 codec-parameter section.
///
/// Layout (little-endian, `K = output_dim`, `D = input_dim`): `f32 row_scale[K]`,
/// `f32 offset[K]`, `i8 weight[K][D]` row-major, zero padding to a multiple of 4 bytes.
/// For a descriptor `x` with `u = x/‖x‖`:
/// `y_k = row_scale[k] · Σ_d weight[k][d]·u_d − offset[k]`, and the code is the Int8
/// quantization of `y/‖y‖`.
#[derive(Clone, Copy)]
pub struct Projection<'a> {
    input_dim: usize,
    output_dim: usize,
    bytes: &'a [u8],
}

impl fmt::Debug for Projection<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Projection")
            .field("input_dim", &self.input_dim)
            .field("output_dim", &self.output_dim)
            .field("params_len", &self.bytes.len())
            .finish()
    }
}

impl<'a> Projection<'a> {
    /// Checks `params` as the PcaInt8 parameters of a `input_dim → output_dim` projection.
    ///
    /// Errors: dimensions outside `1 ≤ output_dim ≤ input_dim ≤ MAX_DIM`
    /// (`BadField(DescriptorDim | CodeLen)`), a section size that overflows
    /// (`SizeOverflow`), the wrong length or non-zero padding (`BadField(CodecParams)`),
    /// a row scale that is negative or not finite or an offset that is not finite
    /// (`BadCodecParam { row }`).
    pub fn new(params: &'a [u8], input_dim: usize, output_dim: usize) -> Result<Self, TableError> {
        if input_dim == 0 || input_dim > crate::descriptor::MAX_DIM {
            return Err(TableError::BadField(super::Field::DescriptorDim));
        }
        format::check_code_len(Codec::PcaInt8, input_dim, output_dim)?;
        let len = format::params_len(Codec::PcaInt8, input_dim, output_dim)
            .ok_or(TableError::SizeOverflow)?;
        if params.len() != len {
            return Err(TableError::BadField(super::Field::CodecParams));
        }
        let p = Projection {
            input_dim,
            output_dim,
            bytes: params,
        };
        for k in 0..output_dim {
            let (s, o) = (p.scale_at(k), p.offset_at(k));
            if !s.is_finite() || s < 0.0 || !o.is_finite() {
                return Err(TableError::BadCodecParam { row: k as u32 });
            }
        }
        let padding_start = 8 * output_dim + output_dim * input_dim;
        if params[padding_start..].iter().any(|&b| b != 0) {
            return Err(TableError::BadField(super::Field::CodecParams));
        }
        Ok(p)
    }

    /// For bytes that [`Projection::new`] accepted with these dimensions. (Were they
    /// not, `project` still cannot panic: it fails with `BadDimension`.)
    pub(crate) fn from_validated(bytes: &'a [u8], input_dim: usize, output_dim: usize) -> Self {
        Projection {
            input_dim,
            output_dim,
            bytes,
        }
    }

    /// Components of the descriptor it takes (`D`).
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Components of the projected vector, and bytes of the code (`K`).
    pub fn output_dim(&self) -> usize {
        self.output_dim
    }

    /// The raw parameter section (`8·K + round_up_4(K·D)` bytes).
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The dequantization scale of weight row `k`.
    pub fn row_scale(&self, k: usize) -> Option<f32> {
        (k < self.output_dim).then(|| self.scale_at(k))
    }

    /// The offset (`W·μ`) subtracted from output `k`.
    pub fn offset(&self, k: usize) -> Option<f32> {
        (k < self.output_dim).then(|| self.offset_at(k))
    }

    /// The `D` int8 weights of row `k`.
    pub fn weights(&self, k: usize) -> Option<&'a [i8]> {
        if k >= self.output_dim {
            return None;
        }
        let start = 8 * self.output_dim + k * self.input_dim;
        let row = self.bytes.get(start..start + self.input_dim)?;
        Some(bytemuck::cast_slice(row))
    }

    fn scale_at(&self, k: usize) -> f32 {
        f32::from_bits(read_u32(self.bytes, 4 * k))
    }

    fn offset_at(&self, k: usize) -> f32 {
        f32::from_bits(read_u32(self.bytes, 4 * (self.output_dim + k)))
    }

    /// Projects a raw descriptor (normalised on the fly, nothing allocated) and writes
    /// the L2-normalised projected vector into `out` (`output_dim` components).
    ///
    /// Evaluation order (what the table builder uses for tile codes as well):
    /// `n = ‖x‖` accumulated in `f64`; `u_d = f32(x_d / n)` (in `f64`); per row, the
    /// `f32` sum `Σ_d f32(weight[k][d])·u_d` in order `d = 0, 1, …`; then
    /// `y_k = row_scale[k]·sum − offset[k]` in `f32`, and `y` normalised as
    /// [`l2_normalize`] does.
    ///
    /// Errors: wrong input or output length (`DimensionMismatch`), a NaN/∞ component
    /// or an overflowing result (`NonFinite`), an all-zero descriptor or a projection
    /// that is exactly zero (`ZeroNorm`).
    pub fn project(&self, descriptor: &[f32], out: &mut [f32]) -> Result<(), DescriptorError> {
        let (d, k_out) = (self.input_dim, self.output_dim);
        if descriptor.len() != d {
            return Err(DescriptorError::DimensionMismatch {
                expected: d,
                found: descriptor.len(),
            });
        }
        if out.len() != k_out {
            return Err(DescriptorError::DimensionMismatch {
                expected: k_out,
                found: out.len(),
            });
        }
        if descriptor.iter().any(|x| !x.is_finite()) {
            return Err(DescriptorError::NonFinite);
        }
        let n = norm(descriptor);
        if n == 0.0 || !n.is_finite() {
            return Err(DescriptorError::ZeroNorm);
        }
        let Some(weights) = self.bytes.get(8 * k_out..8 * k_out + k_out * d) else {
            return Err(DescriptorError::BadDimension(d));
        };
        let weights: &[i8] = bytemuck::cast_slice(weights);
        out.fill(0.0);
        let mut u = [0.0f32; CHUNK];
        for (c, xs) in descriptor.chunks(CHUNK).enumerate() {
            let start = c * CHUNK;
            for (ui, &x) in u.iter_mut().zip(xs) {
                *ui = (x as f64 / n) as f32;
            }
            let u = &u[..xs.len()];
            for (acc, row) in out.iter_mut().zip(weights.chunks_exact(d)) {
                let mut a = *acc;
                for (&w, &v) in row[start..start + xs.len()].iter().zip(u) {
                    a += w as f32 * v;
                }
                *acc = a;
            }
        }
        for (k, y) in out.iter_mut().enumerate() {
            *y = self.scale_at(k) * *y - self.offset_at(k);
        }
        l2_normalize(out)
    }
}

/// Projects and quantizes `descriptor` into `codes` (`output_dim` long), using `work`
/// (`output_dim` long) for the projected vector; returns the code's scale. The one
/// encoder behind tile codes (`TableBuilder`) and query codes (`prepare_query`).
pub(crate) fn encode(
    p: &Projection<'_>,
    descriptor: &[f32],
    work: &mut [f32],
    codes: &mut [i8],
) -> Result<f32, DescriptorError> {
    p.project(descriptor, work)?;
    crate::descriptor::quantize_into(work, codes)
}
