//! [`NativeLut`]: a 256-entry byte lookup table (what tract folds an int8 GELU into, as in
//! the ConvNeXt int8 models) run 64 bytes at a time with AVX-512 VBMI's two-table byte
//! permute, in place of tract's `LookupTable`.
//!
//! tract looks the bytes up one at a time. With VBMI (`vpermi2b`) two permutes pick
//! from the table's low and high halves and the index's top bit blends them. Without
//! VBMI (or off x86-64) the lookup is the plain indexed loop. The rewrite
//! [`super::rewrite::native_lut`] places it after tract's own fusions.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

/// `y = table[x as u8]`, for `i8` or `u8` tensors (the output has the input's type).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NativeLut {
    /// The 256 output bytes, indexed by the input byte.
    pub table: [u8; 256],
}

impl Op for NativeLut {
    fn name(&self) -> StaticName {
        "NativeLut".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("kernel {}", variant())])
    }

    op_as_typed_op!();
}

impl EvalOp for NativeLut {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let dt = input.datum_type();
        ensure!(
            dt.unquantized() == i8::datum_type() || dt.unquantized() == u8::datum_type(),
            "NativeLut takes i8 or u8, got {dt:?}"
        );
        let mut output = input.into_tensor();
        let mut view = output.try_as_plain_ram_mut()?;
        lookup(&self.table, view.as_bytes_mut());
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeLut {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativeLut takes one input, got {}", inputs.len())
        };
        let dt = input.datum_type.unquantized();
        ensure!(
            dt == i8::datum_type() || dt == u8::datum_type(),
            "NativeLut takes i8 or u8, got {:?}",
            input.datum_type
        );
        Ok(tvec!(input.datum_type.fact(input.shape.clone())))
    }

    as_op!();
}

/// Which variant [`lookup`] runs on this CPU.
pub fn variant() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if vbmi::available() {
        return "avx512vbmi";
    }
    "scalar"
}

/// Replaces each byte of `bytes` by its table entry.
pub fn lookup(table: &[u8; 256], bytes: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if vbmi::available() {
        return vbmi::lookup(table, bytes);
    }
    scalar(table, bytes)
}

fn scalar(table: &[u8; 256], bytes: &mut [u8]) {
    for b in bytes {
        *b = table[*b as usize];
    }
}

/// A build of [`lookup`].
#[cfg(test)]
type Lookup = fn(&[u8; 256], &mut [u8]);

