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

/// x86-64 (AVX2).
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use core::arch::x86_64::*;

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
