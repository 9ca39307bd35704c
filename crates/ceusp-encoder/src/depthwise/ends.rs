//! The layout and type conversions on the way into and out of [`super::kernel::nhwc`]:
//! channel-first maps are transposed to channel-last and back, and in an int8 graph the
//! dequantizer and clip in front of the conv and the clip and quantizer behind it are
//! applied on the same pass ([`Int8Input`], [`Int8Output`]), in tract's arithmetic.
//!
//! With AVX2 the transposes go in 8 × 8 blocks of registers (unpack / shuffle / permute),
//! the conversions eight lanes at a time; on aarch64 in 4 × 4 blocks of NEON registers
//! (`trn1` / `trn2`), four lanes at a time. The edges that do not fill a block, and x86
//! CPUs without AVX2, take the scalar definition ([`Int8Input::apply`],
//! [`Int8Output::apply`]), which the vector code matches bit for bit.

use super::requantize::Requantize;

/// The int8 input end: `min(max((x − zero_point) · scale, lo), hi)` from an i8 map (tract's
/// `DequantizeLinearF32`, then the clip's `Max` and `Min`).
#[derive(Clone, Copy, Debug)]
pub struct Int8Input {
    /// Dequantizer scale.
    pub scale: f32,
    /// Dequantizer zero point.
    pub zero_point: i32,
    /// The clip's lower bound.
    pub lo: f32,
    /// The clip's upper bound.
    pub hi: f32,
}

impl Int8Input {
    /// One value.
    #[inline(always)]
    pub fn apply(&self, x: i8) -> f32 {
        ((x as i32 - self.zero_point) as f32 * self.scale)
            .max(self.lo)
            .min(self.hi)
    }
}

/// The int8 output end: `quantize(min(max(y, lo), hi))` (the clip's `Max` and `Min`, then
/// tract's `QuantizeLinearI8`, as [`crate::quantize::quantize_one`]).
#[derive(Clone, Copy, Debug)]
pub struct Int8Output {
    /// The clip's lower bound.
    pub lo: f32,
    /// The clip's upper bound.
    pub hi: f32,
    /// Quantizer multiplier (1 / the ONNX scale).
    pub scale: f32,
    /// Quantizer zero point.
    pub zero_point: i8,
}

impl Int8Output {
    /// One value.
    #[inline(always)]
    pub fn apply(&self, y: f32) -> i8 {
        crate::quantize::quantize_one(y.max(self.lo).min(self.hi), self.scale, self.zero_point)
    }
}

/// The float output end: `min(max(y, lo), hi)` (a clip's `Max` and `Min` behind the conv,
/// ReLU6 in MobileNet-style blocks), as the two ops compute it.
#[derive(Clone, Copy, Debug)]
pub struct Clip {
    /// The lower bound.
    pub lo: f32,
    /// The upper bound.
    pub hi: f32,
}

impl Clip {
    /// One value, as `vmaxps` / `vminps` compute it: NaN gives `lo`, and −0 against a
    /// bound of +0 gives the bound (`f32::max` leaves the sign of a zero unspecified, and
    /// two inlinings of it disagreed).
    #[inline(always)]
    pub fn apply(&self, y: f32) -> f32 {
        let v = if y > self.lo { y } else { self.lo };
        if v < self.hi {
            v
        } else {
            self.hi
        }
    }
}

impl PartialEq for Clip {
    fn eq(&self, o: &Self) -> bool {
        (self.lo.to_bits(), self.hi.to_bits()) == (o.lo.to_bits(), o.hi.to_bits())
    }
}

impl Eq for Clip {}

impl PartialEq for Int8Input {
    fn eq(&self, o: &Self) -> bool {
        let bits = |v: &Self| {
            (
                v.scale.to_bits(),
                v.zero_point,
                v.lo.to_bits(),
                v.hi.to_bits(),
            )
        };
        bits(self) == bits(o)
    }
}

impl Eq for Int8Input {}

impl PartialEq for Int8Output {
    fn eq(&self, o: &Self) -> bool {
        let bits = |v: &Self| {
            (
                v.lo.to_bits(),
                v.hi.to_bits(),
                v.scale.to_bits(),
                v.zero_point,
            )
        };
        bits(self) == bits(o)
    }
}

impl Eq for Int8Output {}