/// Every build of [`lookup`] this CPU runs, by [`variant`]'s names, the scalar baseline
/// first: what the tests compare with the baseline (dispatch alone runs only the widest).
#[cfg(test)]
fn variants() -> Vec<(&'static str, Lookup)> {
    #[allow(unused_mut)]
    let mut v: Vec<(&'static str, Lookup)> = vec![("scalar", scalar)];
    #[cfg(target_arch = "x86_64")]
    if vbmi::available() {
        v.push(("avx512vbmi", vbmi::lookup));
    }
    v
}

// The AVX-512 intrinsics are stable since Rust 1.89, past the core's MSRV (1.81) but not
// the `tract` feature's: tract-core itself needs 1.91.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code, clippy::incompatible_msrv)]
mod vbmi {
    use std::arch::x86_64::*;

    pub(super) fn available() -> bool {
        std::is_x86_feature_detected!("avx512vbmi") && std::is_x86_feature_detected!("avx512bw")
    }

    /// [`super::lookup`] on AVX-512 VBMI; the caller checked [`available`].
    pub(super) fn lookup(table: &[u8; 256], bytes: &mut [u8]) {
        debug_assert!(available());
        // SAFETY: the CPU has AVX-512 VBMI and BW (checked by the caller).
        unsafe { lookup_vbmi(table, bytes) }
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
    fn lookup_vbmi(table: &[u8; 256], bytes: &mut [u8]) {
        // SAFETY (loads and stores): each reads or writes 64 bytes inside `table` (256
        // bytes) or inside one 64-byte chunk of `bytes`; unaligned access is allowed.
        let t = |i: usize| unsafe { _mm512_loadu_si512(table.as_ptr().add(64 * i).cast()) };
        let (t0, t1, t2, t3) = (t(0), t(1), t(2), t(3));
        let mut chunks = bytes.chunks_exact_mut(64);
        for chunk in &mut chunks {
            let p = chunk.as_mut_ptr();
            let idx = unsafe { _mm512_loadu_si512(p.cast()) };
            // Bits 0–6 pick one of 128 bytes from (t0, t1) or (t2, t3); bit 7 picks the pair.
            let low = _mm512_permutex2var_epi8(t0, idx, t1);
            let high = _mm512_permutex2var_epi8(t2, idx, t3);
            let out = _mm512_mask_blend_epi8(_mm512_movepi8_mask(idx), low, high);
            unsafe { _mm512_storeu_si512(p.cast(), out) };
        }
        super::scalar(table, chunks.into_remainder());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_byte_at_every_offset() {
        let mut table = [0u8; 256];
        for (i, t) in table.iter_mut().enumerate() {
            *t = (i as u8).wrapping_mul(37).wrapping_add(11);
        }
        // All 256 values, at lengths that leave every remainder after the 64-byte chunks.
        for len in [0, 1, 63, 64, 65, 256, 300, 1000] {
            let mut bytes: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
            let want: Vec<u8> = bytes.iter().map(|&b| table[b as usize]).collect();
            lookup(&table, &mut bytes);
            assert_eq!(bytes, want, "len {len} ({})", variant());
        }
    }

    #[test]
    fn keeps_the_type_and_refuses_floats() {
        let op = NativeLut { table: [0; 256] };
        let fact = i8::fact([2, 3]);
        assert_eq!(op.output_facts(&[&fact]).unwrap()[0], fact);
        assert!(op.output_facts(&[&f32::fact([2])]).is_err());
        let x = tensor1(&[-1i8, 0, 1]);
        let y = op
            .eval(&EvalContext::out_of_plan(), tvec!(x.into()))
            .unwrap();
        assert_eq!(y[0].datum_type(), i8::datum_type());
    }

    /// The variants a CPU with these features must run, asked independently of
    /// [`variants`] (so a detection bug there cannot hide one).
    fn expected_variants() -> Vec<&'static str> {
        #[allow(unused_mut)]
        let mut v = vec!["scalar"];
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512vbmi") && std::is_x86_feature_detected!("avx512bw")
        {
            v.push("avx512vbmi");
        }
        v
    }

    #[test]
    fn variants_are_the_cpus() {
        let names: Vec<_> = variants().iter().map(|v| v.0).collect();
        println!("NativeLut variants run on this CPU: {names:?}");
        assert_eq!(names, expected_variants());
        assert_eq!(names.last(), Some(&variant()), "dispatch picks the widest");
    }

    /// Lengths around the 64-byte chunk: 0, 1, one lane short and over, several chunks.
    const AWKWARD: [usize; 10] = [0, 1, 2, 63, 64, 65, 127, 128, 129, 257];

    /// Every variant against the scalar baseline, byte for byte, on the table and bytes
    /// given, at every awkward length and from an unaligned start.
    fn check_all(table: &[u8; 256], bytes: &[u8]) {
        let mut want = bytes.to_vec();
        scalar(table, &mut want);
        for (name, run) in variants() {
            for skip in [0, 1] {
                let Some(tail) = bytes.get(skip..) else {
                    continue;
                };
                let mut got = tail.to_vec();
                run(table, &mut got);
                assert_eq!(
                    got,
                    want[skip..],
                    "{name}, {} bytes from offset {skip}",
                    tail.len()
                );
            }
            for &len in AWKWARD.iter().filter(|&&l| l <= bytes.len()) {
                let mut got = bytes[..len].to_vec();
                run(table, &mut got);
                assert_eq!(got, want[..len], "{name}, {len} bytes");
            }
        }
    }

    #[test]
    fn every_variant_sees_every_byte() {
        // All 256 indices (each half of the table, the blend's top bit) in one chunk
        // order, then reversed, with an identity, a constant and a scrambling table.
        let all: Vec<u8> = (0..=255u8).chain((0..=255u8).rev()).collect();
        let scramble: [u8; 256] = core::array::from_fn(|i| (i as u8).wrapping_mul(167) ^ 0x5a);
        for table in [core::array::from_fn(|i| i as u8), [0x80; 256], scramble] {
            check_all(&table, &all);
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: if cfg!(miri) { 4 } else { 256 },
            ..Default::default()
        })]
        #[test]
        fn every_variant_matches_the_baseline(
            table in proptest::collection::vec(proptest::prelude::any::<u8>(), 256),
            bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..700),
        ) {
            let table: [u8; 256] = table.try_into().unwrap();
            check_all(&table, &bytes);
        }
    }
}
