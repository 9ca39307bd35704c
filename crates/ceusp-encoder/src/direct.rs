//! [`NativeDirectConv`]: our tract op for full convolutions over few input channels (the
//! image stem: 3 → 32, 3×3, stride 2), which the rewrite
//! [`super::rewrite::native_direct_conv`] puts in place of tract's.
//!
//! tract lowers every full conv to an im2col matrix and a matmul. With three input
//! channels the matrix has only 27 rows, so packing it (a pass over nine shifted copies
//! of the image) costs as much as the multiply-adds. [`kernel`] instead reads the taps
//! straight from zero-bordered copies of the three planes. It computes tract's sums in
//! tract's order, so the output bits are tract's (`kernel::reference`, and the rewrite's
//! tests against stock tract); the clip behind (ReLU6) is folded in.

// Calls its AVX-512 / AVX2 builds after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod kernel;

use std::cell::RefCell;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

pub use kernel::{DirectConv, Geometry};

/// A float conv with constant weights and bias on `N×C×H×W` maps (`batched`) or `C×H×W`
/// ones (tract drops the batch axis from single-image plans), and the clip behind it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NativeDirectConv {
    /// The convolution.
    pub conv: DirectConv,
    /// Whether the maps have the leading batch axis.
    pub batched: bool,
}

impl NativeDirectConv {
    fn image_shapes(&self) -> ([usize; 3], [usize; 3]) {
        let g = self.conv.geometry();
        ([g.c_in, g.h, g.w], [g.c_out, g.out_h, g.out_w])
    }
}

