//! The arithmetic of [`super::NativeDepthwise`]: an undilated depthwise convolution (any
//! stride) over one channel-last image, vectorised over channels.
//!
//! Each output pixel is `bias + Σ w[tap] · x[pixel + tap]` over the taps that fall inside
//! the image (the zero padding is skipped, not multiplied). Channels go in blocks of 16
//! and 8 lanes, with fixed-size arrays the compiler keeps in vector registers; four pixels
//! of an interior row share each weight load. The loop body is compiled three times: with
//! AVX-512, with AVX2 + FMA (picked at run time on x86-64) and for the build's baseline
//! (NEON with fused multiply-add on aarch64), and each once more unfused
//! ([`nhwc_unfused`]: every product rounded before it is added, as tract does). tract's
//! own depthwise kernel is generic Rust built for the baseline, SSE2 on x86-64, which is
//! why this one pays.
//!
//! Pure Rust, no tract types: the op around it validates shapes and calls [`nhwc`], which
//! checks every slice against the geometry once; the inner loops then read lane blocks
//! unchecked (checked under `debug_assertions`, which the debug test run has on), and the
//! target-feature variants are called after the CPU reported the feature.

use crate::lanes::lanes;

/// One depthwise convolution over one `H×W×C` image (no dilation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Geometry {
    /// Channels (the innermost, contiguous axis).
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Zero rows above the image.
    pub pad_top: usize,
    /// Zero columns left of the image.
    pub pad_left: usize,
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Output height: `(h + pad_top + pad_bottom − kh) / stride_h + 1`.
    pub out_h: usize,
    /// Output width: `(w + pad_left + pad_right − kw) / stride_w + 1`.
    pub out_w: usize,
}

impl Geometry {
    /// The geometry of a stride-1 `kh×kw` kernel over `h×w×c` with the given zero
    /// padding, or `None` when a dimension is zero, the output would be empty, or a size
    /// overflows.
    pub fn new(
        c: usize,
        h: usize,
        w: usize,
        kernel: (usize, usize),
        pad_y: (usize, usize),
        pad_x: (usize, usize),
    ) -> Option<Geometry> {
        Self::strided(c, h, w, kernel, pad_y, pad_x, (1, 1))
    }

    /// [`Geometry::new`] with strides `(stride_h, stride_w)` (`None` for a zero stride).
    pub fn strided(
        c: usize,
        h: usize,
        w: usize,
        (kh, kw): (usize, usize),
        (pad_top, pad_bottom): (usize, usize),
        (pad_left, pad_right): (usize, usize),
        (stride_h, stride_w): (usize, usize),
    ) -> Option<Geometry> {
        if c == 0 || h == 0 || w == 0 || kh == 0 || kw == 0 || stride_h == 0 || stride_w == 0 {
            return None;
        }
        let padded_h = h.checked_add(pad_top)?.checked_add(pad_bottom)?;
        let padded_w = w.checked_add(pad_left)?.checked_add(pad_right)?;
        let out_h = padded_h.checked_sub(kh)? / stride_h + 1;
        let out_w = padded_w.checked_sub(kw)? / stride_w + 1;
        let g = Geometry {
            c,
            h,
            w,
            kh,
            kw,
            pad_top,
            pad_left,
            stride_h,
            stride_w,
            out_h,
            out_w,
        };
        // Every index the kernel forms must fit: slice lengths in usize, tap offsets in
        // isize.
        g.input_len()?;
        g.output_len()?;
        g.weights_len()?;
        isize::try_from(padded_h.checked_add(kh)?.checked_mul(stride_h)?).ok()?;
        isize::try_from(padded_w.checked_add(kw)?.checked_mul(stride_w)?).ok()?;
        (out_h > 0 && out_w > 0).then_some(g)
    }

    /// Floats in one input image.
    pub fn input_len(&self) -> Option<usize> {
        self.h.checked_mul(self.w)?.checked_mul(self.c)
    }

    /// Floats in one output image.
    pub fn output_len(&self) -> Option<usize> {
        self.out_h.checked_mul(self.out_w)?.checked_mul(self.c)
    }

