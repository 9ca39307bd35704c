//! [`NativePointwise`]: our own tract op for 1×1 convolutions, read straight from a
//! channel-first map, in two arithmetics:
//!
//! - [`NativePointwiseI8`], the quantized ones (ONNX `QLinearConv` with per-channel
//!   weight scales), which the rewrite [`super::rewrite::native_pointwise`] puts in place
//!   of tract's quantized `EinSum`. tract lowers that einsum to an i32 matmul followed by
//!   about ten element-wise ops over the i32 result (the zero-point terms, the bias,
//!   `Scale`, the output zero point, the clamp and the cast), each a pass over memory.
//!   [`kernel`] does the whole convolution in one pass: the weights' zero points and the
//!   input zero point are folded into the weights and the bias when it is built, and each
//!   tile of accumulators is requantized while it is still in registers. The integers are
//!   tract's, to the bit.
//! - [`NativePointwiseF32`], the float ones with the bias and ReLU6 after them, which
//!   [`super::rewrite::native_pointwise_f32`] puts in place of tract's `EinSum` → `Add` →
//!   `Max` → `Min`. tract packs the image into panels before its matmul; on the narrow
//!   convolutions of MobileNet-style blocks that pass costs more than the matmul.
//!   [`kernel_f32`] reads the rows as they lie and makes tract's sums in tract's order.

// The vector variants are called after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod kernel;
#[allow(unsafe_code)]
pub mod kernel_f32;

use std::fmt;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

pub use kernel::{Pointwise, SizeMismatch};
pub use kernel_f32::PointwiseF32;

/// The arithmetic of one [`NativePointwise`] op: a 1×1 convolution of one channel-first
/// image (`k × pixels` in, `m × pixels` out).
pub trait ChannelConv: fmt::Debug + Send + Sync + 'static {
    /// The element type in and out.
    type Item: Datum + Copy;
    /// The op's name in tract's plans and profiles.
    const OP: &'static str;
    /// Input channels.
    fn k(&self) -> usize;
    /// Output channels.
    fn m(&self) -> usize;
    /// The kernel variant this CPU runs (for benchmark reports).
    fn variant(&self) -> &'static str;
    /// One image.
    fn run(
        &self,
        pixels: usize,
        x: &[Self::Item],
        out: &mut [Self::Item],
    ) -> Result<(), SizeMismatch>;
}

impl ChannelConv for Pointwise {
    type Item = i8;
    const OP: &'static str = "NativePointwiseI8";
    fn k(&self) -> usize {
        self.k
    }
    fn m(&self) -> usize {
        self.m
    }
    fn variant(&self) -> &'static str {
        kernel::variant()
    }
    fn run(&self, pixels: usize, x: &[i8], out: &mut [i8]) -> Result<(), SizeMismatch> {
        Pointwise::run(self, pixels, x, out)
    }
}

impl ChannelConv for PointwiseF32 {
    type Item = f32;
    const OP: &'static str = "NativePointwiseF32";
    fn k(&self) -> usize {
        self.k
    }
    fn m(&self) -> usize {
        self.m
    }
    fn variant(&self) -> &'static str {
        kernel_f32::variant()
    }
    fn run(&self, pixels: usize, x: &[f32], out: &mut [f32]) -> Result<(), SizeMismatch> {
        PointwiseF32::run(self, pixels, x, out)
    }
}

/// The quantized 1×1 convolution op.
pub type NativePointwiseI8 = NativePointwise<Pointwise>;

/// The float 1×1 convolution op (with its bias and clamp).
pub type NativePointwiseF32 = NativePointwise<PointwiseF32>;

/// A 1×1 convolution over a map whose channel axis is `axis` (tract's single-image plans:
/// `C×H×W`; or `N×C×H·W` …): every axis before it is a batch, every axis after it a pixel.
#[derive(Debug)]
pub struct NativePointwise<C> {
    /// The channel axis of input and output.
    pub axis: usize,
    /// The convolution.
    pub conv: Arc<C>,
}

impl<C> Clone for NativePointwise<C> {
    fn clone(&self) -> Self {
        NativePointwise {
            axis: self.axis,
            conv: self.conv.clone(),
        }
    }
}

impl<C> PartialEq for NativePointwise<C> {
    fn eq(&self, other: &Self) -> bool {
        self.axis == other.axis && Arc::ptr_eq(&self.conv, &other.conv)
    }
}

