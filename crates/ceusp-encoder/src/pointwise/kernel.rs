//! The arithmetic of [`super::NativePointwiseI8`]: a quantized 1×1 convolution over one
//! channel-first int8 image, with the zero-point compensation and the requantization done
//! on the accumulators while they are still in registers.
//!
//! For output channel `m` and pixel `p`:
//!
//! ```text
//! acc      = bias[m] + Σ_k (x[k][p] − x0) · (w[m][k] − w0[m])          (exact, i32)
//! out[m][p] = saturate_i8(round_half_even(f32(acc) · scale[m]) + y0)
//! ```
//!
//! which is, integer for integer, what tract computes for ONNX `QLinearConv` with a
//! per-channel scale: an i32 matmul, then the zero-point terms, the bias, its `Scale`
//! (`f32` multiply, ties to even), the zero point and the clamp, each a pass over the i32
//! result. `x0` is folded into the bias when the op is built (`bias − x0 · Σ_k w`).
//!
//! Variants, picked at run time:
//! - **AVX-512 VNNI** (`vpdpbusd`: 64 u8 × i8 products per instruction, summed in fours
//!   into i32 without saturation). The input is offset to u8 (`x + 128`, folded into the
//!   bias as `−128 · Σ_k w`); weights must fit i8 after their zero point is removed (the
//!   symmetric weights of our recipes do). Pixels in blocks of 16, input channels in
//!   fours, tiles of [`VNNI_ROWS`] channels × 2 blocks.
//! - **AVX2** widens both operands to i16 and multiplies with `vpmaddwd` (16 products per
//!   instruction, summed in pairs into i32): exact for every i8 input, unlike
//!   `vpmaddubsw`, whose u8 × i8 pair sums saturate at ±32767. Pixels in blocks of 8,
//!   input channels in pairs, tiles of [`ROWS`] channels × 2 blocks.
//! - The baseline (every other CPU) is the plain loop.
//!
//! Each packs the image once per call in its layout; the weights are packed when the op
//! is built.

/// Output channels per tile of the AVX2 kernel (8 accumulators with two pixel blocks).
pub const ROWS: usize = 4;

/// Pixels per block: one 256-bit register of i32 sums.
pub const PIXELS: usize = 8;

/// Output channels per tile of the VNNI kernel (16 accumulators with two pixel blocks).
pub const VNNI_ROWS: usize = 8;

/// Pixels per block of the VNNI kernel: one 512-bit register of i32 sums.
pub const VNNI_PIXELS: usize = 16;

/// One quantized 1×1 convolution: the weights with their zero points removed, the
/// folded bias and the requantization, packed for the kernels when it is built.
#[derive(Clone, Debug)]
pub struct Pointwise {
    /// Output channels.
    pub m: usize,
    /// Input channels.
    pub k: usize,
    /// `w − w0`, `m × k`, row-major.
    weights: Vec<i16>,
    /// `bias − x0 · Σ_k (w − w0)`, per output channel.
    bias: Vec<i32>,
    /// The combined scale `x_scale · w_scale[m] / y_scale`, per output channel.
    scale: Vec<f32>,
    /// The output zero point.
    zero_point: i32,
    /// The AVX2 kernel's weights: per tile of [`ROWS`] channels (zero rows past `m`), per
    /// pair of input channels, [`ROWS`] × two i16 (`w[2j]` low, `w[2j+1]` high).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    packed: Vec<i32>,
    /// The VNNI kernel's weights and bias, when every weight fits i8: per tile of
    /// [`VNNI_ROWS`] channels, per four input channels, [`VNNI_ROWS`] × four i8; the bias
    /// less `128 · Σ_k w` for the input's offset to u8.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    vnni: Option<(Vec<i32>, Vec<i32>)>,
}

/// The slices given to [`Pointwise::run`] do not fit its shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SizeMismatch {
    /// Input length expected (`k · pixels`) and given.
    pub input: (usize, usize),
    /// Output length expected (`m · pixels`) and given.
    pub output: (usize, usize),
}

