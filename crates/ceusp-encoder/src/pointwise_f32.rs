//! [`NativePointwiseF32`]: our own tract op for float 1×1 convolutions, with the bias
//! and a ReLU6-style clamp after them, which the rewrite
//! [`super::rewrite::native_pointwise_f32`] puts in place of tract's `EinSum` → `Add` →
//! `Max` → `Min`.
//!
//! tract packs the image into panels before its matmul; on the narrow convolutions of
//! MobileNet-style blocks (16–144 channels over 112² or 56² maps) that pass costs more
//! than the matmul. This op reads the channel-first rows as they lie ([`kernel`]) and
//! computes tract's sums to the bit.

// The vector variants are called after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod kernel;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

pub use kernel::PointwiseF32;

/// A float 1×1 convolution over a map whose channel axis is `axis`: every axis before it
/// is a batch, every axis after it a pixel.
#[derive(Clone, Debug)]
pub struct NativePointwiseF32 {
    /// The channel axis of input and output.
    pub axis: usize,
    /// The convolution.
    pub conv: Arc<PointwiseF32>,
}

impl PartialEq for NativePointwiseF32 {
    fn eq(&self, other: &Self) -> bool {
        self.axis == other.axis && Arc::ptr_eq(&self.conv, &other.conv)
    }
}

impl Eq for NativePointwiseF32 {}

impl Op for NativePointwiseF32 {
    fn name(&self) -> StaticName {
        "NativePointwiseF32".into()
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

impl NativePointwiseF32 {
    /// (batches, pixels) of an input shape, or an error when it does not fit.
    fn split(&self, shape: &[usize]) -> TractResult<(usize, usize)> {
        ensure!(
            shape.len() > self.axis && shape[self.axis] == self.conv.k,
            "NativePointwiseF32: input {shape:?}, expected {} channels on axis {}",
            self.conv.k,
            self.axis
        );
        let batches = shape[..self.axis].iter().product();
        let pixels = shape[self.axis + 1..].iter().product();
        Ok((batches, pixels))
    }
}

impl EvalOp for NativePointwiseF32 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        ensure!(
            input.datum_type() == f32::datum_type(),
            "NativePointwiseF32 takes f32, got {:?}",
            input.datum_type()
        );
        let (batches, pixels) = self.split(input.shape())?;
        let mut shape: TVec<usize> = input.shape().into();
        shape[self.axis] = self.conv.m;
        // SAFETY: every element is written by the kernel below.
        #[allow(unsafe_code)]
        let mut output = unsafe { Tensor::uninitialized::<f32>(&shape)? };
        {
            let x = input.try_as_plain_ram()?.as_slice::<f32>()?;
            let mut view = output.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<f32>()?;
            let (len_in, len_out) = (self.conv.k * pixels, self.conv.m * pixels);
            if batches > 0 && len_in > 0 && len_out > 0 {
                for (src, dst) in x.chunks_exact(len_in).zip(out.chunks_exact_mut(len_out)) {
                    self.conv
                        .run(pixels, src, dst)
                        .map_err(|e| format_err!("NativePointwiseF32: {e:?}"))?;
                }
            }
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativePointwiseF32 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativePointwiseF32 takes one input, got {}", inputs.len())
        };
        ensure!(
            input.datum_type == f32::datum_type()
                && input.rank() > self.axis
                && input.shape[self.axis] == self.conv.k.to_dim(),
            "NativePointwiseF32: input {input:?}, expected f32 with {} channels on axis {}",
            self.conv.k,
            self.axis
        );
        let mut shape: TVec<TDim> = input.shape.iter().cloned().collect();
        shape[self.axis] = self.conv.m.to_dim();
        Ok(tvec!(f32::fact(shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let macs: TDim = inputs
            .first()
            .map(|f| f.shape.iter().product::<TDim>() * self.conv.m)
            .unwrap_or(0.into());
        Ok(tvec!((Cost::FMA(f32::datum_type()), macs)))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op() -> NativePointwiseF32 {
        // 2 → 3 channels, bias, ReLU6.
        let conv = PointwiseF32::new(
            3,
            2,
            vec![1.0, -2.0, 0.0, 3.0, 0.5, 0.5],
            Some(vec![0.25, 0.0, -1.0]),
            (Some(0.0), Some(6.0)),
        )
        .unwrap();
        NativePointwiseF32 {
            axis: 1,
            conv: Arc::new(conv),
        }
    }

    #[test]
    fn computes_the_convolution_per_batch() {
        // 2 batches × 2 channels × 2 pixels.
        let x =
            Tensor::from_shape(&[2, 2, 2], &[1.0f32, 2.0, 0.5, 3.0, -1.0, 4.0, 1.0, 1.0]).unwrap();
        let y = op()
            .eval(&EvalContext::out_of_plan(), tvec!(x.into()))
            .unwrap();
        assert_eq!(y[0].shape(), &[2, 3, 2]);
        let y = y[0].try_as_plain_ram().unwrap();
        let y = y.as_slice::<f32>().unwrap();
        // Batch 0, pixel 0: x = (1, 0.5): 1 − 1 + 0.25, 1.5, 0.75 − 1 → clamped to 0.
        assert_eq!(&y[..6], &[0.25, 0.0, 1.5, 6.0, 0.0, 1.5]);
        // Batch 1, pixel 1: x = (4, 1): 4 − 2 + 0.25 = 2.25; 3; 2.5 − 1.
        assert_eq!((y[7], y[9], y[11]), (2.25, 3.0, 1.5));
    }

    #[test]
    fn refuses_other_shapes_and_types() {
        let out = op().output_facts(&[&f32::fact([4, 2, 5])]).unwrap();
        assert_eq!(out[0].shape.as_concrete(), Some(&[4, 3, 5][..]));
        assert!(op().output_facts(&[&f32::fact([4, 3, 5])]).is_err());
        assert!(op().output_facts(&[&i8::fact([4, 2, 5])]).is_err());
        let wrong = Tensor::zero::<f32>(&[1, 3, 5]).unwrap();
        assert!(op()
            .eval(&EvalContext::out_of_plan(), tvec!(wrong.into()))
            .is_err());
        let ints = Tensor::zero::<i8>(&[1, 2, 5]).unwrap();
        assert!(op()
            .eval(&EvalContext::out_of_plan(), tvec!(ints.into()))
            .is_err());
    }
}