/// `dst[j][i] = src[i][j]` for a `rows × cols` row-major `src`.
pub fn transpose(rows: usize, cols: usize, src: &[f32], dst: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::transpose(rows, cols, src, dst) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::transpose(rows, cols, src, dst) };
    #[allow(unreachable_code)]
    scalar(rows, cols, src, dst, 0, 0, |v| v)
}

/// `dst[j][i] = end(src[i][j])`: transposed and clipped.
pub fn transpose_clip(rows: usize, cols: usize, src: &[f32], dst: &mut [f32], end: &Clip) {
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::transpose_clip(rows, cols, src, dst, end) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::transpose_clip(rows, cols, src, dst, end) };
    #[allow(unreachable_code)]
    scalar(rows, cols, src, dst, 0, 0, |y| end.apply(y))
}

/// `dst[i] = end(src[i])` (channel-last maps).
pub fn map_clip(src: &[f32], dst: &mut [f32], end: &Clip) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = end.apply(s);
    }
}

/// `end` over each element, in place (channel-last maps).
pub fn clip_in_place(y: &mut [f32], end: &Clip) {
    for v in y {
        *v = end.apply(*v);
    }
}

/// `dst[j][i] = end(src[i][j])`: an i8 map in, transposed and dequantized.
pub fn transpose_in(rows: usize, cols: usize, src: &[i8], dst: &mut [f32], end: &Int8Input) {
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::transpose_in(rows, cols, src, dst, end) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::transpose_in(rows, cols, src, dst, end) };
    #[allow(unreachable_code)]
    scalar(rows, cols, src, dst, 0, 0, |x| end.apply(x))
}

/// `dst[j][i] = end(src[i][j])`: transposed and quantized to an i8 map.
pub fn transpose_out(rows: usize, cols: usize, src: &[f32], dst: &mut [i8], end: &Int8Output) {
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::transpose_out(rows, cols, src, dst, end) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::transpose_out(rows, cols, src, dst, end) };
    #[allow(unreachable_code)]
    scalar(rows, cols, src, dst, 0, 0, |y| end.apply(y))
}

/// `dst[j][i] = end(src[i][j], j)`: an int8 conv's exact sums, channel-last, transposed
/// and requantized per channel ([`Requantize`]) on one pass where the CPU has AVX2; else
/// transposed, then requantized plane by plane.
pub fn transpose_requantize(
    rows: usize,
    cols: usize,
    src: &[f32],
    dst: &mut [i8],
    end: &Requantize,
    planes: &mut Vec<f32>,
) {
    #[cfg(target_arch = "x86_64")]
    if avx2::available() && end.channels() == cols {
        // SAFETY: the CPU has AVX2; `end` has a parameter per column.
        return unsafe { avx2::transpose_requantize(rows, cols, src, dst, end) };
    }
    let n = (rows * cols).min(src.len()).min(dst.len());
    if planes.len() < n {
        planes.resize(n, 0.0);
    }
    transpose(rows, cols, &src[..n], &mut planes[..n]);
    end.planes(rows, &planes[..n], &mut dst[..n]);
}

/// `end` over each element, in place of a transpose (channel-last maps): one pass, eight
/// (AVX2) or four (NEON) lanes at a time.
pub fn map_in(src: &[i8], dst: &mut [f32], end: &Int8Input) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::map_in(src, dst, end) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::map_in(src, dst, end) };
    #[allow(unreachable_code)]
    scalar(1, n, src, dst, 0, 0, |x| end.apply(x))
}

/// `end` over each element, in place of a transpose (channel-last maps), as [`map_in`].
pub fn map_out(src: &[f32], dst: &mut [i8], end: &Int8Output) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::map_out(src, dst, end) };
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: NEON is in the baseline of every aarch64 target.
    return unsafe { neon::map_out(src, dst, end) };
    #[allow(unreachable_code)]
    scalar(1, n, src, dst, 0, 0, |y| end.apply(y))
}

