//! [`NativeQuantizeI8`]: `f32 → i8` quantization (ONNX `QuantizeLinear`) vectorised for
//! the CPU it runs on, in place of tract's element-wise `QuantizeLinearI8`.
//!
//! tract rounds half to even with a bit trick in generic Rust built for the baseline
//! (SSE2 on x86-64, which has no rounding instruction). This op computes the same integers
//! (half to even, then the zero point, saturated): on x86-64 with the conversion of
//! AVX-512 or AVX2 in its default rounding and their saturating narrowing, picked at run
//! time; elsewhere as the compiler vectorises the scalar definition (NEON's `frintn` and
//! saturating `fcvtzs`). The rewrite [`super::rewrite::native_quantize`] places it after
//! tract's own fusions, on the quantizers those left.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

/// `y = saturate_i8(round_half_even(x · scale) + zero_point)`; `scale` is the inverse of
/// the ONNX scale, as in tract's `QuantizeLinearI8`. NaN maps to the zero point.
#[derive(Clone, Debug)]
pub struct NativeQuantizeI8 {
    /// Multiplier (1 / the ONNX scale).
    pub scale: f32,
    /// Zero point.
    pub zero_point: i8,
}

impl PartialEq for NativeQuantizeI8 {
    fn eq(&self, other: &Self) -> bool {
        self.scale.to_bits() == other.scale.to_bits() && self.zero_point == other.zero_point
    }
}

impl Eq for NativeQuantizeI8 {}

impl Op for NativeQuantizeI8 {
    fn name(&self) -> StaticName {
        "NativeQuantizeI8".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "scale: {} zero_point: {}",
            self.scale, self.zero_point
        )])
    }

    op_as_typed_op!();
}

impl EvalOp for NativeQuantizeI8 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let x = input.try_as_plain_ram()?.as_slice::<f32>()?;
        let mut output = Tensor::zero::<i8>(input.shape())?;
        let mut view = output.try_as_plain_ram_mut()?;
        quantize_i8(x, self.scale, self.zero_point, view.as_slice_mut::<i8>()?);
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeQuantizeI8 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativeQuantizeI8 takes one input, got {}", inputs.len())
        };
        ensure!(
            input.datum_type == f32::datum_type(),
            "NativeQuantizeI8 quantizes f32, got {:?}",
            input.datum_type
        );
        Ok(tvec!(i8::fact(input.shape.clone())))
    }

    as_op!();
}

/// [`NativeQuantizeI8`]'s arithmetic over `xs.len().min(ys.len())` elements.
pub fn quantize_i8(xs: &[f32], scale: f32, zero_point: i8, ys: &mut [i8]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { quantize_avx512(xs, scale, zero_point, ys) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            return unsafe { quantize_avx2(xs, scale, zero_point, ys) };
        }
    }
    quantize(xs, scale, zero_point, ys)
}

/// 16 at a time: NaN products set to 0, then [`crate::lanes::x86::quantize_i8x16`]
/// (bounded, rounded half to even, the zero point, saturated). The compiler's own loop
/// took about 1 ns an element (Rust's saturating `as i32` does not vectorise on x86).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
fn quantize_avx512(xs: &[f32], scale: f32, zero_point: i8, ys: &mut [i8]) {
    use std::arch::x86_64::*;
    let n = xs.len().min(ys.len());
    let full = n / 16 * 16;
    let s = _mm512_set1_ps(scale);
    let z = _mm512_set1_epi32(zero_point as i32);
    for i in (0..full).step_by(16) {
        // SAFETY: `i + 16 ≤ full ≤ xs.len()`.
        let v = _mm512_mul_ps(unsafe { _mm512_loadu_ps(xs.as_ptr().add(i)) }, s);
        let ordered = _mm512_cmp_ps_mask::<_CMP_ORD_Q>(v, v);
        let b = crate::lanes::x86::quantize_i8x16(_mm512_maskz_mov_ps(ordered, v), z);
        // SAFETY: `i + 16 ≤ full ≤ ys.len()`.
        unsafe { _mm_storeu_si128(ys.as_mut_ptr().add(i).cast(), b) };
    }
    quantize(&xs[full..n], scale, zero_point, &mut ys[full..n]);
}