    /// Floats in the tap-major weights, `[kh][kw][c]`.
    pub fn weights_len(&self) -> Option<usize> {
        self.kh.checked_mul(self.kw)?.checked_mul(self.c)
    }

    /// The taps `lo..hi` along one axis that land inside the image for the output whose
    /// tap 0 sits at padded position `at` (the output index times the stride).
    #[inline(always)]
    fn taps(at: usize, pad: usize, k: usize, len: usize) -> (usize, usize) {
        let first = at as isize - pad as isize; // input index of tap 0
        let lo = (-first).clamp(0, k as isize) as usize;
        let hi = (len as isize - first).clamp(lo as isize, k as isize) as usize;
        (lo, hi)
    }
}

/// Why [`nhwc`] refused its slices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeError {
    /// The input slice is not `h·w·c` long.
    Input,
    /// The weights are not `kh·kw·c` long.
    Weights,
    /// The bias is not `c` long.
    Bias,
    /// The output slice is not `out_h·out_w·c` long.
    Output,
}

/// `out[y][x][c] = bias[c] + Σ_{dy,dx} weights[dy][dx][c] · input[y+dy−pad_top][x+dx−pad_left][c]`
/// over the taps inside the image. All slices channel-last; `weights` tap-major.
/// Multiply-adds are fused where the CPU has them.
pub fn nhwc(
    g: &Geometry,
    input: &[f32],
    weights: &[f32],
    bias: &[f32],
    out: &mut [f32],
) -> Result<(), SizeError> {
    nhwc_rounded(g, input, weights, bias, out, true)
}

/// [`nhwc`] with each product rounded before it is added, in the same order (the bias,
/// then the taps row by row): tract's own `DepthWiseConv` on x86-64, bit for bit, for
/// the int8 graphs, where a float depthwise conv feeds a requantization and a last-bit
/// difference can flip an int8 step.
pub fn nhwc_unfused(
    g: &Geometry,
    input: &[f32],
    weights: &[f32],
    bias: &[f32],
    out: &mut [f32],
) -> Result<(), SizeError> {
    nhwc_rounded(g, input, weights, bias, out, false)
}

fn nhwc_rounded(
    g: &Geometry,
    input: &[f32],
    weights: &[f32],
    bias: &[f32],
    out: &mut [f32],
    fused: bool,
) -> Result<(), SizeError> {
    if Some(input.len()) != g.input_len() {
        return Err(SizeError::Input);
    }
    if Some(weights.len()) != g.weights_len() {
        return Err(SizeError::Weights);
    }
    if bias.len() != g.c {
        return Err(SizeError::Bias);
    }
    if Some(out.len()) != g.output_len() {
        return Err(SizeError::Output);
    }
    let s = Slices {
        x: input,
        w: weights,
        b: bias,
    };
    match (isa(), fused) {
        // SAFETY (four arms): `isa` found AVX-512F, or AVX2 and FMA, on this CPU.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, true) => unsafe { image_avx512(g, s, out) },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, false) => unsafe { image_avx512_unfused(g, s, out) },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2Fma, true) => unsafe { image_avx2(g, s, out) },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2Fma, false) => unsafe { image_avx2_unfused(g, s, out) },
        (Isa::Baseline, true) => image::<{ cfg!(target_arch = "aarch64") }, false>(g, s, out),
        (Isa::Baseline, false) => image::<false, false>(g, s, out),
    }
    Ok(())
}

/// The instruction sets [`nhwc`] has a build for.
#[derive(Clone, Copy)]
pub(super) enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    /// The build's target: SSE2 on x86-64, NEON with FMA on aarch64.
    Baseline,
}

/// The widest build this CPU runs.
pub(super) fn isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return Isa::Avx2Fma;
        }
    }
    Isa::Baseline
}

/// Which variant [`nhwc`] runs on this CPU (for benchmark reports).
pub fn variant() -> &'static str {
    match isa() {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => "avx512f",
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => "avx2+fma",
        Isa::Baseline if cfg!(target_arch = "aarch64") => "neon+fma",
        Isa::Baseline => "baseline",
    }
}

