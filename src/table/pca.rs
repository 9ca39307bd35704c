//! Fitting the PcaInt8 projection on the host (feature `std`).
//!
//! [`PcaParams::fit`] learns the top principal directions of the L2-normalised
//! descriptors (typically the satellite tiles of the area, or a training set of the same
//! model) and stores them as the int8 codec parameters of [`Codec::PcaInt8`].
//!
//! Method: a deterministic subsample of at most [`PcaParams::MAX_FIT_SAMPLES`]
//! descriptors, each normalised, centred on their mean; the `D×D` covariance by blocked
//! rank-4 updates (`f32` per block of 256 samples, summed in `f64`); then a randomized
//! block subspace iteration (`K + 16` vectors, fixed seed, [`SUBSPACE_ITERS`] rounds of
//! multiply + modified Gram–Schmidt) and Rayleigh–Ritz with a cyclic Jacobi solver on the
//! small matrix. Single-threaded and bit-for-bit deterministic.

use std::vec::Vec;

use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
use rand_xoshiro::SplitMix64;

use super::{format, Codec, Projection, TableError};
use crate::descriptor::{l2_normalize, DescriptorError, MAX_DIM};

/// Subspace iteration rounds of [`PcaParams::fit`].
pub const SUBSPACE_ITERS: usize = 8;
/// Extra subspace vectors beyond `K` (oversampling).
const OVERSAMPLE: usize = 16;
/// Samples per `f32` accumulation block of the covariance.
const SAMPLE_BLOCK: usize = 256;
/// Covariance tile: rows × columns.
const TILE_I: usize = 32;
const TILE_J: usize = 256;

/// The PcaInt8 codec parameters: an int8 `K×D` projection with per-row scales and the
/// offsets that centre it, serialised exactly as the table stores them.
///
/// Built by [`PcaParams::fit`] or [`PcaParams::from_parts`]; consumed by
/// [`TableBuilder::with_pca`](super::TableBuilder::with_pca).
#[derive(Clone, PartialEq, Eq)]
pub struct PcaParams {
    input_dim: usize,
    output_dim: usize,
    bytes: Vec<u8>,
}

impl core::fmt::Debug for PcaParams {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PcaParams")
            .field("input_dim", &self.input_dim)
            .field("output_dim", &self.output_dim)
            .field("params_len", &self.bytes.len())
            .finish()
    }
}

impl PcaParams {
    /// At most this many descriptors are used by [`PcaParams::fit`] (an evenly spaced,
    /// deterministic subsample of larger inputs).
    pub const MAX_FIT_SAMPLES: usize = 8192;

    /// Fits a `D → out_dim` projection to `descriptors` (each of `D` components; any
    /// slice of `Vec<f32>`, `&[f32]` or arrays).
    ///
    /// Errors: fewer than 2 descriptors (`TooFewSamples`); `D` outside `1..=MAX_DIM`
    /// (`Descriptor(BadDimension)`); descriptors of different lengths
    /// (`DimensionMismatch`); `out_dim` of 0 or above `D` (`BadOutputDim`); a NaN/∞
    /// component or an all-zero descriptor (`Descriptor(NonFinite | ZeroNorm)`).
    pub fn fit<S: AsRef<[f32]>>(descriptors: &[S], out_dim: usize) -> Result<Self, TableError> {
        let n = descriptors.len();
        if n < 2 {
            return Err(TableError::TooFewSamples {
                needed: 2,
                found: n,
            });
        }
        let d = descriptors[0].as_ref().len();
        if d == 0 || d > MAX_DIM {
            return Err(DescriptorError::BadDimension(d).into());
        }
        if out_dim == 0 || out_dim > d {
            return Err(TableError::BadOutputDim {
                output_dim: out_dim,
                input_dim: d,
            });
        }
        for s in descriptors {
            let s = s.as_ref();
            if s.len() != d {
                return Err(TableError::DimensionMismatch {
                    expected: d,
                    found: s.len(),
                });
            }
            if s.iter().any(|x| !x.is_finite()) {
                return Err(DescriptorError::NonFinite.into());
            }
        }
        // Deterministic, evenly spaced subsample.
        let m = n.min(Self::MAX_FIT_SAMPLES);
        let mut x = vec![0.0f32; m * d];
        for (i, row) in x.chunks_exact_mut(d).enumerate() {
            let src = descriptors[(i as u128 * n as u128 / m as u128) as usize].as_ref();
            row.copy_from_slice(src);
            l2_normalize(row)?;
        }
        let mut mean = vec![0.0f64; d];
        for row in x.chunks_exact(d) {
            for (mu, &v) in mean.iter_mut().zip(row) {
                *mu += v as f64;
            }
        }
        for mu in &mut mean {
            *mu /= m as f64;
        }
        for row in x.chunks_exact_mut(d) {
            for (v, &mu) in row.iter_mut().zip(&mean) {
                *v = (*v as f64 - mu) as f32;
            }
        }
        let cov = covariance(&x, m, d);
        drop(x);
        let w = top_eigenvectors(&cov, d, out_dim);
        Ok(Self::quantize(&w, &mean, d, out_dim))
    }