/// The scalar transpose of what the 8 × 8 blocks left: every `(i, j)` with `i ≥ from_row`
/// or `j ≥ from_col` (all of it from `(0, 0)`).
#[inline(always)]
fn scalar<S: Copy, D>(
    rows: usize,
    cols: usize,
    src: &[S],
    dst: &mut [D],
    from_row: usize,
    from_col: usize,
    f: impl Fn(S) -> D,
) {
    let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
    for i in 0..rows {
        let first = if i < from_row { from_col } else { 0 };
        for j in first..cols {
            dst[j * rows + i] = f(src[i * cols + j]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::super::requantize;
    use super::{scalar, Clip, Int8Input, Int8Output, Requantize};
    use crate::lanes::x86::saturate_i8x8;
    use core::arch::x86_64::*;

    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    /// The 8 × 8 transpose of eight rows of eight floats.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn t8(r: [__m256; 8]) -> [__m256; 8] {
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        [
            _mm256_permute2f128_ps::<0x20>(s0, s4),
            _mm256_permute2f128_ps::<0x20>(s1, s5),
            _mm256_permute2f128_ps::<0x20>(s2, s6),
            _mm256_permute2f128_ps::<0x20>(s3, s7),
            _mm256_permute2f128_ps::<0x31>(s0, s4),
            _mm256_permute2f128_ps::<0x31>(s1, s5),
            _mm256_permute2f128_ps::<0x31>(s2, s6),
            _mm256_permute2f128_ps::<0x31>(s3, s7),
        ]
    }

    /// The full 8 × 8 blocks: `load(i, j)` is `src[i][j .. j + 8]` as floats, `store(j, i,
    /// v)` writes `v` (that is `src[i .. i + 8][j]`) to `dst[j][i .. i + 8]`. Returns
    /// where the blocks stopped (rows, columns).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn blocks(
        rows: usize,
        cols: usize,
        load: impl Fn(usize, usize) -> __m256,
        mut store: impl FnMut(usize, usize, __m256),
    ) -> (usize, usize) {
        let (rows8, cols8) = (rows / 8 * 8, cols / 8 * 8);
        for i in (0..rows8).step_by(8) {
            for j in (0..cols8).step_by(8) {
                let v = t8(core::array::from_fn(|k| load(i + k, j)));
                for (k, x) in v.into_iter().enumerate() {
                    store(j + k, i, x);
                }
            }
        }
        (rows8, cols8)
    }

    /// # Safety
    /// AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose(rows: usize, cols: usize, src: &[f32], dst: &mut [f32]) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (r8, c8) = blocks(
            rows,
            cols,
            // SAFETY (both): `i < rows8 ≤ rows`, `j + 8 ≤ cols8 ≤ cols`, so in bounds.
            |i, j| unsafe { _mm256_loadu_ps(src.as_ptr().add(i * cols + j)) },
            |j, i, v| unsafe { _mm256_storeu_ps(dst.as_mut_ptr().add(j * rows + i), v) },
        );
        scalar(rows, cols, src, dst, r8, c8, |v| v)
    }

    /// # Safety
    /// AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose_clip(
        rows: usize,
        cols: usize,
        src: &[f32],
        dst: &mut [f32],
        end: &Clip,
    ) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (lo, hi) = (_mm256_set1_ps(end.lo), _mm256_set1_ps(end.hi));
        let (r8, c8) = blocks(
            rows,
            cols,
            // SAFETY (both): `i < rows8 ≤ rows`, `j + 8 ≤ cols8 ≤ cols`, so in bounds.
            |i, j| unsafe { _mm256_loadu_ps(src.as_ptr().add(i * cols + j)) },
            // `max(v, lo)` gives `lo` for NaN, as `f32::max` does.
            |j, i, v| unsafe {
                let c = _mm256_min_ps(_mm256_max_ps(v, lo), hi);
                _mm256_storeu_ps(dst.as_mut_ptr().add(j * rows + i), c)
            },
        );
        scalar(rows, cols, src, dst, r8, c8, |y| end.apply(y))
    }

    /// # Safety
    /// AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose_in(
        rows: usize,
        cols: usize,
        src: &[i8],
        dst: &mut [f32],
        end: &Int8Input,
    ) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (zp, scale) = (_mm256_set1_epi32(end.zero_point), _mm256_set1_ps(end.scale));
        let (lo, hi) = (_mm256_set1_ps(end.lo), _mm256_set1_ps(end.hi));
        let (r8, c8) = blocks(
            rows,
            cols,
            // SAFETY: eight bytes from `i·cols + j`, `j + 8 ≤ cols`.
            |i, j| unsafe { in8(src.as_ptr().add(i * cols + j), zp, scale, lo, hi) },
            // SAFETY: eight floats from `j·rows + i`, `i + 8 ≤ rows`.
            |j, i, v| unsafe { _mm256_storeu_ps(dst.as_mut_ptr().add(j * rows + i), v) },
        );
        scalar(rows, cols, src, dst, r8, c8, |x| end.apply(x))
    }

    /// Eight bytes at `p` through the input end (`(x − zp) · scale`, clipped).
    ///
    /// # Safety
    /// AVX2; eight bytes readable at `p`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn in8(p: *const i8, zp: __m256i, scale: __m256, lo: __m256, hi: __m256) -> __m256 {
        // SAFETY: the caller's.
        let b = unsafe { _mm_loadl_epi64(p as *const __m128i) };
        let x = _mm256_sub_epi32(_mm256_cvtepi8_epi32(b), zp);
        let v = _mm256_mul_ps(_mm256_cvtepi32_ps(x), scale);
        _mm256_min_ps(_mm256_max_ps(v, lo), hi)
    }

    /// # Safety
    /// AVX2; `src` and `dst` of one length.
    #[target_feature(enable = "avx2")]
    pub unsafe fn map_in(src: &[i8], dst: &mut [f32], end: &Int8Input) {
        let n = src.len().min(dst.len());
        let (zp, scale) = (_mm256_set1_epi32(end.zero_point), _mm256_set1_ps(end.scale));
        let (lo, hi) = (_mm256_set1_ps(end.lo), _mm256_set1_ps(end.hi));
        let n8 = n / 8 * 8;
        for i in (0..n8).step_by(8) {
            // SAFETY: `i + 8 ≤ n8 ≤ n`, inside both.
            unsafe {
                let v = in8(src.as_ptr().add(i), zp, scale, lo, hi);
                _mm256_storeu_ps(dst.as_mut_ptr().add(i), v);
            }
        }
        for (d, &x) in dst[n8..n].iter_mut().zip(&src[n8..n]) {
            *d = end.apply(x);
        }
    }

    /// # Safety
    /// AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose_out(
        rows: usize,
        cols: usize,
        src: &[f32],
        dst: &mut [i8],
        end: &Int8Output,
    ) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (lo, hi) = (_mm256_set1_ps(end.lo), _mm256_set1_ps(end.hi));
        let scale = _mm256_set1_ps(end.scale);
        let (min, max) = (_mm256_set1_ps(-1e9), _mm256_set1_ps(1e9));
        let zp = _mm256_set1_epi32(end.zero_point as i32);
        let (r8, c8) = blocks(
            rows,
            cols,
            // SAFETY: eight floats from `i·cols + j`, `j + 8 ≤ cols`.
            |i, j| unsafe { _mm256_loadu_ps(src.as_ptr().add(i * cols + j)) },
            |j, i, v| {
                let bytes = out8(v, lo, hi, scale, min, max, zp);
                // SAFETY: eight bytes from `j·rows + i`, `i + 8 ≤ rows`.
                unsafe { (dst.as_mut_ptr().add(j * rows + i) as *mut u64).write_unaligned(bytes) };
            },
        );
        scalar(rows, cols, src, dst, r8, c8, |y| end.apply(y))
    }

    /// # Safety
    /// AVX2; `end` has `cols` channels.
    #[target_feature(enable = "avx2")]
    pub unsafe fn transpose_requantize(
        rows: usize,
        cols: usize,
        src: &[f32],
        dst: &mut [i8],
        end: &Requantize,
    ) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let zp = _mm256_set1_epi32(end.zero_point);
        let (r8, c8) = blocks(
            rows,
            cols,
            // SAFETY: eight floats from `i·cols + j`, `j + 8 ≤ cols`.
            |i, j| unsafe { _mm256_loadu_ps(src.as_ptr().add(i * cols + j)) },
            |j, i, v| {
                let (bias, scale) = (_mm256_set1_epi32(end.bias[j]), _mm256_set1_ps(end.scale[j]));
                let bytes = requantize::x86::eight(v, bias, scale, zp);
                // SAFETY: eight bytes from `j·rows + i`, `i + 8 ≤ rows`.
                unsafe { (dst.as_mut_ptr().add(j * rows + i) as *mut u64).write_unaligned(bytes) };
            },
        );
        for i in 0..rows {
            let first = if i < r8 { c8 } else { 0 };
            for j in first..cols {
                dst[j * rows + i] = end.apply(src[i * cols + j], j);
            }
        }
    }

    /// Eight floats through the output end (clipped, quantized), as eight bytes.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn out8(
        v: __m256,
        lo: __m256,
        hi: __m256,
        scale: __m256,
        min: __m256,
        max: __m256,
        zp: __m256i,
    ) -> u64 {
        // `max(v, lo)` gives `lo` for NaN, as `f32::max` does.
        let c = _mm256_min_ps(_mm256_max_ps(v, lo), hi);
        let q = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm256_mul_ps(c, scale),
        );
        let q = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_max_ps(q, min), max));
        saturate_i8x8(_mm256_add_epi32(q, zp))
    }

    /// # Safety
    /// AVX2; `src` and `dst` of one length.
    #[target_feature(enable = "avx2")]
    pub unsafe fn map_out(src: &[f32], dst: &mut [i8], end: &Int8Output) {
        let n = src.len().min(dst.len());
        let (lo, hi) = (_mm256_set1_ps(end.lo), _mm256_set1_ps(end.hi));
        let scale = _mm256_set1_ps(end.scale);
        let (min, max) = (_mm256_set1_ps(-1e9), _mm256_set1_ps(1e9));
        let zp = _mm256_set1_epi32(end.zero_point as i32);
        let n8 = n / 8 * 8;
        for i in (0..n8).step_by(8) {
            // SAFETY: `i + 8 ≤ n8 ≤ n`, inside both.
            unsafe {
                let v = _mm256_loadu_ps(src.as_ptr().add(i));
                let bytes = out8(v, lo, hi, scale, min, max, zp);
                (dst.as_mut_ptr().add(i) as *mut u64).write_unaligned(bytes);
            }
        }
        for (d, &y) in dst[n8..n].iter_mut().zip(&src[n8..n]) {
            *d = end.apply(y);
        }
    }
}