/// The read-only operands, sized by [`nhwc`].
#[derive(Clone, Copy)]
struct Slices<'a> {
    x: &'a [f32],
    w: &'a [f32],
    b: &'a [f32],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn image_avx512(g: &Geometry, s: Slices, out: &mut [f32]) {
    image::<true, true>(g, s, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn image_avx2(g: &Geometry, s: Slices, out: &mut [f32]) {
    image::<true, false>(g, s, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn image_avx512_unfused(g: &Geometry, s: Slices, out: &mut [f32]) {
    image::<false, true>(g, s, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn image_avx2_unfused(g: &Geometry, s: Slices, out: &mut [f32]) {
    image::<false, false>(g, s, out)
}

/// A build of the kernel over checked slices: geometry, input, weights, bias, output.
#[cfg(test)]
type Image = fn(&Geometry, &[f32], &[f32], &[f32], &mut [f32]);

/// Every build of [`nhwc`]'s kernel this CPU runs, by [`variant`]'s names, with whether
/// it fuses multiply-adds, the baseline first: what the tests compare with the baseline
/// (dispatch runs only the widest). Each panics on slices not sized for the geometry.
#[cfg(test)]
fn variants() -> Vec<(&'static str, bool, Image)> {
    fn sized<'a>(
        g: &Geometry,
        x: &'a [f32],
        w: &'a [f32],
        b: &'a [f32],
        out: &[f32],
    ) -> Slices<'a> {
        assert_eq!(Some(x.len()), g.input_len());
        assert_eq!(Some(w.len()), g.weights_len());
        assert_eq!(b.len(), g.c);
        assert_eq!(Some(out.len()), g.output_len());
        Slices { x, w, b }
    }
    const FUSED: bool = cfg!(target_arch = "aarch64");
    let baseline = if FUSED { "neon+fma" } else { "baseline" };
    #[allow(unused_mut)]
    let mut v: Vec<(&'static str, bool, Image)> = vec![(baseline, FUSED, |g, x, w, b, out| {
        image::<FUSED, false>(g, sized(g, x, w, b, out), out)
    })];
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: listed only where the CPU has AVX2 and FMA; slices sized above.
            v.push(("avx2+fma", true, |g, x, w, b, out| unsafe {
                image_avx2(g, sized(g, x, w, b, out), out)
            }));
        }
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: listed only where the CPU has AVX-512F; slices sized above.
            v.push(("avx512f", true, |g, x, w, b, out| unsafe {
                image_avx512(g, sized(g, x, w, b, out), out)
            }));
        }
    }
    v
}

/// The unfused builds ([`nhwc_unfused`]) beyond the baseline (which is unfused on x86-64).
#[cfg(test)]
fn unfused_variants() -> Vec<(&'static str, bool, Image)> {
    fn sized<'a>(g: &Geometry, x: &'a [f32], w: &'a [f32], b: &'a [f32]) -> Slices<'a> {
        assert_eq!(Some(x.len()), g.input_len());
        assert_eq!(Some(w.len()), g.weights_len());
        assert_eq!(b.len(), g.c);
        Slices { x, w, b }
    }
    #[allow(unused_mut)]
    let mut v: Vec<(&'static str, bool, Image)> =
        vec![("baseline unfused", false, |g, x, w, b, out| {
            assert_eq!(Some(out.len()), g.output_len());
            image::<false, false>(g, sized(g, x, w, b), out)
        })];
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: listed only where the CPU has AVX2; slices sized here.
            v.push(("avx2 unfused", false, |g, x, w, b, out| unsafe {
                assert_eq!(Some(out.len()), g.output_len());
                image_avx2_unfused(g, sized(g, x, w, b), out)
            }));
        }
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: listed only where the CPU has AVX-512F; slices sized here.
            v.push(("avx512f unfused", false, |g, x, w, b, out| unsafe {
                assert_eq!(Some(out.len()), g.output_len());
                image_avx512_unfused(g, sized(g, x, w, b), out)
            }));
        }
    }
    v
}