    /// The same projection with each component divided by its standard deviation over
    /// `descriptors` raised to `power` (0: unchanged, 0.5: "square-root whitening",
    /// 1: full whitening). Folded into `row_scale` and `offset`, so the table format and
    /// the search do not change.
    ///
    /// Why: the top principal components of CEUSP descriptors carry most of the variance
    /// but not most of the identity; damping them lets the weaker, discriminative
    /// components count. Measured on the sim test split (bundled f32 model, 64 dims):
    /// R@1 52.6 % plain, 56.1 % with `power = 0.5`, 55.9 % for the full 2560-d f32
    /// descriptor (`ceusp report`).
    ///
    /// Errors: as [`PcaParams::fit`] for the descriptors; `power` not finite or negative
    /// (`BadField(CodecParams)`).
    pub fn whitened<S: AsRef<[f32]>>(
        &self,
        descriptors: &[S],
        power: f32,
    ) -> Result<Self, TableError> {
        if !power.is_finite() || power < 0.0 {
            return Err(TableError::BadField(super::Field::CodecParams));
        }
        let n = descriptors.len();
        if n < 2 {
            return Err(TableError::TooFewSamples {
                needed: 2,
                found: n,
            });
        }
        let (d, k) = (self.input_dim, self.output_dim);
        let proj = self.projection();
        let m = n.min(Self::MAX_FIT_SAMPLES);
        let mut sum2 = vec![0.0f64; k];
        let mut u = vec![0.0f32; d];
        for i in 0..m {
            let src = descriptors[(i as u128 * n as u128 / m as u128) as usize].as_ref();
            if src.len() != d {
                return Err(TableError::DimensionMismatch {
                    expected: d,
                    found: src.len(),
                });
            }
            if src.iter().any(|x| !x.is_finite()) {
                return Err(DescriptorError::NonFinite.into());
            }
            u.copy_from_slice(src);
            l2_normalize(&mut u)?;
            for (kk, s2) in sum2.iter_mut().enumerate() {
                let (rs, off, w) = (
                    proj.row_scale(kk).unwrap_or(0.0),
                    proj.offset(kk).unwrap_or(0.0),
                    proj.weights(kk).unwrap_or(&[]),
                );
                let dot: f64 = w.iter().zip(&u).map(|(&a, &b)| a as f64 * b as f64).sum();
                let y = rs as f64 * dot - off as f64;
                *s2 += y * y;
            }
        }
        let factor: Vec<f64> = sum2
            .iter()
            .map(|s2| {
                let var = s2 / m as f64;
                if var > 0.0 {
                    var.powf(-(power as f64) / 2.0)
                } else {
                    1.0
                }
            })
            .collect();
        let mut row_scale = Vec::with_capacity(k);
        let mut offset = Vec::with_capacity(k);
        let mut weights = Vec::with_capacity(k * d);
        for (kk, f) in factor.iter().enumerate() {
            row_scale.push((proj.row_scale(kk).unwrap_or(0.0) as f64 * f) as f32);
            offset.push((proj.offset(kk).unwrap_or(0.0) as f64 * f) as f32);
            weights.extend_from_slice(proj.weights(kk).unwrap_or(&[]));
        }
        Self::from_parts(d, &row_scale, &offset, &weights)
    }

