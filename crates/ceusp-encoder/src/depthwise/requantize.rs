//! The output end of an int8 depthwise conv (ONNX `QLinearConv` with one filter per
//! channel): the integer sum, plus the i32 bias, requantized per channel as tract's
//! quantized conv does (`Scale`, the zero point's `Add`, the clamp and cast to i8).
//!
//! The float kernels compute that sum exactly: inputs `x − x0` (|·| ≤ 255) times weights
//! `w − w0` are integers, and while `taps · 255 · max|w − w0| < 2²⁴` every partial sum is
//! an integer a float holds exactly, in any order, fused or not ([`exact_sums`]). The
//! bias is added here, in i32, because a large one would not be exact as a float.

use crate::pointwise::kernel::requantize;

/// Per output channel: the i32 bias and tract's combined scale `x_scale · w_scale /
/// y_scale`; and the output zero point.
#[derive(Clone, Debug)]
pub struct Requantize {
    /// The conv's bias, per channel.
    pub bias: Vec<i32>,
    /// The combined requantization scale, per channel.
    pub scale: Vec<f32>,
    /// The output zero point.
    pub zero_point: i32,
}

impl PartialEq for Requantize {
    fn eq(&self, o: &Self) -> bool {
        let bits = |v: &Self| v.scale.iter().map(|s| s.to_bits()).collect::<Vec<_>>();
        self.bias == o.bias && self.zero_point == o.zero_point && bits(self) == bits(o)
    }
}

impl Eq for Requantize {}

/// Whether sums of `taps` products of int8 differences (|x − x0| ≤ 255) by weights of at
/// most `max_weight` in magnitude stay exact in f32.
pub fn exact_sums(taps: usize, max_weight: u32) -> bool {
    (taps as u64) * 255 * (max_weight as u64) < (1 << 24)
}

impl Requantize {
    /// The end for `c` channels, or `None` when a length is not `c` or a scale is not finite.
    pub fn new(bias: Vec<i32>, scale: Vec<f32>, zero_point: i32) -> Option<Requantize> {
        (bias.len() == scale.len() && scale.iter().all(|s| s.is_finite())).then_some(Requantize {
            bias,
            scale,
            zero_point,
        })
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.bias.len()
    }

    /// One value of channel `c` from its exact sum (tract's arithmetic).
    #[inline(always)]
    pub fn apply(&self, sum: f32, c: usize) -> i8 {
        requantize(
            (sum as i32).wrapping_add(self.bias[c]),
            self.scale[c],
            self.zero_point,
        )
    }

    /// Channel-first: `dst[c][p]` from the sums `src[c][p]`, `hw` pixels per channel.
    pub fn planes(&self, hw: usize, src: &[f32], dst: &mut [i8]) {
        if hw == 0 {
            return;
        }
        for (c, (s, d)) in src.chunks(hw).zip(dst.chunks_mut(hw)).enumerate() {
            self.plane(c, s, d);
        }
    }

    /// One channel `c`'s plane: `dst[p]` from `src[p]` (a channel past the end is left).
    pub fn plane(&self, c: usize, src: &[f32], dst: &mut [i8]) {
        if c >= self.channels() {
            return;
        }
        let n = src.len().min(dst.len());
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            #[allow(unsafe_code)]
            unsafe {
                x86::plane(self, c, &src[..n], &mut dst[..n])
            };
            return;
        }
        plane(self, c, &src[..n], &mut dst[..n]);
    }

    /// Channel-last: `dst[p][c]` from `src[p][c]`.
    pub fn rows(&self, src: &[f32], dst: &mut [i8]) {
        let n = src.len().min(dst.len());
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            #[allow(unsafe_code)]
            unsafe {
                x86::rows(self, &src[..n], &mut dst[..n])
            };
            return;
        }
        rows(self, &src[..n], &mut dst[..n]);
    }
}

/// The portable loops (and the reference of the vector ones).
fn plane(end: &Requantize, c: usize, src: &[f32], dst: &mut [i8]) {
    for (x, y) in src.iter().zip(dst.iter_mut()) {
        *y = end.apply(*x, c);
    }
}

