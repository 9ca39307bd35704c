//! [`NativeScaleI32`]: the per-channel requantization `Scale` that tract's int8 matmul
//! lowering puts on every per-channel quantized conv's i32 result, with the output zero
//! point's `Add` behind it, in one pass the compiler vectorises. tract's `Scale` with a
//! non-uniform scale is a broadcasting ndarray loop around a scalar rounding (about 23
//! instructions an element on a Cortex-A53, and the `Add` 15 more). The rewrite
//! [`super::rewrite::native_scale`] places it where tract's int8 matmul runs (aarch64,
//! x86-64 without our AVX2 1×1 conv kernel).

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

/// `y = scale_by(x, scale[c]) + zero_point` on i32, channel `c` the index along one axis
/// of `channels` entries with `inner` elements after it (tract's `Scale`, then its `Add`).
#[derive(Clone, Debug)]
pub struct NativeScaleI32 {
    /// One multiplier per channel.
    pub scale: Vec<f32>,
    /// Elements after the channel axis (1: channels last).
    pub inner: usize,
    /// Added after the scaling (0 without an `Add`).
    pub zero_point: i32,
}

impl PartialEq for NativeScaleI32 {
    fn eq(&self, other: &Self) -> bool {
        self.inner == other.inner
            && self.zero_point == other.zero_point
            && self.scale.len() == other.scale.len()
            && self
                .scale
                .iter()
                .zip(&other.scale)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl Eq for NativeScaleI32 {}

impl Op for NativeScaleI32 {
    fn name(&self) -> StaticName {
        "NativeScaleI32".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{} channels × {} inner, zero point {}",
            self.scale.len(),
            self.inner,
            self.zero_point
        )])
    }

    op_as_typed_op!();
}

impl EvalOp for NativeScaleI32 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let mut output = input.into_tensor();
        let mut view = output.try_as_plain_ram_mut()?;
        let ys = view.as_slice_mut::<i32>()?;
        let run = self.scale.len() * self.inner;
        ensure!(
            run > 0 && ys.len() % run == 0,
            "NativeScaleI32: {} elements are not whole runs of {} channels × {}",
            ys.len(),
            self.scale.len(),
            self.inner
        );
        scale_i32(ys, &self.scale, self.inner, self.zero_point);
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeScaleI32 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativeScaleI32 takes one input, got {}", inputs.len())
        };
        ensure!(
            input.datum_type == i32::datum_type(),
            "NativeScaleI32 scales i32, got {:?}",
            input.datum_type
        );
        Ok(tvec!(i32::fact(input.shape.clone())))
    }

    as_op!();
}

/// tract's `scale_by` on i32: the magnitude scaled and rounded half to even, the sign put
/// back, the cast saturating (NaN to 0).
#[inline(always)]
fn scale_by(x: i32, scale: f32) -> i32 {
    let v = x as f32;
    ((v.abs() * scale).round_ties_even() * v.signum()) as i32
}

/// [`NativeScaleI32`]'s arithmetic, in place, over runs of `scale.len()` channels ×
/// `inner` (the AVX2 build on x86-64 where the CPU has it: SSE2 has no rounding
/// instruction).
pub fn scale_i32(ys: &mut [i32], scale: &[f32], inner: usize, zero_point: i32) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        #[allow(unsafe_code)]
        return unsafe { scale_avx2(ys, scale, inner, zero_point) };
    }
    scale_runs(ys, scale, inner, zero_point)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn scale_avx2(ys: &mut [i32], scale: &[f32], inner: usize, zero_point: i32) {
    scale_runs(ys, scale, inner, zero_point)
}

#[inline(always)]
fn scale_runs(ys: &mut [i32], scale: &[f32], inner: usize, zero_point: i32) {
    if scale.is_empty() || inner == 0 {
        return;
    }
    for block in ys.chunks_mut(scale.len() * inner) {
        if inner == 1 {
            for (y, &s) in block.iter_mut().zip(scale) {
                *y = scale_by(*y, s).wrapping_add(zero_point);
            }
        } else {
            for (run, &s) in block.chunks_mut(inner).zip(scale) {
                for y in run {
                    *y = scale_by(*y, s).wrapping_add(zero_point);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::tract_data::prelude::round_ties_to_even;

    /// tract's `scale_by` (`tract_core::ops::quant`), written out with its own rounding.
    fn tract_scale_by(x: i32, a: f32) -> i32 {
        let b = x as f32;
        (round_ties_to_even(b.abs() * a) * b.signum()) as i32
    }

    /// Every build against tract's definition: ties, both signs, saturation, odd scales
    /// (zero, negative, NaN, infinite), both layouts.
    #[test]
    fn the_definition() {
        let xs: Vec<i32> = (-2000..2000)
            .chain([
                i32::MIN,
                i32::MAX,
                0,
                1 << 24,
                (1 << 24) + 1,
                -(1 << 25) - 3,
            ])
            .collect();
        let scales = [
            0.5f32,
            0.25,
            1.5,
            3e-4,
            0.0,
            -0.5,
            f32::NAN,
            f32::INFINITY,
            7.0,
        ];
        for zero_point in [0, -7, 12] {
            for inner in [1, 3] {
                let n = xs.len() / (scales.len() * inner) * scales.len() * inner;
                let xs = &xs[..n];
                let mut got = xs.to_vec();
                scale_i32(&mut got, &scales, inner, zero_point);
                let mut portable = xs.to_vec();
                scale_runs(&mut portable, &scales, inner, zero_point);
                for (i, ((&x, &g), &p)) in xs.iter().zip(&got).zip(&portable).enumerate() {
                    let s = scales[i / inner % scales.len()];
                    let want = tract_scale_by(x, s).wrapping_add(zero_point);
                    assert_eq!((g, p), (want, want), "{x} × {s} + {zero_point}");
                }
            }
        }
    }
}