impl<C> Eq for NativePointwise<C> {}

impl<C: ChannelConv> Op for NativePointwise<C> {
    fn name(&self) -> StaticName {
        C::OP.into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{} → {} channels on axis {}, kernel {}",
            self.conv.k(),
            self.conv.m(),
            self.axis,
            self.conv.variant()
        )])
    }

    op_as_typed_op!();
}

impl<C: ChannelConv> NativePointwise<C> {
    /// (batches, pixels) of an input shape, or an error when it does not fit.
    fn split(&self, shape: &[usize]) -> TractResult<(usize, usize)> {
        ensure!(
            shape.len() > self.axis && shape[self.axis] == self.conv.k(),
            "{}: input {shape:?}, expected {} channels on axis {}",
            C::OP,
            self.conv.k(),
            self.axis
        );
        let batches = shape[..self.axis].iter().product();
        let pixels = shape[self.axis + 1..].iter().product();
        Ok((batches, pixels))
    }
}

impl<C: ChannelConv> EvalOp for NativePointwise<C> {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let dt = C::Item::datum_type();
        ensure!(
            input.datum_type() == dt,
            "{} takes {dt:?}, got {:?}",
            C::OP,
            input.datum_type()
        );
        let (batches, pixels) = self.split(input.shape())?;
        let mut shape: TVec<usize> = input.shape().into();
        shape[self.axis] = self.conv.m();
        let (len_in, len_out) = (self.conv.k() * pixels, self.conv.m() * pixels);
        let mut output = if batches > 0 && len_in > 0 && len_out > 0 {
            // Not zeroed (a memset of every output map): each batch's output is written
            // whole by the kernel below.
            // SAFETY: `run` writes every element of each `dst` (its tests start outputs at
            // two sentinels); on an error the tensor is dropped unread.
            #[allow(unsafe_code)]
            unsafe {
                Tensor::uninitialized_dt(dt, &shape)?
            }
        } else {
            Tensor::zero_dt(dt, &shape)?
        };
        {
            let x = input.try_as_plain_ram()?.as_slice::<C::Item>()?;
            let mut view = output.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<C::Item>()?;
            if batches > 0 && len_in > 0 && len_out > 0 {
                for (src, dst) in x.chunks_exact(len_in).zip(out.chunks_exact_mut(len_out)) {
                    self.conv
                        .run(pixels, src, dst)
                        .map_err(|e| format_err!("{}: {e:?}", C::OP))?;
                }
            }
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl<C: ChannelConv> TypedOp for NativePointwise<C> {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("{} takes one input, got {}", C::OP, inputs.len())
        };
        let dt = C::Item::datum_type();
        ensure!(
            input.datum_type == dt
                && input.rank() > self.axis
                && input.shape[self.axis] == self.conv.k().to_dim(),
            "{}: input {input:?}, expected {dt:?} with {} channels on axis {}",
            C::OP,
            self.conv.k(),
            self.axis
        );
        let mut shape: TVec<TDim> = input.shape.iter().cloned().collect();
        shape[self.axis] = self.conv.m().to_dim();
        Ok(tvec!(dt.fact(shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let macs: TDim = inputs
            .first()
            .map(|f| f.shape.iter().product::<TDim>() * self.conv.m())
            .unwrap_or(0.into());
        let acc = if C::Item::datum_type() == f32::datum_type() {
            f32::datum_type()
        } else {
            i32::datum_type()
        };
        Ok(tvec!((Cost::FMA(acc), macs)))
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

    fn float_op() -> NativePointwiseF32 {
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
    fn computes_the_float_convolution_per_batch() {
        // 2 batches × 2 channels × 2 pixels.
        let x =
            Tensor::from_shape(&[2, 2, 2], &[1.0f32, 2.0, 0.5, 3.0, -1.0, 4.0, 1.0, 1.0]).unwrap();
        let y = float_op()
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
    fn float_op_refuses_other_shapes_and_types() {
        let out = float_op().output_facts(&[&f32::fact([4, 2, 5])]).unwrap();
        assert_eq!(out[0].shape.as_concrete(), Some(&[4, 3, 5][..]));
        assert!(float_op().output_facts(&[&f32::fact([4, 3, 5])]).is_err());
        assert!(float_op().output_facts(&[&i8::fact([4, 2, 5])]).is_err());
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
