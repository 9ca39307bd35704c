//! Vector-lane helpers the native kernels share.

/// `L` floats of `v` from `at`, unchecked in release builds (checked under
/// `debug_assertions`, which the debug test run has on): a bounds check per tap cost the
/// depthwise kernel 40 % of its time (measured, the bundled model's shapes).
///
/// Safety: `at + L <= v.len()`.
#[allow(unsafe_code)]
#[inline(always)]
pub(crate) unsafe fn lanes<const L: usize>(v: &[f32], at: usize) -> &[f32; L] {
    debug_assert!(at + L <= v.len(), "lanes {at}+{L} of {}", v.len());
    // SAFETY: in bounds (the caller's contract); `[f32; L]` has `f32`'s alignment.
    unsafe { &*v.as_ptr().add(at).cast::<[f32; L]>() }
}

/// `row` as image columns `pad_left..` of one row of a stride-2 padded plane: `phases`
/// holds its two column phases of `phase_len` floats each, and the row starts at `at` in
/// both. Padded column `c` is column `c / 2` of phase `c % 2`, so even image columns go to
/// phase `pad_left % 2` from column `pad_left / 2`, odd ones to the other phase from
/// `(pad_left + 1) / 2`.
pub(crate) fn split_into_phases(
    row: &[f32],
    phases: &mut [f32],
    phase_len: usize,
    at: usize,
    pad_left: usize,
) {
    let (first, second) = phases.split_at_mut(phase_len);
    let (evens, odds) = if pad_left.is_multiple_of(2) {
        (first, second)
    } else {
        (second, first)
    };
    let (e0, o0) = (at + pad_left / 2, at + pad_left.div_ceil(2));
    let n = row.len();
    split(
        row,
        &mut evens[e0..e0 + n.div_ceil(2)],
        &mut odds[o0..o0 + n / 2],
    );
}

/// `row`'s even elements into `evens`, odd ones into `odds` (`⌈n/2⌉` and `⌊n/2⌋` long):
/// the column split of the planar kernels at stride 2.
#[allow(unsafe_code)]
#[inline(always)]
pub(crate) fn split(row: &[f32], evens: &mut [f32], odds: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F; `split_avx512` bounds its steps by the slices.
        let k = unsafe { split_avx512(row, evens, odds) };
        return split_from(k, row, evens, odds);
    }
    split_from(0, row, evens, odds)
}

/// [`split`] from pair `k` on, element by element (the portable build, and the rest of a
/// vector one).
#[inline(always)]
fn split_from(k: usize, row: &[f32], evens: &mut [f32], odds: &mut [f32]) {
    let pairs = row.len() / 2;
    for k in k..pairs {
        evens[k] = row[2 * k];
        odds[k] = row[2 * k + 1];
    }
    if row.len() % 2 == 1 {
        evens[pairs] = row[2 * pairs];
    }
}

/// [`split`]'s first 16-pair steps with two permutes each; returns the pairs done.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f")]
fn split_avx512(row: &[f32], evens: &mut [f32], odds: &mut [f32]) -> usize {
    use core::arch::x86_64::*;
    let pairs = (row.len() / 2).min(evens.len()).min(odds.len());
    let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
    let mut k = 0;
    while k + 16 <= pairs {
        let v: &[f32; 32] = row[2 * k..2 * k + 32].try_into().unwrap();
        let (e, o): (&mut [f32; 16], &mut [f32; 16]) = (
            (&mut evens[k..k + 16]).try_into().unwrap(),
            (&mut odds[k..k + 16]).try_into().unwrap(),
        );
        // SAFETY: 32 floats read from `v`, 16 written to each of `e` and `o`.
        unsafe {
            let (a, b) = (
                _mm512_loadu_ps(v.as_ptr()),
                _mm512_loadu_ps(v.as_ptr().add(16)),
            );
            _mm512_storeu_ps(e.as_mut_ptr(), _mm512_permutex2var_ps(a, even, b));
            _mm512_storeu_ps(o.as_mut_ptr(), _mm512_permutex2var_ps(a, odd, b));
        }
        k += 16;
    }
    k
}

/// x86-64 (AVX2, AVX-512F).
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use core::arch::x86_64::*;

    /// Sixteen finite floats to i8 as [`crate::pointwise::kernel::requantize`] computes
    /// them: bounded to ±1e9 (integers, so bounding before rounding is bounding after),
    /// rounded half to even (the default MXCSR mode Rust assumes), plus the zero point,
    /// saturated by `vpmovsdb`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(crate) fn quantize_i8x16(f: __m512, zero_point: __m512i) -> __m128i {
        let (lo, hi) = (_mm512_set1_ps(-1e9), _mm512_set1_ps(1e9));
        let q = _mm512_cvtps_epi32(_mm512_max_ps(_mm512_min_ps(f, hi), lo));
        _mm512_cvtsepi32_epi8(_mm512_add_epi32(q, zero_point))
    }

    /// Eight i32 lanes saturated to i8, as the bytes of a `u64` (lane 0 lowest): the
    /// saturating packs are the clamp to `-128..=127`. (Lanes 0–3 land in the low 32
    /// bits of the low half, lanes 4–7 in those of the high half.)
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(crate) fn saturate_i8x8(q: __m256i) -> u64 {
        let q16 = _mm256_packs_epi32(q, q);
        let q8 = _mm256_packs_epi16(q16, q16);
        let low = _mm_cvtsi128_si32(_mm256_castsi256_si128(q8)) as u32;
        let high = _mm_cvtsi128_si32(_mm256_extracti128_si256::<1>(q8)) as u32;
        low as u64 | (high as u64) << 32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stride-2 split, vector and portable, at lengths around the 32-value steps.
    #[test]
    fn the_row_split_is_a_plain_deinterleave() {
        for n in [0usize, 1, 2, 31, 32, 33, 63, 64, 65, 112, 225] {
            let row: Vec<f32> = (0..n).map(|i| i as f32 + 0.5).collect();
            let (want_e, want_o): (Vec<f32>, Vec<f32>) = (
                row.iter().step_by(2).copied().collect(),
                row.iter().skip(1).step_by(2).copied().collect(),
            );
            let mut e = vec![f32::NAN; n.div_ceil(2)];
            let mut o = vec![f32::NAN; n / 2];
            split(&row, &mut e, &mut o);
            assert_eq!((&e, &o), (&want_e, &want_o), "{n}");
            e.fill(f32::NAN);
            o.fill(f32::NAN);
            split_from(0, &row, &mut e, &mut o);
            assert_eq!((&e, &o), (&want_e, &want_o), "{n}, portable");
        }
    }
}