fn rows(end: &Requantize, src: &[f32], dst: &mut [i8]) {
    let c = end.channels();
    if c == 0 {
        return;
    }
    for (s, d) in src.chunks(c).zip(dst.chunks_mut(c)) {
        for (((x, y), &b), &sc) in s.iter().zip(d.iter_mut()).zip(&end.bias).zip(&end.scale) {
            *y = requantize((*x as i32).wrapping_add(b), sc, end.zero_point);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(super) mod x86 {
    use super::Requantize;
    use crate::lanes::x86::saturate_i8x8;
    use std::arch::x86_64::*;

    /// Eight sums of one channel or eight channels (`bias`, `scale` per lane): the scalar
    /// [`crate::pointwise::kernel::requantize`] in registers (the compiler's own
    /// vectorisation kept the saturating float-to-int casts scalar). The sums are exact
    /// integers below 2²⁴, so truncating them loses nothing.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(in crate::depthwise) fn eight(
        sums: __m256,
        bias: __m256i,
        scale: __m256,
        zero_point: __m256i,
    ) -> u64 {
        let a = _mm256_add_epi32(_mm256_cvttps_epi32(sums), bias);
        let f = _mm256_mul_ps(_mm256_cvtepi32_ps(a), scale);
        let (lo, hi) = (_mm256_set1_ps(-1e9), _mm256_set1_ps(1e9));
        // Rounds to nearest, ties to even (the default MXCSR mode Rust assumes).
        let q = _mm256_cvtps_epi32(_mm256_max_ps(_mm256_min_ps(f, hi), lo));
        saturate_i8x8(_mm256_add_epi32(q, zero_point))
    }

    /// [`super::plane`], eight pixels at a time (`c` a channel of `end`).
    #[target_feature(enable = "avx2")]
    pub unsafe fn plane(end: &Requantize, c: usize, s: &[f32], d: &mut [i8]) {
        let zp = _mm256_set1_epi32(end.zero_point);
        let (bias, scale) = (_mm256_set1_epi32(end.bias[c]), _mm256_set1_ps(end.scale[c]));
        let n = s.len().min(d.len());
        let full = n / 8 * 8;
        for i in (0..full).step_by(8) {
            // SAFETY: `i + 8 ≤ full ≤ s.len()`.
            let v = unsafe { _mm256_loadu_ps(s.as_ptr().add(i)) };
            let bytes = eight(v, bias, scale, zp).to_le_bytes();
            for (o, b) in d[i..i + 8].iter_mut().zip(bytes) {
                *o = b as i8;
            }
        }
        for i in full..n {
            d[i] = end.apply(s[i], c);
        }
    }

    /// [`super::rows`], eight channels of a pixel at a time.
    #[target_feature(enable = "avx2")]
    pub unsafe fn rows(end: &Requantize, src: &[f32], dst: &mut [i8]) {
        let c = end.channels();
        if c == 0 {
            return;
        }
        let zp = _mm256_set1_epi32(end.zero_point);
        let full = c / 8 * 8;
        for (s, d) in src.chunks(c).zip(dst.chunks_mut(c)) {
            if s.len() < c || d.len() < c {
                super::rows(end, s, d);
                continue;
            }
            for i in (0..full).step_by(8) {
                // SAFETY: `i + 8 ≤ full ≤ c`, the length of `s` and of the parameters.
                let (v, bias, scale) = unsafe {
                    (
                        _mm256_loadu_ps(s.as_ptr().add(i)),
                        _mm256_loadu_si256(end.bias.as_ptr().add(i).cast()),
                        _mm256_loadu_ps(end.scale.as_ptr().add(i)),
                    )
                };
                let bytes = eight(v, bias, scale, zp).to_le_bytes();
                for (o, b) in d[i..i + 8].iter_mut().zip(bytes) {
                    *o = b as i8;
                }
            }
            for i in full..c {
                d[i] = end.apply(s[i], i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn end(c: usize) -> Requantize {
        let bias = (0..c)
            .map(|i| (i as i32 * 7919) % 40_000 - 20_000)
            .collect();
        // Scales of every magnitude, and two that hit rounding ties exactly.
        let mut scale: Vec<f32> = (0..c).map(|i| 1e-4 * (1.0 + i as f32 * 0.37)).collect();
        scale[0] = 0.5;
        scale[c - 1] = 0.25;
        Requantize::new(bias, scale, -7).unwrap()
    }

    fn sums(n: usize) -> Vec<f32> {
        // Exact integers up to 2²⁴, of both signs.
        (0..n)
            .map(|i| ((i as i64 * 104_729) % (1 << 24) - (1 << 23)) as f32)
            .collect()
    }

    #[test]
    fn every_build_is_the_scalar_definition() {
        let (c, hw) = (37, 29);
        let (end, x) = (end(c), sums(c * hw));
        let want: Vec<i8> = (0..c * hw).map(|i| end.apply(x[i], i / hw)).collect();
        let mut got = vec![0i8; c * hw];
        end.planes(hw, &x, &mut got);
        assert_eq!(got, want);
        for (ch, (s, d)) in x.chunks(hw).zip(got.chunks_mut(hw)).enumerate() {
            plane(&end, ch, s, d);
        }
        assert_eq!(got, want);
        let want: Vec<i8> = (0..c * hw).map(|i| end.apply(x[i], i % c)).collect();
        end.rows(&x, &mut got);
        assert_eq!(got, want);
        rows(&end, &x, &mut got);
        assert_eq!(got, want);
    }

    #[test]
    fn ties_round_to_even_and_the_ends_saturate() {
        let end = Requantize::new(vec![0, 1_000_000, -1_000_000], vec![0.5, 1.0, 1.0], 3).unwrap();
        // 5 · 0.5 = 2.5 → 2, 7 · 0.5 = 3.5 → 4 (ties to even), then + 3.
        assert_eq!(end.apply(5.0, 0), 5);
        assert_eq!(end.apply(7.0, 0), 7);
        assert_eq!(end.apply(0.0, 1), 127);
        assert_eq!(end.apply(0.0, 2), -128);
    }

    #[test]
    fn sums_are_exact_only_below_two_to_the_24() {
        assert!(exact_sums(25, 128));
        assert!(exact_sums(49, 128));
        assert!(!exact_sums(600, 128));
        assert!(Requantize::new(vec![0; 2], vec![1.0], 0).is_none());
        assert!(Requantize::new(vec![0], vec![f32::NAN], 0).is_none());
    }
}