/// Pixels per block on an interior row: each weight vector is loaded once for four.
const PIXELS: usize = 4;

/// The whole image; `FMA` selects fused multiply-adds (only where they are instructions),
/// `WIDE` channel blocks of up to 64 lanes (AVX-512's 32 registers hold their
/// accumulators). Inlined into each target-feature variant, so each compiles for its own
/// vector width.
#[inline(always)]
fn image<const FMA: bool, const WIDE: bool>(g: &Geometry, s: Slices, out: &mut [f32]) {
    // Outputs whose horizontal taps all fall inside the image: `ox·stride ≥ pad_left` and
    // `ox·stride − pad_left + kw ≤ w`.
    let sx = g.stride_w;
    let interior = g.pad_left.div_ceil(sx)..(g.w + g.pad_left + sx).saturating_sub(g.kw) / sx;
    for oy in 0..g.out_h {
        let dy = Geometry::taps(oy * g.stride_h, g.pad_top, g.kh, g.h);
        let mut ox = 0;
        while ox < g.out_w {
            // SAFETY (both calls): `nhwc` sized the slices for `g`; `dy` and `dx` come
            // from `Geometry::taps`, or are the full kernel for pixels all interior.
            if interior.contains(&ox) && interior.contains(&(ox + PIXELS - 1)) {
                unsafe { channels::<FMA, WIDE, PIXELS>(g, s, out, oy, ox, dy, (0, g.kw)) };
                ox += PIXELS;
            } else {
                let dx = Geometry::taps(ox * sx, g.pad_left, g.kw, g.w);
                unsafe { channels::<FMA, WIDE, 1>(g, s, out, oy, ox, dy, dx) };
                ox += 1;
            }
        }
    }
}

/// All channels of `P` neighbouring output pixels, in blocks of 16, 8 and 1 lanes, and with
/// `WIDE` first of 64 (one pixel) or 32 lanes: more multiply-adds per tap for the loop's
/// index arithmetic, which dominated on the 7×7 and 14×14 maps, where 5×5 taps leave few
/// interior pixels. The lanes' arithmetic and order are the same in every block.
///
/// Safety: as for [`block`], less the channel bound, which this loop keeps.
#[inline(always)]
unsafe fn channels<const FMA: bool, const WIDE: bool, const P: usize>(
    g: &Geometry,
    s: Slices,
    out: &mut [f32],
    oy: usize,
    ox: usize,
    dy: (usize, usize),
    dx: (usize, usize),
) {
    let mut cb = 0;
    if WIDE && P == 1 {
        while cb + 64 <= g.c {
            unsafe { block::<FMA, 64, P>(g, s, out, (oy, ox, cb), dy, dx) };
            cb += 64;
        }
        while cb + 32 <= g.c {
            unsafe { block::<FMA, 32, P>(g, s, out, (oy, ox, cb), dy, dx) };
            cb += 32;
        }
    }
    while cb + 16 <= g.c {
        unsafe { block::<FMA, 16, P>(g, s, out, (oy, ox, cb), dy, dx) };
        cb += 16;
    }
    if cb + 8 <= g.c {
        unsafe { block::<FMA, 8, P>(g, s, out, (oy, ox, cb), dy, dx) };
        cb += 8;
    }
    while cb < g.c {
        unsafe { block::<FMA, 1, P>(g, s, out, (oy, ox, cb), dy, dx) };
        cb += 1;
    }
}