impl Pointwise {
    /// The convolution of `weights` (`m × k`, zero points already subtracted; each within
    /// ±255 so products stay exact in i16 × i16) with `bias` (`m`), input zero point `x0`,
    /// per-channel `scale` (`m`, finite) and output zero point `y0`. `None` when a size
    /// is zero or does not match, a weight is out of range, or a scale is not finite.
    pub fn new(
        m: usize,
        k: usize,
        weights: Vec<i16>,
        bias: &[i32],
        x0: i32,
        scale: Vec<f32>,
        y0: i32,
    ) -> Option<Pointwise> {
        if m == 0
            || k == 0
            || Some(weights.len()) != m.checked_mul(k)
            || bias.len() != m
            || scale.len() != m
            || weights.iter().any(|w| w.unsigned_abs() > 255)
            || scale.iter().any(|s| !s.is_finite())
            || !(-128..=127).contains(&x0)
        {
            return None;
        }
        let bias: Vec<i32> = bias
            .iter()
            .zip(weights.chunks_exact(k))
            .map(|(&b, row)| {
                let sum = row.iter().fold(0i32, |s, &w| s.wrapping_add(w as i32));
                b.wrapping_sub(x0.wrapping_mul(sum))
            })
            .collect();
        let pairs = k.div_ceil(2);
        let tiles = m.div_ceil(ROWS);
        let mut packed = vec![0i32; tiles * pairs * ROWS];
        for (i, slot) in packed.iter_mut().enumerate() {
            let (tile, rest) = (i / (pairs * ROWS), i % (pairs * ROWS));
            let (pair, r) = (rest / ROWS, rest % ROWS);
            let row = tile * ROWS + r;
            if row >= m {
                continue;
            }
            let at = |kk: usize| {
                if kk < k {
                    weights[row * k + kk] as u16 as u32
                } else {
                    0
                }
            };
            *slot = (at(2 * pair) | (at(2 * pair + 1) << 16)) as i32;
        }
        let vnni = vnni_weights(m, k, &weights, &bias);
        Some(Pointwise {
            m,
            k,
            weights,
            bias,
            scale,
            zero_point: y0,
            packed,
            vnni,
        })
    }

    /// The combined scale per output channel.
    pub fn scale(&self) -> &[f32] {
        &self.scale
    }

    /// One image: `x` is `k × pixels` (channel-first), `out` is `m × pixels`.
    pub fn run(&self, pixels: usize, x: &[i8], out: &mut [i8]) -> Result<(), SizeMismatch> {
        let want_in = self.k.saturating_mul(pixels);
        let want_out = self.m.saturating_mul(pixels);
        if x.len() != want_in || out.len() != want_out {
            return Err(SizeMismatch {
                input: (want_in, x.len()),
                output: (want_out, out.len()),
            });
        }
        if pixels == 0 {
            return Ok(());
        }
        #[cfg(target_arch = "x86_64")]
        {
            if let (true, Some(vnni)) = (vnni::available(), &self.vnni) {
                vnni::SCRATCH.with_borrow_mut(|scratch| {
                    // SAFETY: the CPU has AVX-512 VNNI; the slices were checked.
                    unsafe { vnni::run(self, vnni, pixels, x, out, scratch) }
                });
                return Ok(());
            }
            if avx2::available() {
                avx2::SCRATCH.with_borrow_mut(|scratch| {
                    // SAFETY: the CPU has AVX2; the slices were checked against the shape.
                    unsafe { avx2::run(self, pixels, x, out, scratch) }
                });
                return Ok(());
            }
        }
        self.run_baseline(pixels, x, out);
        Ok(())
    }

    /// The plain loop (every CPU without the AVX2 kernel); slices checked by the caller.
    fn run_baseline(&self, pixels: usize, x: &[i8], out: &mut [i8]) {
        let mut acc = vec![0i32; pixels];
        for m in 0..self.m {
            acc.fill(self.bias[m]);
            let row = &self.weights[m * self.k..(m + 1) * self.k];
            for (&w, xs) in row.iter().zip(x.chunks_exact(pixels)) {
                for (a, &v) in acc.iter_mut().zip(xs) {
                    *a = a.wrapping_add(w as i32 * v as i32);
                }
            }
            let dst = &mut out[m * pixels..(m + 1) * pixels];
            for (d, &a) in dst.iter_mut().zip(&acc) {
                *d = requantize(a, self.scale[m], self.zero_point);
            }
        }
    }
}