impl Op for NativeDirectConv {
    fn name(&self) -> StaticName {
        "NativeDirectConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = self.conv.geometry();
        Ok(vec![format!(
            "{} {}→{} {}×{} stride {}×{}, {}×{} → {}×{}, kernel {}{}",
            if self.batched { "NCHW" } else { "CHW" },
            g.c_in,
            g.c_out,
            g.kh,
            g.kw,
            g.stride_h,
            g.stride_w,
            g.h,
            g.w,
            g.out_h,
            g.out_w,
            kernel::variant(),
            if self.conv.clip().is_some() {
                ", clipped"
            } else {
                ""
            },
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

thread_local! {
    static SCRATCH: RefCell<kernel::Scratch> = RefCell::new(kernel::Scratch::default());
}

impl EvalOp for NativeDirectConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let (image_in, image_out) = self.image_shapes();
        let shape = input.shape();
        let lead = self.batched as usize;
        ensure!(
            input.datum_type() == f32::datum_type()
                && shape.len() == 3 + lead
                && shape[lead..] == image_in,
            "NativeDirectConv: input {:?} {shape:?}, expected F32 {}{image_in:?}",
            input.datum_type(),
            if self.batched { "N×" } else { "" }
        );
        let n = if self.batched { shape[0] } else { 1 };
        let mut out_shape: TVec<usize> = if self.batched { tvec![n] } else { tvec![] };
        out_shape.extend(image_out);
        // Not zeroed: the kernel writes every output element.
        // SAFETY: `DirectConv::run` writes each element of each image's output (its
        // tests start outputs at NaN); on an error the tensor is dropped unread.
        #[allow(unsafe_code)]
        let mut output = unsafe { Tensor::uninitialized_dt(f32::datum_type(), &out_shape)? };
        let (len_in, len_out) = (
            image_in.iter().product::<usize>(),
            image_out.iter().product::<usize>(),
        );
        {
            let x = input.try_as_plain_ram()?;
            let x = x.as_slice::<f32>()?;
            let mut y = output.try_as_plain_ram_mut()?;
            let y = y.as_slice_mut::<f32>()?;
            SCRATCH.with_borrow_mut(|scratch| {
                for (src, dst) in x.chunks_exact(len_in).zip(y.chunks_exact_mut(len_out)) {
                    self.conv
                        .run(src, dst, scratch)
                        .map_err(|e| format_err!("NativeDirectConv: {e:?}"))?;
                }
                TractResult::Ok(())
            })?;
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeDirectConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativeDirectConv takes one input, got {}", inputs.len())
        };
        let (image_in, image_out) = self.image_shapes();
        let lead = self.batched as usize;
        ensure!(
            input.datum_type == f32::datum_type()
                && input.rank() == 3 + lead
                && (0..3).all(|i| input.shape[i + lead] == image_in[i].to_dim()),
            "NativeDirectConv: input {input:?}, expected F32 {}{image_in:?}",
            if self.batched { "N×" } else { "" }
        );
        let mut shape: TVec<TDim> = if self.batched {
            tvec![input.shape[0].clone()]
        } else {
            tvec![]
        };
        shape.extend(image_out.iter().map(|d| d.to_dim()));
        Ok(tvec!(f32::fact(shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let g = self.conv.geometry();
        let per_image = g.output_len() * g.taps();
        let n = inputs
            .first()
            .filter(|_| self.batched)
            .map(|f| f.shape[0].clone())
            .unwrap_or(1.into());
        Ok(tvec!((Cost::FMA(f32::datum_type()), n * per_image)))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depthwise::Clip;

    fn op(batched: bool) -> NativeDirectConv {
        let g = Geometry::new((2, 3), (6, 20), (3, 3), (1, 1), (1, 1), (1, 1)).unwrap();
        let w: Vec<f32> = (0..g.c_out * g.taps())
            .map(|i| (i % 7) as f32 * 0.25 - 0.5)
            .collect();
        let conv =
            DirectConv::new(g, &w, vec![0.5, -1.0, 2.0], Some(Clip { lo: 0.0, hi: 6.0 })).unwrap();
        NativeDirectConv { conv, batched }
    }

    #[test]
    fn batched_and_unbatched_maps_give_the_definition() {
        let g = *op(true).conv.geometry();
        let x: Vec<f32> = (0..2 * g.input_len())
            .map(|i| ((i * 37) % 11) as f32 - 5.0)
            .collect();
        let w: Vec<f32> = (0..g.c_out * g.taps())
            .map(|i| (i % 7) as f32 * 0.25 - 0.5)
            .collect();
        let clip = Some(Clip { lo: 0.0, hi: 6.0 });
        let want: Vec<f32> = x
            .chunks(g.input_len())
            .flat_map(|img| kernel::reference(&g, &w, &[0.5, -1.0, 2.0], clip, img))
            .collect();
        let batched = Tensor::from_shape(&[2, 2, 6, 20], &x).unwrap();
        let got = op(true)
            .eval(&EvalContext::out_of_plan(), tvec!(batched.into_tvalue()))
            .unwrap();
        assert_eq!(got[0].shape(), &[2, 3, 6, 20]);
        let same = |t: &TValue, want: &[f32]| {
            let got = t.try_as_plain_ram().unwrap();
            let got = got.as_slice::<f32>().unwrap();
            assert!(got
                .iter()
                .zip(want)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
            assert_eq!(got.len(), want.len());
        };
        same(&got[0], &want);
        let one = Tensor::from_shape(&[2, 6, 20], &x[..g.input_len()]).unwrap();
        let got = op(false)
            .eval(&EvalContext::out_of_plan(), tvec!(one.into_tvalue()))
            .unwrap();
        assert_eq!(got[0].shape(), &[3, 6, 20]);
        same(&got[0], &want[..g.output_len()]);
    }

    #[test]
    fn wrong_inputs_are_errors() {
        let bad = Tensor::zero::<f32>(&[1, 3, 6, 20]).unwrap();
        assert!(op(true)
            .eval(&EvalContext::out_of_plan(), tvec!(bad.into_tvalue()))
            .is_err());
        let ints = Tensor::zero::<i8>(&[1, 2, 6, 20]).unwrap();
        assert!(op(true)
            .eval(&EvalContext::out_of_plan(), tvec!(ints.into_tvalue()))
            .is_err());
        let fact = f32::fact([1, 2, 6, 21]);
        assert!(op(true).output_facts(&[&fact]).is_err());
    }
}