    /// From explicit parts: `row_scale` and `offset` of `K` entries, `weights` of `K·D`
    /// (row-major), `D = input_dim`. Checked as a table reader checks them.
    pub fn from_parts(
        input_dim: usize,
        row_scale: &[f32],
        offset: &[f32],
        weights: &[i8],
    ) -> Result<Self, TableError> {
        let k = row_scale.len();
        if offset.len() != k || Some(weights.len()) != k.checked_mul(input_dim) {
            return Err(TableError::BadField(super::Field::CodecParams));
        }
        let len =
            format::params_len(Codec::PcaInt8, input_dim, k).ok_or(TableError::SizeOverflow)?;
        let mut bytes = Vec::with_capacity(len);
        for v in row_scale.iter().chain(offset) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend(weights.iter().map(|&w| w as u8));
        if bytes.len() > len {
            return Err(TableError::BadField(super::Field::CodecParams));
        }
        bytes.resize(len, 0);
        Self::from_bytes(&bytes, input_dim, k)
    }

    /// From a serialised parameter section (e.g. [`Projection::as_bytes`] of a table).
    pub fn from_bytes(
        params: &[u8],
        input_dim: usize,
        output_dim: usize,
    ) -> Result<Self, TableError> {
        Projection::new(params, input_dim, output_dim)?;
        Ok(PcaParams {
            input_dim,
            output_dim,
            bytes: params.to_vec(),
        })
    }

    /// Descriptor components (`D`).
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Projected components, i.e. code bytes per tile (`K`).
    pub fn output_dim(&self) -> usize {
        self.output_dim
    }

    /// The serialised codec-parameter section.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// The serialised codec-parameter section, copied.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.bytes.clone()
    }

    /// The zero-copy view the device uses (same code path as a parsed table).
    pub fn projection(&self) -> Projection<'_> {
        // Every constructor validated the bytes.
        Projection::from_validated(&self.bytes, self.input_dim, self.output_dim)
    }

    /// Int8 rows with `row_scale = max|w|/127` (round half away from zero, as codec 1),
    /// and `offset = (dequantized W)·μ`.
    fn quantize(w: &[f64], mean: &[f64], d: usize, k: usize) -> Self {
        let mut scales = Vec::with_capacity(k);
        let mut offsets = Vec::with_capacity(k);
        let mut weights = vec![0i8; k * d];
        for (row, q) in w.chunks_exact(d).zip(weights.chunks_exact_mut(d)) {
            let max = row.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
            let scale = (max / 127.0) as f32;
            if max > 0.0 {
                let inv = 127.0 / max;
                for (c, &v) in q.iter_mut().zip(row) {
                    *c = libm::round(v * inv).clamp(-127.0, 127.0) as i8;
                }
            }
            let dot: f64 = q.iter().zip(mean).map(|(&c, &mu)| c as f64 * mu).sum();
            scales.push(scale);
            offsets.push((scale as f64 * dot) as f32);
        }
        let len = format::params_len(Codec::PcaInt8, d, k).unwrap_or(0);
        let mut bytes = Vec::with_capacity(len);
        for v in scales.iter().chain(&offsets) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend(weights.iter().map(|&c| c as u8));
        bytes.resize(len, 0);
        PcaParams {
            input_dim: d,
            output_dim: k,
            bytes,
        }
    }
}

