//! x86-64 AVX2: eight records per step, by sign extension to 16 bits and `vpmaddwd`.
//!
//! Sign-extending both operands (`vpmovsxbw`) and multiplying pairs into `i32`
//! (`vpmaddwd`) is exact for every input, `-128 · -128` pairs included; the shorter
//! `vpmaddubsw` route saturates there, so it is not used.
#![allow(unsafe_code)]

use core::arch::x86_64::*;

use super::{block_by_one, Dots, Portable, BLOCK};
use crate::table::format::{entry_offset, read_u32};
use crate::table::Records;

/// The AVX2 kernel; made only where the CPU has AVX2.
#[derive(Clone, Copy)]
pub(in crate::search) struct Avx2<'q> {
    query: &'q [i8],
}

impl<'q> Avx2<'q> {
    /// `None` where the CPU lacks AVX2.
    pub(in crate::search) fn new(query: &'q [i8]) -> Option<Self> {
        std::is_x86_feature_detected!("avx2").then_some(Avx2 { query })
    }
}

impl Dots for Avx2<'_> {
    /// The portable loop, vectorised by the compiler for the caller's features (the
    /// scan variant that runs this is compiled with AVX2 or wider).
    #[inline(always)]
    fn one(&self, code: &[i8]) -> i32 {
        Portable::new(self.query).one(code)
    }

    #[inline(always)]
    fn block(&self, records: &Records<'_>, first: usize, out: &mut [i32; BLOCK]) {
        let mut score = [0.0; BLOCK];
        // SAFETY: an `Avx2` exists only where the CPU reported AVX2.
        unsafe { dots8(self.query, records, first, 0.0, out, &mut score) }
    }

    #[inline(always)]
    fn block_scores(
        &self,
        records: &Records<'_>,
        first: usize,
        q_scale: f32,
        dot: &mut [i32; BLOCK],
        score: &mut [f32; BLOCK],
    ) {
        // SAFETY: an `Avx2` exists only where the CPU reported AVX2.
        unsafe { dots8(self.query, records, first, q_scale, dot, score) }
    }
}

/// How far ahead of the block being summed a short block's records are prefetched, in
/// bytes. Measured on a Zen 5 EPYC (AVX-512) with 48 MiB tables: 2 KiB ahead left the
/// 32-, 64- and 128-byte scans waiting on memory (1.85, 1.64, 2.47 ms), 8 KiB took them to
/// 1.66, 1.35, 1.36 ms (the AVX2 EPYC of the earlier figures was tuned at 2 KiB).
const PREFETCH_AHEAD: usize = 8192;

/// Blocks longer than this many bytes prefetch the next block line by line instead,
/// as the same lines of this one are read.
const SPREAD_ABOVE: usize = 2048;

/// A hint to fetch the cache line of `bytes[at]` (past the end too: it never faults).
#[inline]
#[target_feature(enable = "avx2")]
fn prefetch(bytes: &[u8], at: usize) {
    // `wrapping_add` keeps the address computation defined past the end.
    let p = bytes.as_ptr().wrapping_add(at).cast();
    // SAFETY: a prefetch is a hint and never faults. An unsafe fn on older Rust (the
    // MSRV).
    #[allow(unused_unsafe)]
    unsafe {
        _mm_prefetch::<_MM_HINT_T0>(p)
    };
}

/// Adds to `acc[k]` the pair products of `chunks` 16-byte steps of `query` and of the
/// code at `base + k·stride` in `bytes`; `C`, where not 0, is `chunks` as a constant.
/// `spread`: prefetch the next block's lines as this block's are read.
///
/// # Safety
/// `chunks · 16 ≤ query.len()`, and `base + k·stride + chunks · 16 ≤ bytes.len()` for
/// every `k < 8`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn sum<const C: usize>(
    query: &[i8],
    bytes: &[u8],
    base: usize,
    stride: usize,
    chunks: usize,
    spread: bool,
    acc: &mut [__m256i; BLOCK],
) {
    let chunks = if C == 0 { chunks } else { C };
    for c in 0..chunks {
        let off = c * 16;
        if spread && off % 64 == 0 {
            for k in 0..BLOCK {
                prefetch(bytes, base + (BLOCK + k) * stride + off);
            }
        }
        // SAFETY: `off + 16 ≤ query.len()` (the caller's contract).
        let q = unsafe { _mm_loadu_si128(query.as_ptr().add(off).cast()) };
        let q = _mm256_cvtepi8_epi16(q);
        for (k, a) in acc.iter_mut().enumerate() {
            // SAFETY: `base + k·stride + off + 16 ≤ bytes.len()` (the caller's contract).
            let t = unsafe { _mm_loadu_si128(bytes.as_ptr().add(base + k * stride + off).cast()) };
            *a = _mm256_add_epi32(*a, _mm256_madd_epi16(_mm256_cvtepi8_epi16(t), q));
        }
    }
}