/// The VNNI layout of `weights` (`m × k`, zero points removed) and its bias, or `None`
/// when a weight does not fit i8.
fn vnni_weights(m: usize, k: usize, weights: &[i16], bias: &[i32]) -> Option<(Vec<i32>, Vec<i32>)> {
    if weights.iter().any(|&w| i8::try_from(w).is_err()) {
        return None;
    }
    let quads = k.div_ceil(4);
    let tiles = m.div_ceil(VNNI_ROWS);
    let mut packed = vec![0i32; tiles * quads * VNNI_ROWS];
    for (i, slot) in packed.iter_mut().enumerate() {
        let (tile, rest) = (i / (quads * VNNI_ROWS), i % (quads * VNNI_ROWS));
        let (quad, r) = (rest / VNNI_ROWS, rest % VNNI_ROWS);
        let row = tile * VNNI_ROWS + r;
        if row >= m {
            continue;
        }
        let mut bytes = [0u8; 4];
        for (j, b) in bytes.iter_mut().enumerate() {
            let kk = quad * 4 + j;
            if kk < k {
                *b = weights[row * k + kk] as i8 as u8;
            }
        }
        *slot = i32::from_le_bytes(bytes);
    }
    let bias = bias
        .iter()
        .zip(weights.chunks_exact(k))
        .map(|(&b, row)| {
            let sum = row.iter().fold(0i32, |s, &w| s.wrapping_add(w as i32));
            b.wrapping_sub(sum.wrapping_mul(128))
        })
        .collect();
    Some((packed, bias))
}

/// `saturate_i8(round_half_even(f32(acc) · scale) + zero_point)`, bounded before the
/// conversion as [`crate::quantize::NativeQuantizeI8`] is. Always inlined, so that a
/// caller built for a vector ISA rounds in registers instead of calling `roundevenf`.
#[inline(always)]
pub fn requantize(acc: i32, scale: f32, zero_point: i32) -> i8 {
    let q = (acc as f32 * scale).round_ties_even().clamp(-1e9, 1e9) as i32;
    q.saturating_add(zero_point).clamp(-128, 127) as i8
}

/// Which variant [`Pointwise::run`] takes on this CPU for weights that fit i8 (for
/// benchmark reports).
pub fn variant() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if vnni::available() {
            return "avx512vnni vpdpbusd";
        }
        if avx2::available() {
            return "avx2 vpmaddwd";
        }
    }
    "baseline"
}

