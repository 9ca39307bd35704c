//! [`NativeDepthwise`]: our own tract op for the float depthwise convolutions (ConvNeXt's
//! 7×7, EfficientNet-Lite's 3×3 and 5×5), which the rewrite
//! [`super::rewrite::native_depthwise`] puts in place of tract's.
//!
//! tract's `DepthWiseConv` is generic Rust compiled for the build's baseline (SSE2 on
//! x86-64). This op takes either layout and runs one of two kernels, each vectorised for
//! the CPU it finds: [`planar::plane`] channel by channel on channel-first maps wide
//! enough for its row blocks (EfficientNet-Lite's 112² to 28²), and [`kernel::nhwc`],
//! vectorised over channels, on the rest; a narrow channel-first map is transposed in and
//! out for it. Both sum in the same order, so the choice never changes a bit.
//! The weights are constants of the graph, baked into the op tap-major when it is built.
//!
//! The sums run in tract's order (the bias, then the taps row by row). With fused
//! multiply-adds (float models) descriptors move at the level of float rounding
//! (`host-tests/tests/pipeline_int8.rs` bounds it); unfused ([`NativeDepthwise::unfused`],
//! for the float islands of int8 models, where a last-bit change can flip an int8 step)
//! the results are tract's, bit for bit.
//!
//! In an int8 graph the conv sits between a dequantizer and a quantizer, each behind a
//! clip (ReLU6): `i8 → dequantize → clip → conv → clip → quantize → i8`. The rewrite
//! folds those ends into the op ([`Int8Input`], [`Int8Output`]): they are computed on
//! the way into and out of the channel-last copies the kernel works on, in tract's
//! arithmetic, instead of as four passes of their own over the float map. A float output's
//! clip is folded the same way ([`Clip`]).
//!
//! An int8 depthwise conv (`QLinearConv`, one filter per channel) runs on the same
//! kernels: it reads `x − x0`, its weights are `w − w0`, and the float sums are then exact
//! integers, which [`Requantize`] turns into tract's int8 output.

// Both call their AVX-512 / AVX2 variants after run-time detection, which needs `unsafe`.
#[allow(unsafe_code)]
pub mod ends;
pub mod int8;
#[allow(unsafe_code)]
pub mod kernel;
#[allow(unsafe_code)]
pub mod planar;
pub mod requantize;

use std::cell::RefCell;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

pub use ends::{Clip, Int8Input, Int8Output};
pub use kernel::Geometry;
pub use requantize::Requantize;

/// An undilated float depthwise convolution (any stride) with constant weights and bias, on
/// `N×C×H×W` (`channels_last == false`) or `N×H×W×C` maps, or the same without the batch
/// axis (`batched == false`: tract drops it from single-image plans); optionally from and
/// to i8 maps ([`Int8Input`], [`Int8Output`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NativeDepthwise {
    /// One image's geometry.
    pub geometry: Geometry,
    /// The layout of input and output.
    pub channels_last: bool,
    /// Whether the maps have the leading batch axis.
    pub batched: bool,
    /// Whether multiply-adds are fused where the CPU has them ([`kernel::nhwc`]) or each
    /// product is rounded first, as tract does ([`kernel::nhwc_unfused`]).
    pub fused: bool,
    /// The dequantizer and clip folded in front, when the input is i8.
    pub input_i8: Option<Int8Input>,
    /// The clip and quantizer folded behind, when the output is i8.
    pub output_i8: Option<Int8Output>,
    /// The clip folded behind, when the output is float.
    pub output_clip: Option<Clip>,
    /// The requantization of an int8 conv's exact sums, when the op is one.
    pub requantize: Option<Requantize>,
    /// That int8 conv's integer kernel, where the CPU has it ([`int8::accelerated`]):
    /// channel-first maps then run on it instead of the float kernels.
    pub int8: Option<Arc<int8::Int8Kernel>>,
    /// The clip folded in front, when the input is float.
    pub input_clip: Option<Clip>,
    /// Whether a channel-first map that suits it runs plane by plane ([`Self::planar`]).
    pub planes: bool,
    /// Whether every weight is finite (a condition of [`Self::planar`]).
    finite: bool,
    /// `[kh·kw, C]`, tap-major.
    weights: Arc<Tensor>,
    /// `[C]`.
    bias: Arc<Tensor>,
}