/// The dots of records `first .. first + 8` with `query`, and their scores.
#[inline]
#[target_feature(enable = "avx2")]
fn dots8(
    query: &[i8],
    records: &Records<'_>,
    first: usize,
    q_scale: f32,
    out: &mut [i32; BLOCK],
    score: &mut [f32; BLOCK],
) {
    let stride = records.stride();
    let bytes = records.bytes();
    let n = records.code_len();
    // One bounds check for the block: records `first .. first + 8` lie inside `bytes`,
    // and the query is as long as their codes. Otherwise (never, from the scan) the
    // checked per-record path.
    let in_bounds = first
        .checked_add(BLOCK)
        .and_then(|end| end.checked_mul(stride))
        .is_some_and(|end| end <= bytes.len());
    if !in_bounds || query.len() != n {
        block_by_one(&Portable::new(query), records, first, out);
        for (k, (s, &d)) in score.iter_mut().zip(out.iter()).enumerate() {
            *s = d as f32 * records.scale(first + k) * q_scale;
        }
        return;
    }
    let base = first * stride + entry_offset::CODE;
    let span = BLOCK * stride;
    let chunks = n / 16;
    // Short blocks: the whole block PREFETCH_AHEAD bytes on, now. Long ones: each line of
    // the next block as the same line of this one is read (`sum`), spread out.
    let spread = span > SPREAD_ABOVE;
    if !spread {
        for line in (0..span).step_by(64) {
            prefetch(bytes, first * stride + PREFETCH_AHEAD + line);
        }
    }
    let mut acc = [_mm256_setzero_si256(); BLOCK];
    // SAFETY (of the three calls): `chunks · 16 ≤ n = query.len()`, and record
    // `first + k`'s code is bytes `base + k·stride ..` `+ n` of `bytes`, inside it
    // (checked above: the block ends by `bytes.len()`, and a record holds its 16 fixed
    // bytes and `n` code bytes within its stride).
    unsafe {
        // The short codes of the flash format's PCA tables, unrolled.
        match chunks {
            2 => sum::<2>(query, bytes, base, stride, 2, spread, &mut acc),
            4 => sum::<4>(query, bytes, base, stride, 4, spread, &mut acc),
            _ => sum::<0>(query, bytes, base, stride, chunks, spread, &mut acc),
        }
    }
    // Eight vectors of eight partial sums -> one vector of eight totals.
    let s01 = _mm256_hadd_epi32(acc[0], acc[1]);
    let s23 = _mm256_hadd_epi32(acc[2], acc[3]);
    let s45 = _mm256_hadd_epi32(acc[4], acc[5]);
    let s67 = _mm256_hadd_epi32(acc[6], acc[7]);
    let s0123 = _mm256_hadd_epi32(s01, s23);
    let s4567 = _mm256_hadd_epi32(s45, s67);
    let lo = _mm256_permute2x128_si256::<0x20>(s0123, s4567);
    let hi = _mm256_permute2x128_si256::<0x31>(s0123, s4567);
    let mut sums = _mm256_add_epi32(lo, hi);
    let done = chunks * 16;
    if done < n {
        let q = query.get(done..).unwrap_or_default();
        let mut tail = [0i32; BLOCK];
        for (k, t) in tail.iter_mut().enumerate() {
            if let Some((code, _)) = records.code_scale(first + k) {
                *t = Portable::new(q).one(code.get(done..).unwrap_or_default());
            }
        }
        // SAFETY: `tail` holds 8 `i32`, 32 bytes; the load is unaligned.
        sums = _mm256_add_epi32(sums, unsafe { _mm256_loadu_si256(tail.as_ptr().cast()) });
    }
    // SAFETY: `out` holds 8 `i32`, 32 bytes; the store is unaligned.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), sums) };
    let at = first * stride + entry_offset::SCALE;
    let scale = |k: usize| f32::from_bits(read_u32(bytes, at + k * stride));
    let scales = _mm256_setr_ps(
        scale(0),
        scale(1),
        scale(2),
        scale(3),
        scale(4),
        scale(5),
        scale(6),
        scale(7),
    );
    // The scalar `dot as f32 * scale * q_scale`, lane by lane: the same conversion
    // (round to nearest) and the same two IEEE products.
    let s = _mm256_mul_ps(
        _mm256_mul_ps(_mm256_cvtepi32_ps(sums), scales),
        _mm256_set1_ps(q_scale),
    );
    // SAFETY: `score` holds 8 `f32`, 32 bytes; the store is unaligned.
    unsafe { _mm256_storeu_ps(score.as_mut_ptr(), s) };
}
