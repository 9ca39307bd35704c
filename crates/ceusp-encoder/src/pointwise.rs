//! [`NativePointwiseI8`]: our own tract op for the quantized 1×1 convolutions (ONNX
//! `QLinearConv` with per-channel weight scales), which the rewrite
//! [`super::rewrite::native_pointwise`] puts in place of tract's quantized `EinSum`.
//!
//! tract lowers that einsum to an i32 matmul followed by about ten element-wise ops over
//! the i32 result (the zero-point terms, the bias, `Scale`, the output zero point, the
//! clamp and the cast), each a pass over memory; and on CPUs with AVX2 but no AVX-512
//! VNNI its int8 matmul kernel is `avx2_mmm_i32_8x8`. This op does the whole convolution
//! in one pass ([`kernel`]): the weights' zero points and the input zero point are folded
//! into the weights and the bias when it is built, and each tile of accumulators is
//! requantized while it is still in registers. The integers are tract's, to the bit.

// The AVX2 variant is called after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod kernel;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

pub use kernel::Pointwise;

/// A quantized 1×1 convolution over an i8 map whose channel axis is `axis` (tract's
/// single-image plans: `C×H×W`; or `N×C×H·W` …): every axis before it is a batch, every
/// axis after it a pixel.
#[derive(Clone, Debug)]
pub struct NativePointwiseI8 {
    /// The channel axis of input and output.
    pub axis: usize,
    /// The convolution.
    pub conv: Arc<Pointwise>,
}

impl PartialEq for NativePointwiseI8 {
    fn eq(&self, other: &Self) -> bool {
        self.axis == other.axis && Arc::ptr_eq(&self.conv, &other.conv)
    }
}

impl Eq for NativePointwiseI8 {}

impl Op for NativePointwiseI8 {
    fn name(&self) -> StaticName {
        "NativePointwiseI8".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{} → {} channels on axis {}, kernel {}",
            self.conv.k,
            self.conv.m,
            self.axis,
            kernel::variant()
        )])
    }

    op_as_typed_op!();
}

impl NativePointwiseI8 {
    /// (batches, pixels) of an input shape, or an error when it does not fit.
    fn split(&self, shape: &[usize]) -> TractResult<(usize, usize)> {
        ensure!(
            shape.len() > self.axis && shape[self.axis] == self.conv.k,
            "NativePointwiseI8: input {shape:?}, expected {} channels on axis {}",
            self.conv.k,
            self.axis
        );
        let batches = shape[..self.axis].iter().product();
        let pixels = shape[self.axis + 1..].iter().product();
        Ok((batches, pixels))
    }
}

impl EvalOp for NativePointwiseI8 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        ensure!(
            input.datum_type() == i8::datum_type(),
            "NativePointwiseI8 takes i8, got {:?}",
            input.datum_type()
        );
        let (batches, pixels) = self.split(input.shape())?;
        let mut shape: TVec<usize> = input.shape().into();
        shape[self.axis] = self.conv.m;
        let mut output = Tensor::zero::<i8>(&shape)?;
        {
            let x = input.try_as_plain_ram()?.as_slice::<i8>()?;
            let mut view = output.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<i8>()?;
            let (len_in, len_out) = (self.conv.k * pixels, self.conv.m * pixels);
            if batches > 0 && len_in > 0 && len_out > 0 {
                for (src, dst) in x.chunks_exact(len_in).zip(out.chunks_exact_mut(len_out)) {
                    self.conv
                        .run(pixels, src, dst)
                        .map_err(|e| format_err!("NativePointwiseI8: {e:?}"))?;
                }
            }
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativePointwiseI8 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativePointwiseI8 takes one input, got {}", inputs.len())
        };
        ensure!(
            input.datum_type == i8::datum_type()
                && input.rank() > self.axis
                && input.shape[self.axis] == self.conv.k.to_dim(),
            "NativePointwiseI8: input {input:?}, expected i8 with {} channels on axis {}",
            self.conv.k,
            self.axis
        );
        let mut shape: TVec<TDim> = input.shape.iter().cloned().collect();
        shape[self.axis] = self.conv.m.to_dim();
        Ok(tvec!(i8::fact(shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let macs: TDim = inputs
            .first()
            .map(|f| f.shape.iter().product::<TDim>() * self.conv.m)
            .unwrap_or(0.into());
        Ok(tvec!((Cost::FMA(i32::datum_type()), macs)))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op() -> NativePointwiseI8 {
        // 2 → 3 channels: w − w0 = [[1, -2], [0, 3], [5, 5]], x0 = 1, y0 = -1.
        let conv = Pointwise::new(
            3,
            2,
            vec![1, -2, 0, 3, 5, 5],
            &[10, 0, -7],
            1,
            vec![0.5, 20.0, 0.1],
            -1,
        )
        .unwrap();
        NativePointwiseI8 {
            axis: 0,
            conv: Arc::new(conv),
        }
    }

    #[test]
    fn computes_the_quantized_convolution() {
        let x = Tensor::from_shape(&[2, 2, 2], &[3i8, -4, 0, 127, 1, 2, -128, 5]).unwrap();
        let y = op()
            .eval(&EvalContext::out_of_plan(), tvec!(x.into()))
            .unwrap();
        let y = y[0].try_as_plain_ram().unwrap();
        let y = y.as_slice::<i8>().unwrap();
        // Pixel 0: x − x0 = (2, 0); channel 0: (10 + 2) · 0.5 − 1 = 5.
        let at = |m: usize, p: usize| y[m * 4 + p];
        assert_eq!(at(0, 0), 5);
        // Pixel 1: x − x0 = (-5, 1); channel 0: (10 − 5 − 2) · 0.5 = 1.5, a tie, to even 2.
        assert_eq!(at(0, 1), 1);
        // Channel 1: 3 · 20 − 1.
        assert_eq!(at(1, 1), 59);
        // Pixel 2: x − x0 = (-1, -129); channel 2: (-7 − 650) · 0.1 = -65.7 → -66 − 1.
        assert_eq!(at(2, 2), -67);
        // Pixel 3: x − x0 = (126, 4); channel 1: 12 · 20 = 240 saturates at 127.
        assert_eq!(at(1, 3), 127);
    }

    #[test]
    fn refuses_other_shapes_and_types() {
        let fact = i8::fact([2, 5]);
        let out = op().output_facts(&[&fact]).unwrap();
        assert_eq!(out[0].datum_type, i8::datum_type());
        assert_eq!(out[0].shape.as_concrete(), Some(&[3, 5][..]));
        assert!(op().output_facts(&[&i8::fact([3, 5])]).is_err());
        assert!(op().output_facts(&[&f32::fact([2, 5])]).is_err());
        let wrong = Tensor::zero::<i8>(&[3, 5]).unwrap();
        assert!(op()
            .eval(&EvalContext::out_of_plan(), tvec!(wrong.into()))
            .is_err());
        let floats = Tensor::zero::<f32>(&[2, 5]).unwrap();
        assert!(op()
            .eval(&EvalContext::out_of_plan(), tvec!(floats.into()))
            .is_err());
    }
}