/// Channels `cb..cb+L` of output pixels `(oy, ox..ox+P)`, over taps `dy.0..dy.1 ×
/// dx.0..dx.1`.
///
/// Safety: the slices are sized for `g` ([`nhwc`] checks), `cb + L ≤ c`, and the tap
/// ranges keep every input row `oy·stride_h + dy − pad_top` in `0..h` and column
/// `(ox + p)·stride_w + dx − pad_left` in `0..w`: what `Geometry::taps` computes, and what
/// the interior test in `image` guarantees for the P pixels sharing one range.
#[inline(always)]
unsafe fn block<const FMA: bool, const L: usize, const P: usize>(
    g: &Geometry,
    s: Slices,
    out: &mut [f32],
    (oy, ox, cb): (usize, usize, usize),
    dy: (usize, usize),
    dx: (usize, usize),
) {
    // SAFETY (all `lanes` calls): the indices below are in bounds by the contract above.
    let mut acc = [unsafe { *lanes::<L>(s.b, cb) }; P];
    for ty in dy.0..dy.1 {
        let row = (oy * g.stride_h + ty - g.pad_top) * g.w;
        for tx in dx.0..dx.1 {
            let wv = unsafe { lanes::<L>(s.w, (ty * g.kw + tx) * g.c + cb) };
            for (p, a) in acc.iter_mut().enumerate() {
                let col = (ox + p) * g.stride_w + tx - g.pad_left;
                let xv = unsafe { lanes::<L>(s.x, (row + col) * g.c + cb) };
                for l in 0..L {
                    a[l] = if FMA {
                        wv[l].mul_add(xv[l], a[l])
                    } else {
                        wv[l] * xv[l] + a[l]
                    };
                }
            }
        }
    }
    for (p, a) in acc.iter().enumerate() {
        let at = (oy * g.out_w + ox + p) * g.c + cb;
        out[at..at + L].copy_from_slice(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
    use rand_xoshiro::SplitMix64;

    /// 24 random bits as a float in [-1, 1).
    fn unit(bits: u64) -> f32 {
        (bits >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }

    /// The definition, term by term, in f64.
    fn reference(g: &Geometry, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; g.output_len().unwrap()];
        for oy in 0..g.out_h {
            for ox in 0..g.out_w {
                for c in 0..g.c {
                    let mut acc = b[c] as f64;
                    for ty in 0..g.kh {
                        for tx in 0..g.kw {
                            let iy = (oy * g.stride_h + ty) as isize - g.pad_top as isize;
                            let ix = (ox * g.stride_w + tx) as isize - g.pad_left as isize;
                            if (0..g.h as isize).contains(&iy) && (0..g.w as isize).contains(&ix) {
                                let xi = (iy as usize * g.w + ix as usize) * g.c + c;
                                acc += w[(ty * g.kw + tx) * g.c + c] as f64 * x[xi] as f64;
                            }
                        }
                    }
                    out[(oy * g.out_w + ox) * g.c + c] = acc as f32;
                }
            }
        }
        out
    }

    fn noise(n: usize, seed: u32) -> Vec<f32> {
        let mut rng = SplitMix64::seed_from_u64(seed.into());
        (0..n).map(|_| unit(rng.next_u64())).collect()
    }

    /// (c, h, w, k, pads): ConvNeXt's 7×7 "same" on maps wider and narrower than the
    /// kernel, channel counts off the 16/8 blocks, asymmetric and oversized padding.
    type Case = (
        usize,
        usize,
        usize,
        (usize, usize),
        (usize, usize),
        (usize, usize),
    );
    const BORDER_CASES: [Case; 7] = [
        (40, 10, 12, (7, 7), (3, 3), (3, 3)),
        (320, 5, 5, (7, 7), (3, 3), (3, 3)),
        (27, 9, 3, (7, 7), (3, 3), (3, 3)),
        (5, 1, 1, (7, 7), (3, 3), (3, 3)),
        (24, 8, 11, (3, 5), (0, 2), (1, 3)),
        (17, 6, 6, (3, 3), (0, 0), (0, 0)),
        (9, 4, 4, (2, 2), (5, 0), (0, 6)),
    ];

    #[test]
    #[cfg_attr(
        miri,
        ignore = "minutes under Miri; every_variant_on_every_border_case runs there"
    )]
    fn matches_the_definition_on_every_border_case() {
        for (i, &(c, h, w, k, py, px)) in BORDER_CASES.iter().enumerate() {
            let g = Geometry::new(c, h, w, k, py, px).unwrap();
            let x = noise(g.input_len().unwrap(), 3 * i as u32 + 1);
            let wt = noise(g.weights_len().unwrap(), 3 * i as u32 + 2);
            let b = noise(c, 3 * i as u32 + 3);
            let mut out = vec![f32::NAN; g.output_len().unwrap()];
            nhwc(&g, &x, &wt, &b, &mut out).unwrap();
            let want = reference(&g, &x, &wt, &b);
            let worst = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "case {i} {g:?}: max |Δ| {worst}");
        }
    }

    #[test]
    fn refuses_wrong_sizes_and_empty_geometries() {
        let g = Geometry::new(8, 4, 4, (3, 3), (1, 1), (1, 1)).unwrap();
        let (x, w, b) = (vec![0.0; 128], vec![0.0; 72], vec![0.0; 8]);
        let mut out = vec![0.0; 128];
        assert_eq!(nhwc(&g, &x[1..], &w, &b, &mut out), Err(SizeError::Input));
        assert_eq!(nhwc(&g, &x, &w[1..], &b, &mut out), Err(SizeError::Weights));
        assert_eq!(nhwc(&g, &x, &w, &b[1..], &mut out), Err(SizeError::Bias));
        assert_eq!(nhwc(&g, &x, &w, &b, &mut out[1..]), Err(SizeError::Output));
        assert!(Geometry::new(8, 2, 2, (7, 7), (0, 0), (0, 0)).is_none());
        assert!(Geometry::new(0, 2, 2, (1, 1), (0, 0), (0, 0)).is_none());
        assert!(Geometry::new(usize::MAX, 2, 2, (1, 1), (0, 0), (0, 0)).is_none());
    }

    /// The variants a CPU with these features must run, asked independently of
    /// [`variants`].
    fn expected_variants() -> Vec<&'static str> {
        #[allow(unused_mut)]
        let mut v = vec![if cfg!(target_arch = "aarch64") {
            "neon+fma"
        } else {
            "baseline"
        }];
        #[cfg(target_arch = "x86_64")]
        for (feature, name) in [
            (
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
                "avx2+fma",
            ),
            (std::is_x86_feature_detected!("avx512f"), "avx512f"),
        ] {
            if feature {
                v.push(name);
            }
        }
        v
    }

    #[test]
    fn variants_are_the_cpus() {
        let names: Vec<_> = variants().iter().map(|v| v.0).collect();
        println!("depthwise kernel variants run on this CPU: {names:?}");
        assert_eq!(names, expected_variants());
        assert_eq!(names.last(), Some(&variant()), "dispatch picks the widest");
    }

    /// The definition in the kernel's own order: the bias, then the taps inside the image
    /// row by row, each added with one rounding (`fused`) or two. Every build must give
    /// these very bits: no build reorders the sum, only the lanes differ. Also returns
    /// `|bias| + Σ |w·x|` per output, for the rounding bound between fused and not.
    fn in_kernel_order(
        g: &Geometry,
        x: &[f32],
        w: &[f32],
        b: &[f32],
        fused: bool,
    ) -> (Vec<f32>, Vec<f64>) {
        let mut out = vec![0f32; g.output_len().unwrap()];
        let mut mass = vec![0f64; out.len()];
        for oy in 0..g.out_h {
            for ox in 0..g.out_w {
                for c in 0..g.c {
                    let (mut acc, mut m) = (b[c], b[c].abs() as f64);
                    for ty in 0..g.kh {
                        for tx in 0..g.kw {
                            let iy = (oy * g.stride_h + ty) as isize - g.pad_top as isize;
                            let ix = (ox * g.stride_w + tx) as isize - g.pad_left as isize;
                            if (0..g.h as isize).contains(&iy) && (0..g.w as isize).contains(&ix) {
                                let xv = x[(iy as usize * g.w + ix as usize) * g.c + c];
                                let wv = w[(ty * g.kw + tx) * g.c + c];
                                acc = if fused {
                                    wv.mul_add(xv, acc)
                                } else {
                                    wv * xv + acc
                                };
                                m += (wv as f64 * xv as f64).abs();
                            }
                        }
                    }
                    out[(oy * g.out_w + ox) * g.c + c] = acc;
                    mass[(oy * g.out_w + ox) * g.c + c] = m;
                }
            }
        }
        (out, mass)
    }

    /// Same bits, any NaN matching any NaN (payloads are not specified).
    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    /// Every variant on one case: bit for bit the definition in its order with its own
    /// fusion; and the fused builds within the rounding bound of the unfused baseline.
    ///
    /// The bound: a sum of n terms (bias and taps) each rounded once or twice per step is
    /// within γ_n·Σ|terms| of the exact sum (γ_n = n·u / (1 − n·u), u = 2⁻²⁴; Higham,
    /// *Accuracy and Stability*, §3.1), so two such sums are within 2·γ_(2n) of each
    /// other (2n: the unfused one rounds twice per term).
    fn check_all(g: &Geometry, x: &[f32], w: &[f32], b: &[f32]) -> Vec<&'static str> {
        let (fused, mass) = in_kernel_order(g, x, w, b, true);
        let (unfused, _) = in_kernel_order(g, x, w, b, false);
        let mut ran = Vec::new();
        for (name, fma, run) in variants().into_iter().chain(unfused_variants()) {
            let mut out = vec![f32::from_bits(0x7fc0_dead); g.output_len().unwrap()];
            run(g, x, w, b, &mut out);
            let want = if fma { &fused } else { &unfused };
            for (i, (&got, &want)) in out.iter().zip(want).enumerate() {
                assert!(
                    same(got, want),
                    "{name} {g:?}: output {i} is {got:e}, the definition {want:e}"
                );
            }
            if !name.ends_with("unfused") {
                ran.push(name);
            }
        }
        let n = (g.kh * g.kw + 1) as f64 * 2.0;
        let u = f64::powi(2.0, -24);
        let gamma = n * u / (1.0 - n * u);
        for ((&f, &nf), &m) in fused.iter().zip(&unfused).zip(&mass) {
            if f.is_finite() && nf.is_finite() && m.is_finite() {
                let d = (f as f64 - nf as f64).abs();
                assert!(
                    d <= 2.0 * gamma * m + f64::from(f32::from_bits(1)),
                    "fused {f:e} unfused {nf:e}: {d:e} > 2γ·{m:e}"
                );
            }
        }
        ran
    }

    /// Values from a seed: mostly in [-1, 1); with `extremes`, also ±0, subnormals,
    /// values whose products overflow, ±∞ and NaN.
    fn values(n: usize, seed: u64, extremes: bool) -> Vec<f32> {
        let mut rng = SplitMix64::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let s = rng.next_u64();
                let unit = unit(s);
                if !extremes {
                    return unit;
                }
                match s % 16 {
                    0 => -0.0,
                    1 => unit * f32::MIN_POSITIVE, // subnormal
                    2 => unit * 3e38,
                    3 => f32::INFINITY,
                    4 => f32::NAN,
                    5 => unit * 1e20,
                    _ => unit,
                }
            })
            .collect()
    }

    #[test]
    fn every_variant_on_every_border_case() {
        // The border cases, plus channel counts one off each lane block.
        let lane_cases = [
            (1, 3, 9, (1, 1), (0, 0), (0, 0)),
            (7, 2, 13, (1, 7), (0, 0), (3, 3)),
            (15, 5, 8, (3, 3), (1, 1), (1, 1)),
            (16, 5, 8, (3, 3), (1, 1), (1, 1)),
            (33, 3, 4, (7, 7), (3, 3), (3, 3)),
        ];
        // Under Miri (pointer checks of the baseline; values do not matter there), small
        // maps that still take every lane block (16, 8, 1), the four-pixel interior
        // blocks, asymmetric and oversized padding, a map smaller than the kernel.
        let small = [
            (25, 4, 7, (3, 3), (1, 1), (1, 1)),
            (17, 3, 9, (2, 4), (0, 1), (3, 0)),
            (8, 1, 1, (7, 7), (3, 3), (3, 3)),
            (9, 2, 3, (3, 3), (5, 0), (0, 6)),
        ];
        let cases: Vec<_> = BORDER_CASES.iter().chain(&lane_cases).copied().collect();
        let cases: &[_] = if cfg!(miri) { &small } else { &cases };
        for (i, &(c, h, w, k, py, px)) in cases.iter().enumerate() {
            let g = Geometry::new(c, h, w, k, py, px).unwrap();
            for extremes in [false, true]
                .into_iter()
                .take(if cfg!(miri) { 1 } else { 2 })
            {
                let seed = 1 + i as u64 * 3 + extremes as u64;
                let x = values(g.input_len().unwrap(), seed, extremes);
                let wt = values(g.weights_len().unwrap(), seed + 100, extremes);
                let b = values(c, seed + 200, extremes);
                let ran = check_all(&g, &x, &wt, &b);
                assert_eq!(ran, expected_variants());
            }
        }
    }

    /// Strides: EfficientNet-Lite's stride-2 3×3 and 5×5 "same" convs, odd sizes, unequal
    /// strides, a stride past the kernel.
    #[test]
    fn every_variant_on_strided_cases() {
        type Strided = (
            usize,
            usize,
            usize,
            (usize, usize),
            (usize, usize),
            (usize, usize),
            (usize, usize),
        );
        let cases: [Strided; 6] = [
            (96, 12, 12, (3, 3), (1, 1), (1, 1), (2, 2)),
            (144, 9, 10, (5, 5), (2, 2), (2, 2), (2, 2)),
            (17, 7, 7, (3, 3), (1, 1), (1, 1), (2, 2)),
            (8, 5, 11, (5, 5), (2, 2), (2, 2), (2, 1)),
            (9, 4, 9, (2, 2), (0, 1), (1, 0), (3, 2)),
            (24, 13, 17, (3, 3), (0, 0), (0, 0), (4, 4)),
        ];
        let cases = if cfg!(miri) { &cases[2..4] } else { &cases[..] };
        for (i, &(c, h, w, k, py, px, st)) in cases.iter().enumerate() {
            let g = Geometry::strided(c, h, w, k, py, px, st).unwrap();
            let (pad_h, pad_w) = (h + py.0 + py.1, w + px.0 + px.1);
            assert_eq!(
                (g.out_h, g.out_w),
                ((pad_h - k.0) / st.0 + 1, (pad_w - k.1) / st.1 + 1)
            );
            let seed = 500 + i as u64;
            let x = values(g.input_len().unwrap(), seed, false);
            let wt = values(g.weights_len().unwrap(), seed + 100, false);
            let b = values(c, seed + 200, false);
            assert_eq!(check_all(&g, &x, &wt, &b), expected_variants());
        }
        assert!(Geometry::strided(8, 4, 4, (3, 3), (1, 1), (1, 1), (0, 1)).is_none());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: if cfg!(miri) { 4 } else { 256 },
            ..Default::default()
        })]
        #[test]
        fn every_variant_matches_the_baseline(
            // Under Miri, small maps (every lane block and border still turns up).
            c in proptest::prop_oneof![1usize..=40, proptest::sample::select(vec![1usize, 7, 8, 9, 15, 16, 17, 23, 24, 25, 31, 32, 33])],
            (h, w) in if cfg!(miri) { (1usize..=5, 1usize..=5) } else { (1usize..=12, 1usize..=12) },
            (kh, kw) in if cfg!(miri) { (1usize..=4, 1usize..=4) } else { (1usize..=7, 1usize..=7) },
            pads in proptest::array::uniform4(0usize..=if cfg!(miri) { 3 } else { 7 }),
            strides in (1usize..=3, 1usize..=3),
            seed in proptest::prelude::any::<u64>(),
            extremes in proptest::prelude::any::<bool>(),
        ) {
            let Some(g) = Geometry::strided(c, h, w, (kh, kw), (pads[0], pads[1]), (pads[2], pads[3]), strides) else {
                return Ok(());
            };
            let x = values(g.input_len().unwrap(), seed, extremes);
            let wt = values(g.weights_len().unwrap(), seed ^ 0x9e37_79b9, extremes);
            let b = values(c, seed ^ 0x7f4a_7c15, extremes);
            check_all(&g, &x, &wt, &b);
        }
    }
}