/// [`quantize_avx512`]'s arithmetic, 32 at a time, narrowed by two saturating packs and a
/// permute that undoes their lane interleave.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
fn quantize_avx2(xs: &[f32], scale: f32, zero_point: i8, ys: &mut [i8]) {
    use std::arch::x86_64::*;
    let n = xs.len().min(ys.len());
    let full = n / 32 * 32;
    let (s, lo, hi) = (
        _mm256_set1_ps(scale),
        _mm256_set1_ps(-1e9),
        _mm256_set1_ps(1e9),
    );
    let z = _mm256_set1_epi32(zero_point as i32);
    let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    for i in (0..full).step_by(32) {
        let q = |k: usize| {
            // SAFETY: `i + 8 · k + 8 ≤ full ≤ xs.len()`.
            let v = _mm256_mul_ps(unsafe { _mm256_loadu_ps(xs.as_ptr().add(i + 8 * k)) }, s);
            let ordered = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_ORD_Q>(v, v));
            let r = _mm256_cvtps_epi32(_mm256_max_ps(_mm256_min_ps(v, hi), lo));
            _mm256_add_epi32(_mm256_and_si256(r, ordered), z)
        };
        let (ab, cd) = (
            _mm256_packs_epi32(q(0), q(1)),
            _mm256_packs_epi32(q(2), q(3)),
        );
        let b = _mm256_permutevar8x32_epi32(_mm256_packs_epi16(ab, cd), order);
        // SAFETY: `i + 32 ≤ full ≤ ys.len()`.
        unsafe { _mm256_storeu_si256(ys.as_mut_ptr().add(i).cast(), b) };
    }
    quantize(&xs[full..n], scale, zero_point, &mut ys[full..n]);
}

/// A build of [`quantize_i8`].
#[cfg(test)]
type Quantize = fn(&[f32], f32, i8, &mut [i8]);

/// Every build of [`quantize_i8`] this CPU runs, the baseline first (SSE2 on x86-64, NEON
/// on aarch64): what the tests compare with the baseline (dispatch runs only the widest).
#[cfg(test)]
fn variants() -> Vec<(&'static str, Quantize)> {
    #[allow(unused_mut)]
    let mut v: Vec<(&'static str, Quantize)> =
        vec![("baseline", |xs, s, zp, ys| quantize(xs, s, zp, ys))];
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: listed only where the CPU has AVX2.
            v.push(("avx2", |xs, s, zp, ys| unsafe {
                quantize_avx2(xs, s, zp, ys)
            }));
        }
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: listed only where the CPU has AVX-512F.
            v.push(("avx512f", |xs, s, zp, ys| unsafe {
                quantize_avx512(xs, s, zp, ys)
            }));
        }
    }
    v
}

#[inline(always)]
fn quantize(xs: &[f32], scale: f32, zero_point: i8, ys: &mut [i8]) {
    for (x, y) in xs.iter().zip(ys) {
        *y = quantize_one(*x, scale, zero_point);
    }
}