/// The aarch64 builds: NEON is part of the architecture, so no detection and no `unsafe`
/// at the call.
#[cfg(target_arch = "aarch64")]
mod neon {
    use super::{scalar, Clip, Int8Input, Int8Output};
    use core::arch::aarch64::*;

    /// The 4 × 4 transpose of four rows of four floats.
    #[target_feature(enable = "neon")]
    #[inline]
    fn t4(r: [float32x4_t; 4]) -> [float32x4_t; 4] {
        let (t0, t1) = (vtrn1q_f32(r[0], r[1]), vtrn2q_f32(r[0], r[1]));
        let (t2, t3) = (vtrn1q_f32(r[2], r[3]), vtrn2q_f32(r[2], r[3]));
        let (d0, d1, d2, d3) = (
            vreinterpretq_f64_f32(t0),
            vreinterpretq_f64_f32(t1),
            vreinterpretq_f64_f32(t2),
            vreinterpretq_f64_f32(t3),
        );
        [
            vreinterpretq_f32_f64(vtrn1q_f64(d0, d2)),
            vreinterpretq_f32_f64(vtrn1q_f64(d1, d3)),
            vreinterpretq_f32_f64(vtrn2q_f64(d0, d2)),
            vreinterpretq_f32_f64(vtrn2q_f64(d1, d3)),
        ]
    }