/// `XᵀX / (m − 1)` of the centred `m × d` row-major samples, as a full `d × d` `f64`
/// matrix.
fn covariance(x: &[f32], m: usize, d: usize) -> Vec<f64> {
    let mut cov = vec![0.0f64; d * d];
    let mut tile32 = vec![0.0f32; TILE_I * TILE_J];
    let mut tile64 = vec![0.0f64; TILE_I * TILE_J];
    for ib in (0..d).step_by(TILE_I) {
        let bi = TILE_I.min(d - ib);
        // Column blocks that hold some j ≥ i of this row block.
        let jb0 = ib / TILE_J * TILE_J;
        for jb in (jb0..d).step_by(TILE_J) {
            let bj = TILE_J.min(d - jb);
            tile64.fill(0.0);
            for s0 in (0..m).step_by(SAMPLE_BLOCK) {
                let s1 = (s0 + SAMPLE_BLOCK).min(m);
                tile32.fill(0.0);
                let mut s = s0;
                while s + 4 <= s1 {
                    let r: [&[f32]; 4] = core::array::from_fn(|t| &x[(s + t) * d..(s + t + 1) * d]);
                    let (x0, x1, x2, x3) = (
                        &r[0][jb..jb + bj],
                        &r[1][jb..jb + bj],
                        &r[2][jb..jb + bj],
                        &r[3][jb..jb + bj],
                    );
                    for i in 0..bi {
                        let (a0, a1, a2, a3) =
                            (r[0][ib + i], r[1][ib + i], r[2][ib + i], r[3][ib + i]);
                        let row = &mut tile32[i * TILE_J..i * TILE_J + bj];
                        for ((((c, &p0), &p1), &p2), &p3) in
                            row.iter_mut().zip(x0).zip(x1).zip(x2).zip(x3)
                        {
                            *c += a0 * p0 + a1 * p1 + a2 * p2 + a3 * p3;
                        }
                    }
                    s += 4;
                }
                while s < s1 {
                    let r = &x[s * d..(s + 1) * d];
                    let xj = &r[jb..jb + bj];
                    for i in 0..bi {
                        let a = r[ib + i];
                        let row = &mut tile32[i * TILE_J..i * TILE_J + bj];
                        for (c, &p) in row.iter_mut().zip(xj) {
                            *c += a * p;
                        }
                    }
                    s += 1;
                }
                for (t64, &t32) in tile64.iter_mut().zip(&tile32) {
                    *t64 += t32 as f64;
                }
            }
            for i in 0..bi {
                for j in 0..bj {
                    let (gi, gj) = (ib + i, jb + j);
                    if gj >= gi {
                        cov[gi * d + gj] = tile64[i * TILE_J + j];
                    }
                }
            }
        }
    }
    let inv = 1.0 / (m as f64 - 1.0);
    for i in 0..d {
        for j in i..d {
            let v = cov[i * d + j] * inv;
            cov[i * d + j] = v;
            cov[j * d + i] = v;
        }
    }
    cov
}

/// The fixed-seed generator of the starting subspace: SplitMix64 from a raw state.
struct StartRng(SplitMix64);

impl StartRng {
    fn new(state: u64) -> Self {
        StartRng(SplitMix64::from_seed(state.to_le_bytes()))
    }