/// One value of [`NativeQuantizeI8`]: `saturate_i8(round_half_even(x · scale) + zero_point)`.
#[inline(always)]
pub fn quantize_one(x: f32, scale: f32, zero_point: i8) -> i8 {
    // Bounded before the conversion so the zero point cannot overflow the i32 (tract
    // wraps there); NaN converts to 0, i.e. the zero point, as in tract.
    let q = (x * scale).round_ties_even().clamp(-1e9, 1e9) as i32 + zero_point as i32;
    q.clamp(-128, 127) as i8
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::tract_core::ops::quant::quantize_linear_f32_i8;

    #[test]
    fn same_integers_as_tract() {
        let mut xs: Vec<f32> = (-4000..4000).map(|i| i as f32 * 0.0625).collect();
        // Ties at every half step, both signs; far beyond the i8 range (tract's own
        // function overflows its i32 for products past 2^31, so not those).
        xs.extend([0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 1e6, -1e6, 0.0, -0.0]);
        for (scale, zp) in [(1.0, 0i8), (21.388988, 0), (0.37, -3), (4.0, 17)] {
            let mut ys = vec![0i8; xs.len()];
            quantize_i8(&xs, scale, zp, &mut ys);
            for (x, y) in xs.iter().zip(&ys) {
                assert_eq!(
                    *y,
                    quantize_linear_f32_i8(*x, scale, zp as i32),
                    "x {x} scale {scale} zp {zp}"
                );
            }
        }
        let mut y = [1i8; 5];
        let odd = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
        ];
        quantize_i8(&odd, 1.0, 5, &mut y);
        assert_eq!(y, [5, 127, -128, 127, -128]);
    }

    /// The variants a CPU with these features must run, asked independently of
    /// [`variants`].
    fn expected_variants() -> Vec<&'static str> {
        #[allow(unused_mut)]
        let mut v = vec!["baseline"];
        #[cfg(target_arch = "x86_64")]
        for (feature, name) in [
            (std::is_x86_feature_detected!("avx2"), "avx2"),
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
        println!("NativeQuantizeI8 variants run on this CPU: {names:?}");
        assert_eq!(names, expected_variants());
    }

    /// Lengths around 4-, 8- and 16-lane vectors (and their unrolled pairs).
    const AWKWARD: [usize; 17] = [0, 1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65];

    /// Every variant against the baseline, integer for integer, over `xs` and each
    /// awkward prefix of it; `ys` one longer, so the element past `xs` must stay as it was.
    fn check_all(xs: &[f32], scale: f32, zp: i8) {
        let mut want = vec![0x55i8; xs.len() + 1];
        quantize(xs, scale, zp, &mut want);
        assert_eq!(want[xs.len()], 0x55);
        for (name, run) in variants() {
            let mut got = vec![0x55i8; xs.len() + 1];
            run(xs, scale, zp, &mut got);
            assert_eq!(
                got,
                want,
                "{name}: {} elements, scale {scale:e}, zp {zp}",
                xs.len()
            );
            for &len in AWKWARD.iter().filter(|&&l| l <= xs.len()) {
                // Also the shorter of two slices bounds the work: here `ys`.
                let mut got = vec![0x55i8; len];
                run(xs, scale, zp, &mut got);
                assert_eq!(
                    got,
                    want[..len],
                    "{name}: {len} outputs, scale {scale:e}, zp {zp}"
                );
            }
        }
    }

    #[test]
    fn every_variant_on_ties_and_extremes() {
        let mut xs: Vec<f32> = (-300..300).map(|i| i as f32 * 0.5).collect();
        xs.extend([
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE / 4.0, // subnormal
            0.0,
            -0.0,
            127.5,
            -128.5,
            126.5,
            -127.5,
            2e9,
            -2e9,
            0.49999997,
            -0.49999997,
        ]);
        for (scale, zp) in [
            (1.0, 0),
            (1.0, 127),
            (1.0, -128),
            (21.388988, -5),
            (1e30, 1),
            (1e-30, -1),
        ] {
            check_all(&xs, scale, zp);
        }
    }

    /// Any f32 at all: every class (NaN, ±∞, subnormals, ±0) turns up.
    fn any_f32() -> impl proptest::strategy::Strategy<Value = f32> {
        use proptest::prelude::*;
        prop_oneof![
            4 => -300.0f32..300.0,
            1 => proptest::num::f32::ANY,
            // Exact halves: the ties.
            1 => (-600i32..600).prop_map(|i| i as f32 * 0.5),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: if cfg!(miri) { 4 } else { 256 },
            ..Default::default()
        })]
        #[test]
        fn every_variant_matches_the_baseline(
            xs in proptest::collection::vec(any_f32(), 0..if cfg!(miri) { 40 } else { 200 }),
            scale in proptest::prop_oneof![0.001f32..100.0, proptest::num::f32::POSITIVE | proptest::num::f32::NORMAL],
            zp in proptest::prelude::any::<i8>(),
        ) {
            check_all(&xs, scale, zp);
            // And tract's own integers wherever its i32 cannot overflow.
            let mut ys = vec![0i8; xs.len()];
            quantize_i8(&xs, scale, zp, &mut ys);
            for (x, y) in xs.iter().zip(&ys) {
                if (x * scale).abs() < 1e9 {
                    proptest::prop_assert_eq!(*y, quantize_linear_f32_i8(*x, scale, zp as i32), "x {} scale {}", x, scale);
                }
            }
        }
    }
}