    /// `vmaxps` / `vminps`'s clip, lane by lane: `v > lo ? v : lo`, then `c < hi ? c : hi`
    /// (NaN gives `lo`, −0 against a bound of +0 gives the bound), as [`Clip::apply`].
    #[target_feature(enable = "neon")]
    #[inline]
    fn clip(v: float32x4_t, lo: float32x4_t, hi: float32x4_t) -> float32x4_t {
        let c = vbslq_f32(vcgtq_f32(v, lo), v, lo);
        vbslq_f32(vcltq_f32(c, hi), c, hi)
    }

    /// The full 4 × 4 blocks: `load(i, j)` is `src[i][j .. j + 4]` as floats, `store(j, i,
    /// v)` writes `v` (that is `src[i .. i + 4][j]`) to `dst[j][i .. i + 4]`. Returns where
    /// the blocks stopped (rows, columns).
    #[target_feature(enable = "neon")]
    #[inline]
    fn blocks(
        rows: usize,
        cols: usize,
        load: impl Fn(usize, usize) -> float32x4_t,
        mut store: impl FnMut(usize, usize, float32x4_t),
    ) -> (usize, usize) {
        let (rows4, cols4) = (rows / 4 * 4, cols / 4 * 4);
        for i in (0..rows4).step_by(4) {
            for j in (0..cols4).step_by(4) {
                let v = t4(core::array::from_fn(|k| load(i + k, j)));
                for (k, x) in v.into_iter().enumerate() {
                    store(j + k, i, x);
                }
            }
        }
        (rows4, cols4)
    }