    /// Uniform in [-1, 1).
    fn next_f64(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for t in 0..4 {
            acc[t] += x[t] * y[t];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Orthonormalises the `l` rows (of `d`) of `q` by modified Gram–Schmidt, twice; a row
/// that collapses (rank deficiency) is replaced by a fresh random direction.
fn orthonormalize(q: &mut [f64], l: usize, d: usize, rng: &mut StartRng) {
    for a in 0..l {
        let (done, rest) = q.split_at_mut(a * d);
        let row = &mut rest[..d];
        for attempt in 0..8 {
            let before = dot(row, row).sqrt();
            for _ in 0..2 {
                for b in done.chunks_exact(d) {
                    let r = dot(row, b);
                    for (v, &bv) in row.iter_mut().zip(b) {
                        *v -= r * bv;
                    }
                }
            }
            let after = dot(row, row).sqrt();
            if after > 1e-9 * before && after > 1e-300 {
                for v in row.iter_mut() {
                    *v /= after;
                }
                break;
            }
            if attempt == 7 {
                row.fill(0.0);
                break;
            }
            for v in row.iter_mut() {
                *v = rng.next_f64();
            }
        }
    }
}

/// `out[l] = C · q[l]` for the `l` rows of `q` (`C` symmetric `d × d`).
fn multiply(c: &[f64], q: &[f64], out: &mut [f64], l: usize, d: usize) {
    for i in 0..d {
        let crow = &c[i * d..(i + 1) * d];
        for a in 0..l {
            out[a * d + i] = dot(crow, &q[a * d..(a + 1) * d]);
        }
    }
}

/// Eigen-decomposition of the symmetric `n × n` matrix `a` (destroyed) by cyclic Jacobi
/// rotations; returns the eigenvalues (diagonal) and the eigenvectors as columns of `v`.
fn jacobi(a: &mut [f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..100 {
        let mut off = 0.0;
        let mut diag = 0.0;
        for p in 0..n {
            diag += a[p * n + p] * a[p * n + p];
            for q in p + 1..n {
                off += a[p * n + q] * a[p * n + q];
            }
        }
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = if theta.abs() > 1e150 {
                    0.5 / theta
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

/// The `k` leading eigenvectors of the covariance, as `k` rows of `d`, each with its
/// largest-magnitude component positive (a canonical sign).
fn top_eigenvectors(cov: &[f64], d: usize, k: usize) -> Vec<f64> {
    let l = (k + OVERSAMPLE).min(d);
    let mut rng = StartRng::new(0xCE05_9ED6_E000_0002);
    let mut q: Vec<f64> = (0..l * d).map(|_| rng.next_f64()).collect();
    orthonormalize(&mut q, l, d, &mut rng);
    let mut y = vec![0.0f64; l * d];
    for _ in 0..SUBSPACE_ITERS {
        multiply(cov, &q, &mut y, l, d);
        core::mem::swap(&mut q, &mut y);
        orthonormalize(&mut q, l, d, &mut rng);
    }
    // Rayleigh–Ritz: B = Q C Qᵀ.
    multiply(cov, &q, &mut y, l, d);
    let mut b = vec![0.0f64; l * l];
    for i in 0..l {
        for j in i..l {
            let v = 0.5
                * (dot(&q[i * d..(i + 1) * d], &y[j * d..(j + 1) * d])
                    + dot(&q[j * d..(j + 1) * d], &y[i * d..(i + 1) * d]));
            b[i * l + j] = v;
            b[j * l + i] = v;
        }
    }
    let (vals, vecs) = jacobi(&mut b, l);
    let mut order: Vec<usize> = (0..l).collect();
    // Descending eigenvalue; index breaks ties, so the order is total and deterministic.
    order.sort_by(|&i, &j| vals[j].total_cmp(&vals[i]).then(i.cmp(&j)));
    let mut w = vec![0.0f64; k * d];
    for (row, &e) in w.chunks_exact_mut(d).zip(&order) {
        for a in 0..l {
            let coef = vecs[a * l + e];
            for (r, &qv) in row.iter_mut().zip(&q[a * d..(a + 1) * d]) {
                *r += coef * qv;
            }
        }
        let big = row
            .iter()
            .copied()
            .fold(0.0f64, |m, v| if v.abs() > m.abs() { v } else { m });
        if big < 0.0 {
            for r in row.iter_mut() {
                *r = -*r;
            }
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_diagonalises() {
        let mut a = vec![4.0, 1.0, 2.0, 1.0, 3.0, 0.5, 2.0, 0.5, 1.0];
        let orig = a.clone();
        let (vals, v) = jacobi(&mut a, 3);
        for e in 0..3 {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| orig[i * 3 + j] * v[j * 3 + e]).sum();
                assert!((av - vals[e] * v[i * 3 + e]).abs() < 1e-10);
            }
        }
        let tr: f64 = vals.iter().sum();
        assert!((tr - 8.0).abs() < 1e-10);
    }

    #[test]
    #[cfg_attr(miri, ignore = "minutes under Miri; safe code, covered natively")]
    fn covariance_matches_naive() {
        let (m, d) = (37, 300); // not multiples of the blocks
        let mut rng = StartRng::new(5);
        let x: Vec<f32> = (0..m * d).map(|_| rng.next_f64() as f32).collect();
        let c = covariance(&x, m, d);
        for &(i, j) in &[(0, 0), (5, 299), (299, 5), (31, 32), (255, 256), (299, 299)] {
            let naive: f64 = (0..m)
                .map(|s| x[s * d + i] as f64 * x[s * d + j] as f64)
                .sum::<f64>()
                / (m as f64 - 1.0);
            assert!((c[i * d + j] - naive).abs() < 1e-5, "{i},{j}");
        }
    }
}