impl NativeDepthwise {
    /// The op for `geometry`, with `weights` tap-major (`kh·kw·C` floats) and `bias` (`C`).
    pub fn new(
        geometry: Geometry,
        channels_last: bool,
        weights: Vec<f32>,
        bias: Vec<f32>,
    ) -> TractResult<NativeDepthwise> {
        let g = geometry;
        ensure!(
            Some(weights.len()) == g.weights_len() && bias.len() == g.c,
            "depthwise weights {} / bias {} do not fit {g:?}",
            weights.len(),
            bias.len()
        );
        Ok(NativeDepthwise {
            geometry,
            channels_last,
            batched: true,
            fused: true,
            input_i8: None,
            output_i8: None,
            output_clip: None,
            input_clip: None,
            requantize: None,
            int8: None,
            planes: true,
            finite: weights.iter().all(|w| w.is_finite()),
            weights: Arc::new(tensor1(&weights)),
            bias: Arc::new(tensor1(&bias)),
        })
    }

    /// The same op on maps without the batch axis.
    pub fn unbatched(self) -> NativeDepthwise {
        NativeDepthwise {
            batched: false,
            ..self
        }
    }

    /// The same op with tract's rounding: products rounded before they are added.
    pub fn unfused(self) -> NativeDepthwise {
        NativeDepthwise {
            fused: false,
            ..self
        }
    }

    /// The same op always channel-last: a channel-first map transposed in and out (to
    /// measure what [`planar`] buys).
    pub fn channel_last_only(self) -> NativeDepthwise {
        NativeDepthwise {
            planes: false,
            ..self
        }
    }

    /// The same op reading an i8 map through `end`.
    pub fn with_input_i8(self, end: Int8Input) -> NativeDepthwise {
        NativeDepthwise {
            input_i8: Some(end),
            input_clip: None,
            ..self
        }
    }

    /// The same op writing an i8 map through `end`.
    pub fn with_output_i8(self, end: Int8Output) -> NativeDepthwise {
        NativeDepthwise {
            output_i8: Some(end),
            output_clip: None,
            ..self
        }
    }

    /// The same op as an int8 conv: its float sums (exact integers) requantized by `end`.
    pub fn with_requantize(self, end: Requantize) -> NativeDepthwise {
        NativeDepthwise {
            requantize: Some(end),
            output_i8: None,
            output_clip: None,
            ..self
        }
    }

    /// The same int8 conv on its integer kernel `kernel` (channel-first maps).
    pub fn with_int8_kernel(self, kernel: int8::Int8Kernel) -> NativeDepthwise {
        NativeDepthwise {
            int8: (self.requantize.is_some() && kernel.geometry() == &self.geometry)
                .then(|| Arc::new(kernel)),
            ..self
        }
    }

    /// The same op reading floats through `end` (an i8 input has its own clip).
    pub fn with_input_clip(self, end: Clip) -> NativeDepthwise {
        NativeDepthwise {
            input_clip: self.input_i8.is_none().then_some(end),
            ..self
        }
    }

    /// The same op writing floats through `end` (an i8 output has its own clip).
    pub fn with_output_clip(self, end: Clip) -> NativeDepthwise {
        NativeDepthwise {
            output_clip: (self.output_i8.is_none() && self.requantize.is_none()).then_some(end),
            ..self
        }
    }

    fn input_type(&self) -> DatumType {
        if self.input_i8.is_some() {
            i8::datum_type()
        } else {
            f32::datum_type()
        }
    }

    fn output_type(&self) -> DatumType {
        if self.output_i8.is_some() || self.requantize.is_some() {
            i8::datum_type()
        } else {
            f32::datum_type()
        }
    }

    /// The per-image input and output shapes, without the batch axis.
    fn image_shapes(&self) -> ([usize; 3], [usize; 3]) {
        let g = &self.geometry;
        if self.channels_last {
            ([g.h, g.w, g.c], [g.out_h, g.out_w, g.c])
        } else {
            ([g.c, g.h, g.w], [g.c, g.out_h, g.out_w])
        }
    }
}