/// Whether this CPU has the AVX2 kernel: what the rewrite asks before it replaces tract's
/// quantized matmul (tract's own NEON and VNNI int8 kernels are left where they exist).
pub fn accelerated() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Pointwise, PIXELS, ROWS};
    use crate::lanes::x86::saturate_i8x8;
    use core::arch::x86_64::*;
    use std::cell::RefCell;

    thread_local! {
        /// The packed image of the current call, reused between calls.
        pub static SCRATCH: RefCell<Vec<i16>> = const { RefCell::new(Vec::new()) };
    }

    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    /// Packs `x` (`k × pixels`) as pixel blocks of [`PIXELS`], each a run of `pairs`
    /// vectors of 16 i16: `x[2j][p], x[2j+1][p]` for the block's 8 pixels (zeros past the
    /// last pixel and past the last channel).
    fn pack(k: usize, pixels: usize, x: &[i8], packed: &mut Vec<i16>) {
        let pairs = k.div_ceil(2);
        let blocks = pixels.div_ceil(PIXELS);
        packed.clear();
        packed.resize(blocks * pairs * 2 * PIXELS, 0);
        for (kk, row) in x.chunks_exact(pixels).enumerate() {
            let (pair, half) = (kk / 2, kk % 2);
            for (p, &v) in row.iter().enumerate() {
                let (block, lane) = (p / PIXELS, p % PIXELS);
                packed[(block * pairs + pair) * 2 * PIXELS + 2 * lane + half] = v as i16;
            }
        }
    }

    /// # Safety
    /// The CPU has AVX2; `x.len() == k · pixels` and `out.len() == m · pixels`.
    #[target_feature(enable = "avx2")]
    pub unsafe fn run(
        pw: &Pointwise,
        pixels: usize,
        x: &[i8],
        out: &mut [i8],
        scratch: &mut Vec<i16>,
    ) {
        pack(pw.k, pixels, x, scratch);
        let pairs = pw.k.div_ceil(2);
        let blocks = pixels.div_ceil(PIXELS);
        for tile in 0..pw.m.div_ceil(ROWS) {
            let w = &pw.packed[tile * pairs * ROWS..(tile + 1) * pairs * ROWS];
            let mut block = 0;
            while block + 2 <= blocks {
                // SAFETY: blocks `block` and `block + 1` are inside the packed image.
                unsafe { run_tile::<2>(pw, tile, block, w, scratch, pixels, out) };
                block += 2;
            }
            if block < blocks {
                // SAFETY: as above, for the last block.
                unsafe { run_tile::<1>(pw, tile, block, w, scratch, pixels, out) };
            }
        }
    }

    /// Output channels `tile·ROWS ..` (those below `m`) for `B` pixel blocks from `block`.
    ///
    /// # Safety
    /// AVX2; `packed` holds the blocks `block .. block + B` of [`pack`]'s layout for
    /// `pw.k`; `w` is `tile`'s slice of `pw.packed`; `out` is `m × pixels`.
    #[inline(always)]
    unsafe fn run_tile<const B: usize>(
        pw: &Pointwise,
        tile: usize,
        block: usize,
        w: &[i32],
        packed: &[i16],
        pixels: usize,
        out: &mut [i8],
    ) {
        let pairs = pw.k.div_ceil(2);
        let rows = (pw.m - tile * ROWS).min(ROWS);
        debug_assert!(packed.len() >= (block + B) * pairs * 2 * PIXELS);
        debug_assert_eq!(w.len(), pairs * ROWS);
        // Every row's sums start at its bias (0 past `m`): no run-time loop bound here
        // (a `take(rows)` kept the sums in a stack array zeroed per call).
        let mut acc: [[__m256i; B]; ROWS] = core::array::from_fn(|r| {
            let b = if r < rows {
                pw.bias[tile * ROWS + r]
            } else {
                0
            };
            [_mm256_set1_epi32(b); B]
        });
        let base = packed.as_ptr().add(block * pairs * 2 * PIXELS);
        let wp = w.as_ptr();
        for j in 0..pairs {
            let mut xs = [_mm256_setzero_si256(); B];
            for (b, v) in xs.iter_mut().enumerate() {
                // SAFETY: block `block + b`, pair `j`: inside `packed` (checked above).
                *v = _mm256_loadu_si256(base.add((b * pairs + j) * 2 * PIXELS) as *const __m256i);
            }
            for (r, row) in acc.iter_mut().enumerate() {
                // SAFETY: `j < pairs`, `r < ROWS`: inside `w`.
                let wv = _mm256_set1_epi32(*wp.add(j * ROWS + r));
                for (a, &v) in row.iter_mut().zip(&xs) {
                    *a = _mm256_add_epi32(*a, _mm256_madd_epi16(v, wv));
                }
            }
        }
        let zp = _mm256_set1_epi32(pw.zero_point);
        let (lo, hi) = (_mm256_set1_ps(-1e9), _mm256_set1_ps(1e9));
        for (r, row) in acc.iter().enumerate() {
            if r >= rows {
                continue;
            }
            let m = tile * ROWS + r;
            let scale = _mm256_set1_ps(pw.scale[m]);
            for (b, &a) in row.iter().enumerate() {
                let f = _mm256_mul_ps(_mm256_cvtepi32_ps(a), scale);
                // Rounds to nearest, ties to even (the default MXCSR mode Rust assumes).
                let q = _mm256_cvtps_epi32(_mm256_max_ps(_mm256_min_ps(f, hi), lo));
                let bytes = saturate_i8x8(_mm256_add_epi32(q, zp)).to_le_bytes();
                let start = (block + b) * PIXELS;
                let n = (pixels - start).min(PIXELS);
                let dst = &mut out[m * pixels + start..m * pixels + start + n];
                if let Ok(dst) = <&mut [i8; PIXELS]>::try_from(&mut *dst) {
                    // One 8-byte store (a loop of run-time length became a `memcpy`).
                    *dst = bytes.map(|v| v as i8);
                } else {
                    for (d, &v) in dst.iter_mut().zip(&bytes) {
                        *d = v as i8;
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod vnni {
    use super::{Pointwise, VNNI_PIXELS, VNNI_ROWS};
    use crate::lanes::x86::quantize_i8x16;
    use core::arch::x86_64::*;
    use std::cell::RefCell;

    thread_local! {
        /// The packed image of the current call, reused between calls.
        pub static SCRATCH: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
    }

    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vnni")
    }

    /// Packs `x` (`k × pixels`, i8) offset to u8, as pixel blocks of [`VNNI_PIXELS`], each
    /// a run of `quads` groups of 64 bytes: for each of the block's 16 pixels, its four
    /// input channels `4q .. 4q + 4` (128, the offset zero, past the last pixel and
    /// channel; the weights there are zero).
    ///
    /// # Safety
    /// The CPU has SSE2 (every x86-64 does); `x.len() == k · pixels`.
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn pack(k: usize, pixels: usize, x: &[i8], packed: &mut Vec<u8>) {
        let quads = k.div_ceil(4);
        let blocks = pixels.div_ceil(VNNI_PIXELS);
        packed.clear();
        packed.resize(blocks * quads * 4 * VNNI_PIXELS, 128);
        let full_blocks = pixels / VNNI_PIXELS;
        let full_quads = k / 4;
        let flip = _mm_set1_epi8(-128);
        for q in 0..full_quads {
            let rows: [&[i8]; 4] =
                core::array::from_fn(|j| &x[(4 * q + j) * pixels..(4 * q + j + 1) * pixels]);
            for b in 0..full_blocks {
                let at = b * VNNI_PIXELS;
                // SAFETY: 16 bytes from `at` are inside each row (a full block).
                let [r0, r1, r2, r3] = rows.map(|r| unsafe {
                    _mm_xor_si128(_mm_loadu_si128(r.as_ptr().add(at) as *const __m128i), flip)
                });
                let (ab_lo, ab_hi) = (_mm_unpacklo_epi8(r0, r1), _mm_unpackhi_epi8(r0, r1));
                let (cd_lo, cd_hi) = (_mm_unpacklo_epi8(r2, r3), _mm_unpackhi_epi8(r2, r3));
                let quad = [
                    _mm_unpacklo_epi16(ab_lo, cd_lo),
                    _mm_unpackhi_epi16(ab_lo, cd_lo),
                    _mm_unpacklo_epi16(ab_hi, cd_hi),
                    _mm_unpackhi_epi16(ab_hi, cd_hi),
                ];
                let dst = &mut packed[(b * quads + q) * 64..(b * quads + q + 1) * 64];
                for (i, v) in quad.iter().enumerate() {
                    // SAFETY: 16 bytes at `16 i` of the 64-byte group.
                    unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(16 * i) as *mut __m128i, *v) };
                }
            }
        }
        // The rest, one byte at a time: the last partial block and the last partial quad.
        for (kk, row) in x.chunks_exact(pixels).enumerate() {
            let (q, j) = (kk / 4, kk % 4);
            let from = if q < full_quads {
                full_blocks * VNNI_PIXELS
            } else {
                0
            };
            for (p, &v) in row.iter().enumerate().skip(from) {
                let (b, lane) = (p / VNNI_PIXELS, p % VNNI_PIXELS);
                packed[(b * quads + q) * 64 + 4 * lane + j] = (v as u8) ^ 0x80;
            }
        }
    }

    /// # Safety
    /// The CPU has AVX-512 F, BW and VNNI; `x.len() == k · pixels`, `out.len() == m ·
    /// pixels`; `weights` is `pw`'s VNNI layout.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn run(
        pw: &Pointwise,
        (weights, bias): &(Vec<i32>, Vec<i32>),
        pixels: usize,
        x: &[i8],
        out: &mut [i8],
        scratch: &mut Vec<u8>,
    ) {
        // SAFETY: AVX-512 F and BW are on; `x` is `k × pixels`.
        unsafe { pack(pw.k, pixels, x, scratch) };
        let quads = pw.k.div_ceil(4);
        let blocks = pixels.div_ceil(VNNI_PIXELS);
        for tile in 0..pw.m.div_ceil(VNNI_ROWS) {
            let w = &weights[tile * quads * VNNI_ROWS..(tile + 1) * quads * VNNI_ROWS];
            let mut block = 0;
            while block + 2 <= blocks {
                // SAFETY: blocks `block` and `block + 1` are inside the packed image.
                unsafe { run_tile::<2>(pw, bias, tile, block, w, scratch, pixels, out) };
                block += 2;
            }
            if block < blocks {
                // SAFETY: as above, for the last block.
                unsafe { run_tile::<1>(pw, bias, tile, block, w, scratch, pixels, out) };
            }
        }
    }

    /// Output channels `tile·VNNI_ROWS ..` (those below `m`) for `B` pixel blocks.
    ///
    /// # Safety
    /// AVX-512 F, BW and VNNI; `packed` holds the blocks `block .. block + B` of
    /// [`pack`]'s layout; `w` is `tile`'s slice of the VNNI weights; `out` is `m × pixels`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn run_tile<const B: usize>(
        pw: &Pointwise,
        bias: &[i32],
        tile: usize,
        block: usize,
        w: &[i32],
        packed: &[u8],
        pixels: usize,
        out: &mut [i8],
    ) {
        let quads = pw.k.div_ceil(4);
        let rows = (pw.m - tile * VNNI_ROWS).min(VNNI_ROWS);
        debug_assert!(packed.len() >= (block + B) * quads * 64);
        debug_assert_eq!(w.len(), quads * VNNI_ROWS);
        // Every row's sums start at its bias (0 past `m`), with no loop bound that is not
        // a constant: a `take(rows)` here kept the sums in a stack array, zeroed per call.
        let mut acc: [[__m512i; B]; VNNI_ROWS] = core::array::from_fn(|r| {
            let b = if r < rows {
                bias[tile * VNNI_ROWS + r]
            } else {
                0
            };
            [_mm512_set1_epi32(b); B]
        });
        // SAFETY (the loads below): inside `packed` and `w` by the contract above.
        let base = unsafe { packed.as_ptr().add(block * quads * 64) };
        let wp = w.as_ptr();
        for q in 0..quads {
            let mut xs = [_mm512_setzero_si512(); B];
            for (b, v) in xs.iter_mut().enumerate() {
                *v = unsafe { _mm512_loadu_si512(base.add((b * quads + q) * 64) as *const _) };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let wv = _mm512_set1_epi32(unsafe { *wp.add(q * VNNI_ROWS + r) });
                for (a, &v) in row.iter_mut().zip(&xs) {
                    *a = _mm512_dpbusd_epi32(*a, v, wv);
                }
            }
        }
        let zp = _mm512_set1_epi32(pw.zero_point);
        for (r, row) in acc.iter().enumerate() {
            if r >= rows {
                continue;
            }
            let m = tile * VNNI_ROWS + r;
            let scale = _mm512_set1_ps(pw.scale[m]);
            for (b, &a) in row.iter().enumerate() {
                let f = _mm512_mul_ps(_mm512_cvtepi32_ps(a), scale);
                let q8 = quantize_i8x16(f, zp);
                let start = (block + b) * VNNI_PIXELS;
                let n = (pixels - start).min(VNNI_PIXELS);
                // A masked store of the block's `n` bytes (a `copy_from_slice` of a
                // run-time length was a `memcpy` call per 16 bytes).
                let dst = &mut out[m * pixels + start..m * pixels + start + n];
                let mask = (1u64 << n).wrapping_sub(1);
                // SAFETY: the mask writes the first `n` bytes, all inside `dst` (the
                // 512-bit form: AVX-512 BW alone, where the 128-bit one also needs VL).
                unsafe {
                    _mm512_mask_storeu_epi8(dst.as_mut_ptr(), mask, _mm512_castsi128_si512(q8))
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
    use rand_xoshiro::SplitMix64;

    /// A case: sizes, the raw int8 operands and quantization parameters.
    struct Case {
        m: usize,
        k: usize,
        pixels: usize,
        x: Vec<i8>,
        w: Vec<i8>,
        w0: Vec<i32>,
        bias: Vec<i32>,
        x0: i32,
        scale: Vec<f32>,
        y0: i32,
    }

    impl Case {
        fn random(m: usize, k: usize, pixels: usize, seed: u64, extremes: bool) -> Case {
            let mut rng = SplitMix64::seed_from_u64(seed);
            let byte = |rng: &mut SplitMix64| {
                if extremes {
                    [-128i8, 127, -127, 0][(rng.next_u64() % 4) as usize]
                } else {
                    rng.next_u64() as i8
                }
            };
            let x = (0..k * pixels).map(|_| byte(&mut rng)).collect();
            let w = (0..m * k).map(|_| byte(&mut rng)).collect();
            // Symmetric weights (our recipes', which the VNNI kernel takes) or not.
            let symmetric = seed.is_multiple_of(2);
            let w0 = (0..m)
                .map(|_| {
                    if symmetric {
                        0
                    } else {
                        (rng.next_u64() % 5) as i32 - 2
                    }
                })
                .collect();
            let bias = (0..m)
                .map(|_| (rng.next_u64() % 20_001) as i32 - 10_000)
                .collect();
            // Scales that round ties (powers of two), saturate, or scale down evenly.
            let scale = (0..m)
                .map(|_| match rng.next_u64() % 4 {
                    0 => 0.5,
                    1 => 0.25,
                    2 => 1.0 / (1 + rng.next_u64() % 4000) as f32,
                    _ => 0.05 * ((rng.next_u64() % 1000) as f32 / 1000.0 + 0.01),
                })
                .collect();
            let x0 = (rng.next_u64() % 256) as i32 - 128;
            let y0 = (rng.next_u64() % 256) as i32 - 128;
            Case {
                m,
                k,
                pixels,
                x,
                w,
                w0,
                bias,
                x0,
                scale,
                y0,
            }
        }

        fn op(&self) -> Pointwise {
            let weights = (0..self.m * self.k)
                .map(|i| (self.w[i] as i32 - self.w0[i / self.k]) as i16)
                .collect();
            Pointwise::new(
                self.m,
                self.k,
                weights,
                &self.bias,
                self.x0,
                self.scale.clone(),
                self.y0,
            )
            .unwrap()
        }

        /// The definition, term by term, as tract's ops compute it: i64 sums, then
        /// `round_ties_even(|acc| · s) · sign(acc)`, the zero point and the clamp.
        fn reference(&self) -> Vec<i8> {
            let mut out = vec![0i8; self.m * self.pixels];
            for m in 0..self.m {
                for p in 0..self.pixels {
                    let mut acc = self.bias[m] as i64;
                    for k in 0..self.k {
                        let x = self.x[k * self.pixels + p] as i64 - self.x0 as i64;
                        let w = self.w[m * self.k + k] as i64 - self.w0[m] as i64;
                        acc += x * w;
                    }
                    let acc = acc as i32 as f32;
                    let q = ((acc.abs() * self.scale[m]).round_ties_even() * acc.signum()) as i32;
                    out[m * self.pixels + p] = (q + self.y0).clamp(-128, 127) as i8;
                }
            }
            out
        }
    }

    /// Every variant this CPU runs, against the reference; the names of those that ran.
    /// Outputs start at both sentinels in turn, so an output a variant leaves unwritten
    /// fails (the op hands the kernels uninitialized tensors).
    fn check(case: &Case) -> Vec<&'static str> {
        let a = check_from(case, 0);
        assert_eq!(check_from(case, -1), a);
        a
    }

    fn check_from(case: &Case, sentinel: i8) -> Vec<&'static str> {
        let op = case.op();
        let want = case.reference();
        let mut got = vec![sentinel; want.len()];
        #[allow(unused_mut)] // pushed to on x86-64
        let mut ran = vec!["baseline"];
        op.run_baseline(case.pixels, &case.x, &mut got);
        assert_eq!(
            got, want,
            "baseline, m {} k {} p {}",
            case.m, case.k, case.pixels
        );
        #[cfg(target_arch = "x86_64")]
        if let (true, Some(weights)) = (vnni::available(), &op.vnni) {
            let mut got = vec![sentinel; want.len()];
            let mut scratch = Vec::new();
            // SAFETY: the CPU has AVX-512 VNNI; the sizes are the case's.
            unsafe { vnni::run(&op, weights, case.pixels, &case.x, &mut got, &mut scratch) };
            assert_eq!(
                got, want,
                "vnni, m {} k {} p {}",
                case.m, case.k, case.pixels
            );
            ran.push("avx512vnni");
        }
        #[cfg(target_arch = "x86_64")]
        if avx2::available() {
            let mut got = vec![sentinel; want.len()];
            let mut scratch = Vec::new();
            // SAFETY: the CPU has AVX2; the sizes are the case's.
            unsafe { avx2::run(&op, case.pixels, &case.x, &mut got, &mut scratch) };
            assert_eq!(
                got, want,
                "avx2, m {} k {} p {}",
                case.m, case.k, case.pixels
            );
            ran.push("avx2");
        }
        let mut got = vec![sentinel; want.len()];
        op.run(case.pixels, &case.x, &mut got).unwrap();
        assert_eq!(got, want, "dispatch");
        ran
    }

    /// The variants this CPU must run on symmetric weights, asked independently.
    fn expected_variants() -> Vec<&'static str> {
        #[allow(unused_mut)]
        let mut v = vec!["baseline"];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512vnni")
                && std::is_x86_feature_detected!("avx512bw")
            {
                v.push("avx512vnni");
            }
            if std::is_x86_feature_detected!("avx2") {
                v.push("avx2");
            }
        }
        v
    }

    #[test]
    fn every_variant_matches_the_definition_on_tile_edges() {
        // Channel counts off the 4-row tiles, odd depths (a half pair), pixel counts off
        // the 8-pixel blocks and the 2-block tiles, and the bundled model's shapes.
        let shapes: &[(usize, usize, usize)] = if cfg!(miri) {
            &[(5, 3, 9), (4, 2, 17), (1, 1, 1)]
        } else {
            &[
                (1, 1, 1),
                (3, 5, 7),
                (4, 2, 8),
                (5, 3, 9),
                (7, 17, 16),
                (8, 16, 24),
                (9, 31, 49),
                (17, 8, 32),
                (8, 12, 16),
                (9, 4, 47),
                (16, 1152, 49),
                (40, 144, 49),
                (13, 64, 196),
                (240, 40, 33),
            ]
        };
        for (i, &(m, k, p)) in shapes.iter().enumerate() {
            for (j, extremes) in [(0, false), (1, false), (2, true), (3, true)] {
                // Even seeds: symmetric weights, so every variant runs.
                let ran = check(&Case::random(m, k, p, i as u64 * 4 + j, extremes));
                if j % 2 == 0 {
                    assert_eq!(ran, expected_variants());
                }
            }
        }
    }

    #[test]
    fn variant_is_the_cpus() {
        #[cfg(target_arch = "x86_64")]
        let want = if std::is_x86_feature_detected!("avx512vnni")
            && std::is_x86_feature_detected!("avx512bw")
        {
            "avx512vnni vpdpbusd"
        } else if std::is_x86_feature_detected!("avx2") {
            "avx2 vpmaddwd"
        } else {
            "baseline"
        };
        #[cfg(not(target_arch = "x86_64"))]
        let want = "baseline";
        assert_eq!(variant(), want);
        assert_eq!(accelerated(), want != "baseline");
    }

    #[test]
    fn wrong_sizes_are_refused() {
        let op = Case::random(3, 4, 5, 7, false).op();
        let mut out = vec![0i8; 15];
        assert!(op.run(5, &[0; 19], &mut out).is_err());
        assert!(op.run(5, &[0; 20], &mut [0; 14]).is_err());
        assert!(op.run(5, &[0; 20], &mut out).is_ok());
        assert!(op.run(0, &[], &mut []).is_ok());
        assert!(Pointwise::new(0, 4, vec![], &[], 0, vec![], 0).is_none());
        assert!(Pointwise::new(1, 2, vec![1, 256], &[0], 0, vec![1.0], 0).is_none());
        assert!(Pointwise::new(1, 2, vec![1, 2], &[0], 0, vec![f32::NAN], 0).is_none());
        assert!(Pointwise::new(1, 2, vec![1, 2], &[0], 0, vec![1.0, 1.0], 0).is_none());
        assert!(Pointwise::new(1, 2, vec![1, 2], &[0], 200, vec![1.0], 0).is_none());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: if cfg!(miri) { 4 } else { 128 },
            ..Default::default()
        })]
        #[test]
        fn every_variant_matches_the_definition(
            m in 1usize..=if cfg!(miri) { 6 } else { 20 },
            k in 1usize..=if cfg!(miri) { 5 } else { 40 },
            pixels in 1usize..=if cfg!(miri) { 18 } else { 60 },
            seed in proptest::prelude::any::<u64>(),
            extremes in proptest::prelude::any::<bool>(),
        ) {
            check(&Case::random(m, k, pixels, seed, extremes));
        }
    }
}