    /// Four floats from `s[at ..]`, or zeros past the end (never, from `blocks`).
    #[target_feature(enable = "neon")]
    #[inline]
    fn load4(s: &[f32], at: usize) -> float32x4_t {
        match s.get(at..at + 4) {
            // SAFETY: four floats in bounds; `vld1q_f32` needs no alignment.
            Some(v) => unsafe { vld1q_f32(v.as_ptr()) },
            None => vdupq_n_f32(0.0),
        }
    }

    /// Four floats to `d[at ..]` (nothing past the end: never, from `blocks`).
    #[target_feature(enable = "neon")]
    #[inline]
    fn store4(d: &mut [f32], at: usize, v: float32x4_t) {
        if let Some(out) = d.get_mut(at..at + 4) {
            // SAFETY: four floats in bounds; `vst1q_f32` needs no alignment.
            unsafe { vst1q_f32(out.as_mut_ptr(), v) }
        }
    }

    #[target_feature(enable = "neon")]
    pub fn transpose(rows: usize, cols: usize, src: &[f32], dst: &mut [f32]) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (r4, c4) = blocks(
            rows,
            cols,
            |i, j| load4(src, i * cols + j),
            |j, i, v| store4(dst, j * rows + i, v),
        );
        scalar(rows, cols, src, dst, r4, c4, |v| v)
    }

    #[target_feature(enable = "neon")]
    pub fn transpose_clip(rows: usize, cols: usize, src: &[f32], dst: &mut [f32], end: &Clip) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (lo, hi) = (vdupq_n_f32(end.lo), vdupq_n_f32(end.hi));
        let (r4, c4) = blocks(
            rows,
            cols,
            |i, j| load4(src, i * cols + j),
            |j, i, v| store4(dst, j * rows + i, clip(v, lo, hi)),
        );
        scalar(rows, cols, src, dst, r4, c4, |y| end.apply(y))
    }

    #[target_feature(enable = "neon")]
    pub fn transpose_in(rows: usize, cols: usize, src: &[i8], dst: &mut [f32], end: &Int8Input) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (zp, scale, lo, hi) = (
            vdupq_n_s32(end.zero_point),
            vdupq_n_f32(end.scale),
            vdupq_n_f32(end.lo),
            vdupq_n_f32(end.hi),
        );
        let (r4, c4) = blocks(
            rows,
            cols,
            |i, j| in4(src, i * cols + j, zp, scale, lo, hi),
            |j, i, v| store4(dst, j * rows + i, v),
        );
        scalar(rows, cols, src, dst, r4, c4, |x| end.apply(x))
    }

    #[target_feature(enable = "neon")]
    pub fn transpose_out(rows: usize, cols: usize, src: &[f32], dst: &mut [i8], end: &Int8Output) {
        let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
        let (lo, hi, scale) = (
            vdupq_n_f32(end.lo),
            vdupq_n_f32(end.hi),
            vdupq_n_f32(end.scale),
        );
        let (min, max) = (vdupq_n_f32(-1e9), vdupq_n_f32(1e9));
        let zp = vdupq_n_s32(end.zero_point as i32);
        let (r4, c4) = blocks(
            rows,
            cols,
            |i, j| load4(src, i * cols + j),
            |j, i, v| put4(dst, j * rows + i, out4(v, lo, hi, scale, min, max, zp)),
        );
        scalar(rows, cols, src, dst, r4, c4, |y| end.apply(y))
    }

    /// Four bytes of `s` from `at` through the input end: widened to i32, less the zero
    /// point, converted (exact) and scaled as the scalar end does, clipped. Zeros past the
    /// end (never, from the callers).
    #[target_feature(enable = "neon")]
    #[inline]
    fn in4(
        s: &[i8],
        at: usize,
        zp: int32x4_t,
        scale: float32x4_t,
        lo: float32x4_t,
        hi: float32x4_t,
    ) -> float32x4_t {
        let b = s.get(at..at + 4).map_or(0, |b| {
            u32::from_le_bytes([b[0] as u8, b[1] as u8, b[2] as u8, b[3] as u8])
        });
        let x = vmovl_s16(vget_low_s16(vmovl_s8(vcreate_s8(b as u64))));
        let v = vmulq_f32(vcvtq_f32_s32(vsubq_s32(x, zp)), scale);
        clip(v, lo, hi)
    }

    /// Four floats through the output end, as four bytes: `quantize_one` of the clipped
    /// value (round half to even, bounded — NaN, which the clip already turned into `lo`,
    /// would convert to 0 — truncated to i32, exact as already integral, plus the zero
    /// point, saturated to i8).
    #[target_feature(enable = "neon")]
    #[inline]
    fn out4(
        v: float32x4_t,
        lo: float32x4_t,
        hi: float32x4_t,
        scale: float32x4_t,
        min: float32x4_t,
        max: float32x4_t,
        zp: int32x4_t,
    ) -> [u8; 4] {
        let q = vrndnq_f32(vmulq_f32(clip(v, lo, hi), scale));
        let q = vcvtq_s32_f32(vminq_f32(vmaxq_f32(q, min), max));
        let q = vqmovn_s16(vcombine_s16(vqmovn_s32(vaddq_s32(q, zp)), vdup_n_s16(0)));
        vget_lane_u32::<0>(vreinterpret_u32_s8(q)).to_le_bytes()
    }

    /// Four bytes to `d[at ..]` (nothing past the end: never, from the callers).
    #[inline(always)]
    fn put4(d: &mut [i8], at: usize, bytes: [u8; 4]) {
        if let Some(out) = d.get_mut(at..at + 4) {
            for (o, b) in out.iter_mut().zip(bytes) {
                *o = b as i8;
            }
        }
    }

    #[target_feature(enable = "neon")]
    pub fn map_in(src: &[i8], dst: &mut [f32], end: &Int8Input) {
        let n = src.len().min(dst.len());
        let (zp, scale, lo, hi) = (
            vdupq_n_s32(end.zero_point),
            vdupq_n_f32(end.scale),
            vdupq_n_f32(end.lo),
            vdupq_n_f32(end.hi),
        );
        let n4 = n / 4 * 4;
        for i in (0..n4).step_by(4) {
            store4(dst, i, in4(src, i, zp, scale, lo, hi));
        }
        for (d, &x) in dst[n4..n].iter_mut().zip(&src[n4..n]) {
            *d = end.apply(x);
        }
    }

    #[target_feature(enable = "neon")]
    pub fn map_out(src: &[f32], dst: &mut [i8], end: &Int8Output) {
        let n = src.len().min(dst.len());
        let (lo, hi, scale) = (
            vdupq_n_f32(end.lo),
            vdupq_n_f32(end.hi),
            vdupq_n_f32(end.scale),
        );
        let (min, max) = (vdupq_n_f32(-1e9), vdupq_n_f32(1e9));
        let zp = vdupq_n_s32(end.zero_point as i32);
        let n4 = n / 4 * 4;
        for i in (0..n4).step_by(4) {
            put4(dst, i, out4(load4(src, i), lo, hi, scale, min, max, zp));
        }
        for (d, &y) in dst[n4..n].iter_mut().zip(&src[n4..n]) {
            *d = end.apply(y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
    use rand_xoshiro::SplitMix64;

    const SHAPES: [(usize, usize); 8] = [
        (1, 1),
        (8, 8),
        (3, 20),
        (16, 49),
        (144, 56),
        (9, 17),
        (40, 8),
        (1, 37),
    ];

    /// An int8 conv's sums, transposed and requantized: each column's own bias and scale,
    /// on one pass or through the plane copy, the same bytes.
    #[test]
    fn transposed_requantization_is_the_scalar_definition() {
        for (rows, cols) in SHAPES {
            let mut rng = SplitMix64::seed_from_u64((rows * 1000 + cols) as u64);
            let sums: Vec<f32> = (0..rows * cols)
                .map(|_| ((rng.next_u64() % (1 << 24)) as i64 - (1 << 23)) as f32)
                .collect();
            let bias = (0..cols)
                .map(|j| (j as i32 * 7919) % 30_000 - 15_000)
                .collect();
            let scale = (0..cols).map(|j| 1e-5 * (1.0 + j as f32)).collect();
            let end = Requantize::new(bias, scale, -4).unwrap();
            let mut want = vec![0i8; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    want[j * rows + i] = end.apply(sums[i * cols + j], j);
                }
            }
            let (mut got, mut planes) = (vec![0i8; rows * cols], Vec::new());
            transpose_requantize(rows, cols, &sums, &mut got, &end, &mut planes);
            assert_eq!(got, want, "{rows}×{cols}");
            // The plane path (CPUs without AVX2).
            let mut plane = vec![0f32; rows * cols];
            transpose(rows, cols, &sums, &mut plane);
            end.planes(rows, &plane, &mut got);
            assert_eq!(got, want, "{rows}×{cols} by planes");
        }
    }

    fn floats(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64::seed_from_u64(seed);
        (0..n)
            .map(|_| match rng.next_u64() % 16 {
                0 => f32::NAN,
                1 => 0.5,
                2 => -0.0,
                3 => 1e30,
                s => (rng.next_u64() >> 40) as f32 / (1u64 << 20) as f32 - 8.0 + s as f32 * 0.03,
            })
            .collect()
    }

    #[test]
    fn every_conversion_is_the_scalar_definition() {
        let din = Int8Input {
            scale: 0.037,
            zero_point: -5,
            lo: 0.0,
            hi: 6.0,
        };
        let dout = Int8Output {
            lo: 0.0,
            hi: 6.0,
            scale: 21.3,
            zero_point: -128,
        };
        for (n, &(rows, cols)) in SHAPES.iter().enumerate() {
            let len = rows * cols;
            let f = floats(len, n as u64);
            let b: Vec<i8> = (0..len).map(|i| (i * 37 % 256) as u8 as i8).collect();
            let mut t = vec![0.0f32; len];
            transpose(rows, cols, &f, &mut t);
            let mut ti = vec![0.0f32; len];
            transpose_in(rows, cols, &b, &mut ti, &din);
            let mut to = vec![0i8; len];
            transpose_out(rows, cols, &f, &mut to, &dout);
            let clip = Clip { lo: 0.0, hi: 6.0 };
            let mut tc = vec![0.0f32; len];
            transpose_clip(rows, cols, &f, &mut tc, &clip);
            let mut ic = f.clone();
            clip_in_place(&mut ic, &clip);
            assert!(ic
                .iter()
                .zip(&f)
                .all(|(c, &y)| c.to_bits() == clip.apply(y).to_bits()));
            for i in 0..rows {
                for j in 0..cols {
                    let (s, d) = (i * cols + j, j * rows + i);
                    assert_eq!(t[d].to_bits(), f[s].to_bits(), "{rows}×{cols} ({i}, {j})");
                    assert_eq!(ti[d].to_bits(), din.apply(b[s]).to_bits(), "in ({i}, {j})");
                    assert_eq!(to[d], dout.apply(f[s]), "out ({i}, {j}) of {}", f[s]);
                    assert_eq!(
                        tc[d].to_bits(),
                        clip.apply(f[s]).to_bits(),
                        "clip ({i}, {j})"
                    );
                }
            }
            let (mut mi, mut mo) = (vec![0.0f32; len], vec![0i8; len]);
            map_in(&b, &mut mi, &din);
            map_out(&f, &mut mo, &dout);
            assert!(mi
                .iter()
                .zip(&b)
                .all(|(m, &x)| m.to_bits() == din.apply(x).to_bits()));
            assert!(mo.iter().zip(&f).all(|(&m, &y)| m == dout.apply(y)));
        }
    }

    /// tract's `Max` then `Min`, spelled so: `clamp` differs from them on NaN.
    #[test]
    #[allow(clippy::manual_clamp)]
    fn the_ends_are_tracts_ops() {
        use tract_onnx::tract_core::ops::quant::quantize_linear_f32_i8;
        let din = Int8Input {
            scale: 0.05,
            zero_point: 3,
            lo: 0.0,
            hi: 6.0,
        };
        for x in i8::MIN..=i8::MAX {
            let v = (x as i32 - 3) as f32 * 0.05;
            assert_eq!(din.apply(x).to_bits(), v.max(0.0).min(6.0).to_bits());
        }
        let dout = Int8Output {
            lo: 0.0,
            hi: 6.0,
            scale: 40.0,
            zero_point: -7,
        };
        for y in (-400..400).map(|i| i as f32 * 0.0125) {
            let want = quantize_linear_f32_i8(y.max(0.0).min(6.0), 40.0, -7);
            assert_eq!(dout.apply(y), want, "{y}");
        }
    }
}