impl Op for NativeDepthwise {
    fn name(&self) -> StaticName {
        "NativeDepthwise".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let layout = match (self.batched, self.channels_last) {
            (true, false) => "NCHW",
            (true, true) => "NHWC",
            (false, false) => "CHW",
            (false, true) => "HWC",
        };
        Ok(vec![format!(
            "{layout} {:?}, kernel {}{}{}{}{}",
            self.geometry,
            kernel::variant(),
            if self.runs_int8_kernel() {
                " + avx512vnni int8"
            } else if self.planar() {
                " planar"
            } else {
                ""
            },
            if self.fused { "" } else { " unfused" },
            if self.input_i8.is_some() {
                ", from i8"
            } else if self.input_clip.is_some() {
                ", clipped in"
            } else {
                ""
            },
            if self.requantize.is_some() {
                ", requantized to i8"
            } else if self.output_i8.is_some() {
                ", to i8"
            } else if self.output_clip.is_some() {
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

/// Float copies the kernels work on, kept between calls.
#[derive(Default)]
struct Scratch {
    /// The input, channel-last, where an end or a transpose converts it
    /// ([`kernel::nhwc`]).
    input: Vec<f32>,
    /// The output, the same way.
    output: Vec<f32>,
    /// One channel's taps ([`planar::plane`]).
    taps: Vec<f32>,
    /// One channel's zero-bordered plane ([`planar::plane`]).
    pad: Vec<f32>,
    /// The integer kernel's copies ([`int8::Int8Kernel`]).
    int8: int8::Int8Scratch,
    /// The output's sums channel-first, before [`Requantize`].
    planes: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// One image's input: its layout's floats, or i8 through [`Int8Input`].
enum Source<'a> {
    F32(&'a [f32]),
    I8(&'a [i8], Int8Input),
}

/// One image's output: floats, or i8 through [`Int8Output`].
enum Sink<'a> {
    F32(&'a mut [f32]),
    I8(&'a mut [i8], Int8Output),
    Requantized(&'a mut [i8], &'a Requantize),
}

impl NativeDepthwise {
    /// Whether images run plane by plane ([`planar::plane`]): channel-first maps wide
    /// enough, with finite weights and a float output clipped so that the planar kernel's
    /// zero border leaves the bits ([`planar::zeros_alike`]). Not to i8: there the
    /// quantizer's pass over each plane cost more than the transposes it saves (measured
    /// on EfficientNet-Lite0's int8 28² convs).
    pub fn planar(&self) -> bool {
        self.planes
            && !self.channels_last
            && self.finite
            && self.output_i8.is_none()
            && planar::suits(&self.geometry)
            // Integer sums: the sign of a zero is lost in the conversion anyway.
            && (self.requantize.is_some() || planar::zeros_alike(self.output_clip.as_ref()))
    }

    /// Whether channel-first images run on the integer kernel.
    pub fn runs_int8_kernel(&self) -> bool {
        self.int8.is_some() && !self.channels_last && int8::accelerated()
    }

    /// One image, on the integer kernel where [`Self::runs_int8_kernel`], else plane by
    /// plane where [`Self::planar`], else channel-last.
    fn image(&self, src: Source, dst: Sink, scratch: &mut Scratch) -> TractResult<()> {
        let (src, dst) = match (self.runs_int8_kernel(), &self.int8, src, dst) {
            (true, Some(kernel), Source::I8(x, _), Sink::Requantized(y, end)) => {
                ensure!(
                    kernel.image(x, end, y, &mut scratch.int8),
                    "NativeDepthwise: the int8 kernel refused {:?}",
                    self.geometry
                );
                return Ok(());
            }
            (_, _, src, dst) => (src, dst),
        };
        if self.planar() {
            self.planes(src, dst, scratch)
        } else {
            self.channel_last(src, dst, scratch)
        }
    }

    /// One image channel by channel, each plane through the ends on its way in and out.
    fn planes(&self, src: Source, dst: Sink, scratch: &mut Scratch) -> TractResult<()> {
        let g = &self.geometry;
        let (w, b) = (
            self.weights.try_as_plain_ram()?.as_slice::<f32>()?,
            self.bias.try_as_plain_ram()?.as_slice::<f32>()?,
        );
        let (hw_in, hw_out) = (g.h * g.w, g.out_h * g.out_w);
        // `planar` holds only for a clipped float output, or an int8 conv's requantized one
        // (each plane's exact sums in `sums`, then requantized).
        enum Out<'a> {
            Clipped(&'a mut [f32], Clip),
            Requantized(&'a mut [i8], &'a Requantize),
        }
        let mut out = match (dst, self.output_clip) {
            (Sink::F32(y), Some(clip)) => Out::Clipped(y, clip),
            (Sink::Requantized(y, end), _) => Out::Requantized(y, end),
            _ => bail!("NativeDepthwise: planar without a clipped or requantized output"),
        };
        let Scratch {
            taps, pad, planes, ..
        } = scratch;
        if planes.len() < hw_out {
            planes.resize(hw_out, 0.0);
        }
        taps.resize(g.kh * g.kw, 0.0);
        let Some(mut border) = planar::Border::new(g, pad) else {
            bail!("NativeDepthwise: {g:?} does not suit the planar kernel")
        };
        for c in 0..g.c {
            for (t, v) in taps.iter_mut().enumerate() {
                *v = w[t * g.c + c];
            }
            let (a, at) = (c * hw_in..(c + 1) * hw_in, c * hw_out..(c + 1) * hw_out);
            let sums = &mut planes[..hw_out];
            macro_rules! plane {
                ($x:expr, $load:expr) => {
                    match &mut out {
                        Out::Clipped(y, clip) => {
                            let clip = *clip;
                            let store = move |v| clip.apply(v);
                            planar::plane(
                                &mut border,
                                $x,
                                $load,
                                taps,
                                b[c],
                                &mut y[at],
                                store,
                                self.fused,
                            )
                        }
                        Out::Requantized(y, end) => {
                            let done = planar::plane(
                                &mut border,
                                $x,
                                $load,
                                taps,
                                b[c],
                                sums,
                                |v| v,
                                self.fused,
                            );
                            end.plane(c, sums, &mut y[at]);
                            done
                        }
                    }
                };
            }
            let done = match (&src, self.input_clip) {
                (Source::F32(x), None) => plane!(&x[a], |v| v),
                (Source::F32(x), Some(end)) => plane!(&x[a], move |v| end.apply(v)),
                (Source::I8(x, end), _) => {
                    let end = *end;
                    plane!(&x[a], move |v| end.apply(v))
                }
            };
            done.map_err(|e| format_err!("{e:?}"))?;
        }
        Ok(())
    }

    /// One image, through the channel-last copies in `scratch` where the layout or an
    /// int8 end needs them.
    fn channel_last(&self, src: Source, dst: Sink, scratch: &mut Scratch) -> TractResult<()> {
        let g = &self.geometry;
        let nhwc = if self.fused {
            kernel::nhwc
        } else {
            kernel::nhwc_unfused
        };
        let (w, b) = (
            self.weights.try_as_plain_ram()?.as_slice::<f32>()?,
            self.bias.try_as_plain_ram()?.as_slice::<f32>()?,
        );
        let (hw_in, hw_out) = (g.h * g.w, g.out_h * g.out_w);
        let (t_in, t_out, t_planes) =
            (&mut scratch.input, &mut scratch.output, &mut scratch.planes);
        // Grown, never shrunk nor cleared: each use writes what it reads.
        let grow = |v: &mut Vec<f32>, n: usize| {
            if v.len() < n {
                v.resize(n, 0.0);
            }
        };
        let input: &[f32] = match (src, self.channels_last, &self.input_clip) {
            (Source::F32(x), true, None) => x,
            (Source::F32(x), true, Some(end)) => {
                grow(t_in, x.len());
                let t_in = &mut t_in[..x.len()];
                ends::map_clip(x, t_in, end);
                t_in
            }
            (Source::F32(x), false, None) => {
                grow(t_in, x.len());
                let t_in = &mut t_in[..x.len()];
                ends::transpose(g.c, hw_in, x, t_in);
                t_in
            }
            (Source::F32(x), false, Some(end)) => {
                grow(t_in, x.len());
                let t_in = &mut t_in[..x.len()];
                ends::transpose_clip(g.c, hw_in, x, t_in, end);
                t_in
            }
            (Source::I8(x, end), true, _) => {
                grow(t_in, x.len());
                let t_in = &mut t_in[..x.len()];
                ends::map_in(x, t_in, &end);
                t_in
            }
            (Source::I8(x, end), false, _) => {
                grow(t_in, x.len());
                let t_in = &mut t_in[..x.len()];
                ends::transpose_in(g.c, hw_in, x, t_in, &end);
                t_in
            }
        };
        match (dst, self.channels_last) {
            (Sink::F32(y), true) => {
                let done = nhwc(g, input, w, b, y);
                if let Some(end) = &self.output_clip {
                    ends::clip_in_place(y, end);
                }
                done
            }
            (Sink::F32(y), false) => {
                grow(t_out, y.len());
                let t_out = &mut t_out[..y.len()];
                let done = nhwc(g, input, w, b, t_out);
                match &self.output_clip {
                    Some(end) => ends::transpose_clip(hw_out, g.c, t_out, y, end),
                    None => ends::transpose(hw_out, g.c, t_out, y),
                }
                done
            }
            (Sink::I8(y, end), layout) => {
                grow(t_out, y.len());
                let t_out = &mut t_out[..y.len()];
                let done = nhwc(g, input, w, b, t_out);
                if layout {
                    ends::map_out(t_out, y, &end);
                } else {
                    ends::transpose_out(hw_out, g.c, t_out, y, &end);
                }
                done
            }
            (Sink::Requantized(y, end), layout) => {
                grow(t_out, y.len());
                let t_out = &mut t_out[..y.len()];
                let done = nhwc(g, input, w, b, t_out);
                if layout {
                    end.rows(t_out, y);
                } else {
                    ends::transpose_requantize(hw_out, g.c, t_out, y, end, t_planes);
                }
                done
            }
        }
        .map_err(|e| format_err!("{e:?}"))
    }
}

impl EvalOp for NativeDepthwise {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let (image_in, image_out) = self.image_shapes();
        let shape = input.shape();
        let lead = self.batched as usize;
        ensure!(
            input.datum_type() == self.input_type()
                && shape.len() == 3 + lead
                && shape[lead..] == image_in,
            "NativeDepthwise: input {:?} {shape:?}, expected {:?} {}{image_in:?}",
            input.datum_type(),
            self.input_type(),
            if self.batched { "N×" } else { "" }
        );
        let n = if self.batched { shape[0] } else { 1 };
        let out_shape: Vec<usize> = if self.batched {
            vec![n, image_out[0], image_out[1], image_out[2]]
        } else {
            image_out.to_vec()
        };
        // Not zeroed: the memset cost ~4 % of the encoder's time, and every element is
        // written below.
        // SAFETY: both kernels and every end write each output element once before the
        // tensor is read; on an error the tensor is dropped unread.
        #[allow(unsafe_code)]
        let mut output = unsafe { Tensor::uninitialized_dt(self.output_type(), &out_shape)? };
        let (len_in, len_out) = (
            image_in.iter().product::<usize>(),
            image_out.iter().product::<usize>(),
        );
        {
            let x = input.try_as_plain_ram()?;
            let mut y = output.try_as_plain_ram_mut()?;
            SCRATCH.with_borrow_mut(|scratch| {
                for i in 0..n {
                    let (a, b) = (i * len_in..(i + 1) * len_in, i * len_out..(i + 1) * len_out);
                    let src = match self.input_i8 {
                        Some(end) => Source::I8(&x.as_slice::<i8>()?[a], end),
                        None => Source::F32(&x.as_slice::<f32>()?[a]),
                    };
                    let dst = match (&self.requantize, self.output_i8) {
                        (Some(end), _) => Sink::Requantized(&mut y.as_slice_mut::<i8>()?[b], end),
                        (None, Some(end)) => Sink::I8(&mut y.as_slice_mut::<i8>()?[b], end),
                        (None, None) => Sink::F32(&mut y.as_slice_mut::<f32>()?[b]),
                    };
                    self.image(src, dst, scratch)?;
                }
                TractResult::Ok(())
            })?;
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for NativeDepthwise {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let [input] = inputs else {
            bail!("NativeDepthwise takes one input, got {}", inputs.len())
        };
        let (image_in, image_out) = self.image_shapes();
        let lead = self.batched as usize;
        ensure!(
            input.datum_type == self.input_type()
                && input.rank() == 3 + lead
                && (0..3).all(|i| input.shape[i + lead] == image_in[i].to_dim()),
            "NativeDepthwise: input {input:?}, expected {:?} {}{image_in:?}",
            self.input_type(),
            if self.batched { "N×" } else { "" }
        );
        let mut shape: TVec<TDim> = if self.batched {
            tvec![input.shape[0].clone()]
        } else {
            tvec![]
        };
        shape.extend(image_out.iter().map(|d| d.to_dim()));
        Ok(tvec!(self.output_type().fact(shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let g = &self.geometry;
        let per_image = g.output_len().unwrap_or(0) * g.kh * g.kw;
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

    fn op(channels_last: bool) -> NativeDepthwise {
        let g = Geometry::new(3, 4, 5, (3, 3), (1, 1), (1, 1)).unwrap();
        let w = (0..27).map(|i| i as f32 / 27.0).collect();
        NativeDepthwise::new(g, channels_last, w, vec![0.5, -1.0, 2.0]).unwrap()
    }

    #[test]
    fn both_layouts_compute_the_same_convolution() {
        let nchw: Vec<f32> = (0..2 * 60).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let x = tract_ndarray::Array4::from_shape_vec((2, 3, 4, 5), nchw).unwrap();
        let first = op(false)
            .eval(
                &EvalContext::out_of_plan(),
                tvec!(Tensor::from(x.clone()).into()),
            )
            .unwrap();
        let nhwc = x
            .view()
            .permuted_axes([0, 2, 3, 1])
            .as_standard_layout()
            .to_owned();
        let last = op(true)
            .eval(
                &EvalContext::out_of_plan(),
                tvec!(Tensor::from(nhwc).into()),
            )
            .unwrap();
        let first = first[0].to_plain_array_view::<f32>().unwrap().to_owned();
        let last = last[0].to_plain_array_view::<f32>().unwrap();
        assert_eq!(first.shape(), &[2, 3, 4, 5]);
        assert_eq!(first.view().permuted_axes(&[0, 2, 3, 1][..]), last);
        // Pixel (0, 0) of channel 0: the four taps inside the image, plus the bias.
        let x0 = |y: usize, xx: usize| x[[0, 0, y, xx]];
        let w = |t: usize| (t * 3) as f32 / 27.0;
        let want = 0.5 + w(4) * x0(0, 0) + w(5) * x0(0, 1) + w(7) * x0(1, 0) + w(8) * x0(1, 1);
        assert!((first[[0, 0, 0, 0]] - want).abs() < 1e-5);
    }

    /// Without the batch axis (tract's single-image plans): the same numbers.
    #[test]
    fn unbatched_maps_give_the_batched_result() {
        let nchw: Vec<f32> = (0..60).map(|i| ((i * 5) % 13) as f32 - 6.0).collect();
        for channels_last in [false, true] {
            let x4 = Tensor::from_shape(
                if channels_last {
                    &[1, 4, 5, 3]
                } else {
                    &[1, 3, 4, 5]
                },
                &nchw,
            )
            .unwrap();
            let x3 = Tensor::from_shape(
                if channels_last {
                    &[4, 5, 3]
                } else {
                    &[3, 4, 5]
                },
                &nchw,
            )
            .unwrap();
            let a = op(channels_last)
                .eval(&EvalContext::out_of_plan(), tvec!(x4.into()))
                .unwrap();
            let b = op(channels_last)
                .unbatched()
                .eval(&EvalContext::out_of_plan(), tvec!(x3.clone().into()))
                .unwrap();
            assert_eq!(b[0].shape().len(), 3);
            let a: Vec<f32> = a[0]
                .to_plain_array_view::<f32>()
                .unwrap()
                .iter()
                .copied()
                .collect();
            let b: Vec<f32> = b[0]
                .to_plain_array_view::<f32>()
                .unwrap()
                .iter()
                .copied()
                .collect();
            assert_eq!(a, b);
            let fact = f32::fact(x3.shape());
            assert!(op(channels_last).unbatched().output_facts(&[&fact]).is_ok());
            assert!(op(channels_last).output_facts(&[&fact]).is_err());
        }
    }

    /// A wide channel-first map with a clipped float output runs plane by plane, its
    /// channel-last twin on the other kernel: the same bits with every input end, fused or
    /// not (and the other ends, which stay channel-last, too).
    #[test]
    fn planes_and_channel_last_give_the_same_bits() {
        for (w, stride) in [(20, (2, 1)), (66, (1, 2))] {
            planes_and_channel_last_agree(w, stride);
        }
    }

    fn planes_and_channel_last_agree(w: usize, stride: (usize, usize)) {
        let (c, h) = (5, 9);
        let g = Geometry::strided(c, h, w, (3, 3), (1, 1), (1, 1), stride).unwrap();
        let weights: Vec<f32> = (0..9 * c)
            .map(|i| ((i * 37) % 19) as f32 / 7.0 - 1.3)
            .collect();
        let bias: Vec<f32> = (0..c).map(|i| i as f32 * 0.3 - 0.7).collect();
        let i8s: Vec<i8> = (0..c * h * w).map(|i| ((i * 53) % 251) as i8).collect();
        let floats: Vec<f32> = i8s.iter().map(|&v| v as f32 / 17.0).collect();
        let clip = Clip { lo: 0.0, hi: 6.0 };
        let input = Int8Input {
            scale: 0.05,
            zero_point: -3,
            lo: 0.0,
            hi: 6.0,
        };
        let output = Int8Output {
            lo: 0.0,
            hi: 6.0,
            scale: 1.0 / 0.04,
            zero_point: -128,
        };
        let run = |op: &NativeDepthwise, x: Tensor| -> Tensor {
            op.eval(&EvalContext::out_of_plan(), tvec!(x.into()))
                .unwrap()
                .remove(0)
                .into_tensor()
        };
        let nchw = |v: &Tensor| v.clone().into_shape(&[1, c, h, w]).unwrap();
        let nhwc = |v: &Tensor| {
            let t = v.clone().into_shape(&[1, c, h, w]).unwrap();
            t.permute_axes(&[0, 2, 3, 1]).unwrap()
        };
        for fused in [true, false] {
            for (i8_in, i8_out, clip_in, clip_out) in [
                (false, false, false, false),
                (false, false, false, true),
                (false, false, true, true),
                (true, false, false, true),
                (false, true, true, false),
                (true, true, false, false),
            ] {
                let build = |last: bool| {
                    let mut op =
                        NativeDepthwise::new(g, last, weights.clone(), bias.clone()).unwrap();
                    if !fused {
                        op = op.unfused();
                    }
                    if i8_in {
                        op = op.with_input_i8(input);
                    }
                    if i8_out {
                        op = op.with_output_i8(output);
                    }
                    if clip_in {
                        op = op.with_input_clip(clip);
                    }
                    if clip_out {
                        op = op.with_output_clip(clip);
                    }
                    op
                };
                let (first, last) = (build(false), build(true));
                assert_eq!(first.planar(), clip_out && !i8_out);
                assert!(!last.planar());
                let x = if i8_in {
                    tensor1(&i8s)
                } else {
                    tensor1(&floats)
                };
                let a = run(&first, nchw(&x));
                let b = run(&last, nhwc(&x)).permute_axes(&[0, 3, 1, 2]).unwrap();
                let case = (fused, i8_in, i8_out, clip_in, clip_out);
                assert_eq!(a.shape(), &[1, c, g.out_h, g.out_w], "{case:?}");
                if i8_out {
                    let v = |t: &Tensor| -> Vec<i8> {
                        t.to_plain_array_view::<i8>()
                            .unwrap()
                            .iter()
                            .copied()
                            .collect()
                    };
                    assert_eq!(v(&a), v(&b), "{case:?}");
                } else {
                    let bits = |t: &Tensor| -> Vec<u32> {
                        let view = t.to_plain_array_view::<f32>().unwrap();
                        view.iter().map(|v| v.to_bits()).collect()
                    };
                    assert_eq!(bits(&a), bits(&b), "{case:?}");
                }
            }
        }
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let bad = Tensor::zero::<f32>(&[1, 3, 4, 6]).unwrap();
        assert!(op(false)
            .eval(&EvalContext::out_of_plan(), tvec!(bad.into()))
            .is_err());
        let fact = f32::fact([1, 4, 5, 3]);
        assert!(op(false).output_facts(&[&fact]).is_err());
        assert!(op(true).output_facts(&[&fact]).is_ok());
        let g = Geometry::new(3, 4, 5, (3, 3), (1, 1), (1, 1)).unwrap();
        assert!(NativeDepthwise::new(g, true, vec![0.0; 26], vec![0.0; 3]).is_err());
    }
}
