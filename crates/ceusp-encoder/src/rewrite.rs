//! Graph rewrites applied to the model between tract's declutter and its code
//! generation: what makes the int8 encoder pay off under tract. Each is a rule (a `pub fn`
//! from a node to a patch) run as one optimizer pass; [`Rewrites`] picks them.
//!
//! Exact rewrites (same arithmetic, bit-identical descriptors; only the loops change):
//! - [`merge_quantized_spatial_axes`]: tract lowers a 1×1 convolution to an `EinSum` over
//!   `N·C·H·W`, and for float einsums merges the two spatial axes so the matmul runs once
//!   with `n = H·W`. That merge only handles two-input einsums; a quantized einsum has
//!   nine inputs (operands, bias, zero points and scales), so the int8 model's pointwise
//!   convs ran as one small matmul *per image row* (measured: 22.8 ms of matmuls per
//!   image against 4.9 ms for f32 on the bundled model). The rule reshapes the activation
//!   `N×C×H×W → N×C×(H·W)`, rewires the einsum over the merged axis and splits it back.
//! - [`depthwise_channels_last`], [`split_slow_reduction`], [`leading_axis_sum`]: layouts
//!   tract handles slowly.
//! - [`native_pointwise`]: the quantized 1×1 convs (per-channel scales) as one pass each
//!   on our [`NativePointwiseI8`], zero points and requantization fused (AVX2 CPUs).
//! - [`native_pointwise_f32`]: the float 1×1 convs, with their bias and ReLU6, on our
//!   [`NativePointwiseF32`], which reads the image without tract's packing pass.
//! - [`native_direct_conv`]: the stem (a full conv over three channels), with its ReLU6,
//!   on our [`NativeDirectConv`], which reads the taps without tract's im2col pass and
//!   sums them in tract's order.
//! - [`native_broadcast_mul`]: products of two broadcasting maps (the RCA's attention
//!   weights) on our [`NativeBroadcastMul`].
//! - [`native_quantize`]: the activation quantizers on our vectorised [`NativeQuantizeI8`].
//! - [`native_clamp`]: where tract's int8 matmul runs, the i32 `Min` then `Max` before
//!   each int8 conv's cast as one pass of our [`NativeClampI32`].
//! - [`native_scale`]: where tract's int8 matmul runs, the per-channel requantizing
//!   `Scale` and the zero point's `Add` behind it as one pass of our [`NativeScaleI32`].
//! - [`drop_zero_weight_offsets`]: where tract's int8 matmul runs (no AVX2), its
//!   correction for the weights' zero point is dropped when that zero point is 0
//!   (symmetric weights): `x − 0 · Σa` is `x`, and `Σa` was a pass over the activations.
//! - [`native_lut`]: the int8 GELU tables on our vectorised [`NativeLut`].
//!
//! Not bit-exact in float models (fused multiply-adds), bit-exact in int8 ones:
//! - [`native_depthwise`]: the depthwise convs on our vectorised [`NativeDepthwise`]:
//!   float ones, and int8 ones (`QLinearConv` with one filter per channel), whose integer
//!   sums the float kernels compute exactly.

use std::sync::atomic::{AtomicUsize, Ordering};

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::array::Slice;
use tract_onnx::tract_core::ops::cnn::{Conv, KernelFormat};
use tract_onnx::tract_core::ops::einsum::EinSum;
use tract_onnx::tract_core::ops::math::max;
use tract_onnx::tract_core::ops::nn::{DataFormat, Reduce, Reducer};
use tract_onnx::tract_core::optim::{Optimizer, OptimizerSession, TypedPass};

use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;
use tract_onnx::tract_core::ops::quant::{LookupTable, QuantizeLinearI8};

use super::broadcast::NativeBroadcastMul;
use super::clamp::NativeClampI32;
use super::depthwise::{
    int8, requantize, Clip, Geometry, Int8Input, Int8Output, NativeDepthwise, Requantize,
};
use super::direct::{self, DirectConv, NativeDirectConv};
use super::lut::NativeLut;
use super::pointwise::{self, NativePointwiseF32, NativePointwiseI8, Pointwise, PointwiseF32};
use super::quantize::NativeQuantizeI8;
use super::scale::NativeScaleI32;

/// Which rewrites run. [`crate::Encoder::load`] uses [`Rewrites::ALL`];
/// [`Rewrites::NONE`] is stock tract (what the benchmark compares against).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rewrites {
    /// [`merge_quantized_spatial_axes`]: one matmul over `H·W` per quantized 1×1 conv.
    pub merge_quantized_spatial_axes: bool,
    /// [`depthwise_channels_last`]: narrow float depthwise convs run channel-last.
    pub depthwise_channels_last: bool,
    /// [`split_slow_reduction`]: the RCA's max pools over a short inner axis.
    pub split_slow_reductions: bool,
    /// [`leading_axis_sum`]: sums and means behind unit axes run on tract's fast path.
    pub leading_axis_sums: bool,
    /// [`native_pointwise`]: quantized 1×1 convs run as [`NativePointwiseI8`] (where the
    /// CPU has its AVX2 kernel; elsewhere the rule leaves tract's).
    pub native_pointwise: bool,
    /// [`native_pointwise_f32`]: float 1×1 convs run as [`NativePointwiseF32`] (where the
    /// CPU has its AVX2 or AVX-512 kernel).
    pub native_pointwise_f32: bool,
    /// [`native_depthwise`]: float depthwise convs run on our vectorised kernel
    /// ([`NativeDepthwise`]); where it fires, [`depthwise_channels_last`] has nothing left.
    pub native_depthwise: bool,
    /// With [`Self::native_depthwise`]: wide channel-first maps run plane by plane
    /// ([`super::depthwise::planar`]) instead of transposed to channel-last. Same bits.
    pub planar_depthwise: bool,
    /// [`native_direct_conv`]: float full convs over few input channels (the stem) run as
    /// [`NativeDirectConv`] (where the CPU has its AVX2 or AVX-512 build).
    pub native_direct_conv: bool,
    /// [`native_broadcast_mul`]: products of two broadcasting maps run as
    /// [`NativeBroadcastMul`].
    pub native_broadcast_mul: bool,
    /// [`native_quantize`]: activation quantizers run vectorised ([`NativeQuantizeI8`]).
    pub native_quantize: bool,
    /// [`drop_zero_weight_offsets`]: no weight zero-point correction where it is 0.
    pub zero_weight_offsets: bool,
    /// [`native_clamp`]: i32 `Min` then `Max` as one [`NativeClampI32`].
    pub native_clamp: bool,
    /// [`native_scale`]: per-channel `Scale` (and its zero point) as one [`NativeScaleI32`].
    pub native_scale: bool,
    /// [`native_lut`]: byte lookup tables (GELU) run vectorised ([`NativeLut`]).
    pub native_lut: bool,
}

impl Rewrites {
    /// Every rewrite (the default).
    pub const ALL: Rewrites = Rewrites {
        merge_quantized_spatial_axes: true,
        depthwise_channels_last: true,
        split_slow_reductions: true,
        leading_axis_sums: true,
        native_pointwise: true,
        native_pointwise_f32: true,
        native_depthwise: true,
        planar_depthwise: true,
        native_direct_conv: true,
        native_broadcast_mul: true,
        native_quantize: true,
        zero_weight_offsets: true,
        native_clamp: true,
        native_scale: true,
        native_lut: true,
    };
    /// None: tract's `into_optimized` as is.
    pub const NONE: Rewrites = Rewrites {
        merge_quantized_spatial_axes: false,
        depthwise_channels_last: false,
        split_slow_reductions: false,
        leading_axis_sums: false,
        native_pointwise: false,
        native_pointwise_f32: false,
        native_depthwise: false,
        planar_depthwise: false,
        native_direct_conv: false,
        native_broadcast_mul: false,
        native_quantize: false,
        zero_weight_offsets: false,
        native_clamp: false,
        native_scale: false,
        native_lut: false,
    };
}

impl Default for Rewrites {
    fn default() -> Self {
        Rewrites::ALL
    }
}

/// How many nodes each rewrite changed in one model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Applied {
    /// Quantized einsums now run over merged spatial axes.
    pub merged_quantized_einsums: usize,
    /// Depthwise convs now run channel-last.
    pub channels_last_depthwise: usize,
    /// Max reductions split into element-wise maxima.
    pub split_reductions: usize,
    /// Sums and means moved onto leading axes.
    pub leading_axis_sums: usize,
    /// Quantized 1×1 convs now run as [`NativePointwiseI8`].
    pub native_pointwise: usize,
    /// Float 1×1 convs now run as [`NativePointwiseF32`].
    pub native_pointwise_f32: usize,
    /// Depthwise convs now run as [`NativeDepthwise`].
    pub native_depthwise: usize,
    /// Of those, the ones that run plane by plane.
    pub planar_depthwise: usize,
    /// Full convs over few input channels now run as [`NativeDirectConv`].
    pub native_direct_conv: usize,
    /// Broadcast products now run as [`NativeBroadcastMul`].
    pub native_broadcast_mul: usize,
    /// Quantizers now run as [`NativeQuantizeI8`].
    pub native_quantize: usize,
    /// Weight zero-point corrections of 0 dropped.
    pub zero_weight_offsets: usize,
    /// i32 `Min` + `Max` pairs now run as [`NativeClampI32`].
    pub native_clamp: usize,
    /// Per-channel `Scale`s now run as [`NativeScaleI32`].
    pub native_scale: usize,
    /// Lookup tables now run as [`NativeLut`].
    pub native_lut: usize,
}

/// Declutters `model`, applies the chosen rewrites, then runs tract's code generation:
/// what `TypedModel::into_optimized` does, with our passes placed just before tract's own
/// axis merge (before `EinSum` and `Conv` are lowered; a declutter pass would fold the
/// reshapes back).
///
/// Fails with a [`PassListMismatch`] (inside the `TractError`) when tract's codegen
/// passes are not [`TRACT_CODEGEN_PASSES`] and a rewrite is on: ours would land between
/// other passes than the ones they were placed and measured for.
pub fn into_optimized(model: TypedModel, rewrites: Rewrites) -> TractResult<(TypedModel, Applied)> {
    optimize_with(model, rewrites, Optimizer::codegen())
}

/// [`into_optimized`] with `codegen` for tract's codegen passes.
fn optimize_with(
    mut model: TypedModel,
    rewrites: Rewrites,
    mut codegen: Optimizer,
) -> TractResult<(TypedModel, Applied)> {
    if rewrites != Rewrites::NONE {
        check_codegen_passes(&pass_names(&codegen))?;
    }
    model.declutter()?;
    // The requantization scales of tract's own plan, for `native_pointwise`.
    let scales = if (rewrites.native_pointwise && pointwise::kernel::accelerated()
        || rewrites.native_depthwise)
        && is_quantized(&model)
    {
        Arc::new(TractScales::of(&model)?)
    } else {
        Arc::new(TractScales::default())
    };
    // tract's codegen passes; ours go in before its axis merge (index 1), except the
    // last one, which goes after its fusions.
    const TRACT_PASSES: usize = TRACT_CODEGEN_PASSES.len();
    let mut added = 0;
    let mut add_at = |on: bool, rule: Arc<DynRule>, last: bool| {
        let pass = RulePass {
            rule,
            applied: Arc::new(AtomicUsize::new(0)),
        };
        let applied = pass.applied.clone();
        if on {
            // Index 0 is constant propagation; tract's own axis merge follows at 1.
            let at = if last { TRACT_PASSES + added } else { 1 };
            codegen.add_pass(at, Box::new(pass));
            added += 1;
        }
        applied
    };
    let mut add = |on: bool, rule: Rule| add_at(on, Arc::new(rule), false);
    let merged = add(
        rewrites.merge_quantized_spatial_axes,
        merge_quantized_spatial_axes,
    );
    let channels_last = add(rewrites.depthwise_channels_last, depthwise_channels_last);
    let reductions = add(rewrites.split_slow_reductions, split_slow_reduction);
    // Added after `depthwise_channels_last`, so it runs first (each goes in at index 1)
    // and claims the depthwise convs before that one sees them.
    let planar = Arc::new(AtomicUsize::new(0));
    let native = add_at(
        rewrites.native_depthwise,
        Arc::new({
            let (on, planar, scales) = (rewrites.planar_depthwise, planar.clone(), scales.clone());
            move |model: &TypedModel, node: &TypedNode| {
                let patch = native_depthwise_with(model, node, on, &scales)?;
                if let Some((_, true)) = patch {
                    planar.fetch_add(1, Ordering::Relaxed);
                }
                Ok(patch.map(|(patch, _)| patch))
            }
        }),
        false,
    );
    let direct = add_at(
        rewrites.native_direct_conv,
        Arc::new(native_direct_conv),
        false,
    );
    let pointwise_f32 = add_at(
        rewrites.native_pointwise_f32,
        Arc::new(native_pointwise_f32),
        false,
    );
    let broadcast_mul = add_at(
        rewrites.native_broadcast_mul,
        Arc::new(native_broadcast_mul),
        false,
    );
    // Before the spatial-axis merge, which would otherwise take these einsums first.
    let pointwise = add_at(
        rewrites.native_pointwise,
        Arc::new(move |model: &TypedModel, node: &TypedNode| {
            native_pointwise(model, node, &scales)
        }),
        false,
    );
    // After tract's fusions, on the quantizers they leave.
    let quantize = add_at(rewrites.native_quantize, Arc::new(native_quantize), true);
    let lut = add_at(rewrites.native_lut, Arc::new(native_lut), true);
    let zero_offsets = add_at(
        rewrites.zero_weight_offsets,
        Arc::new(drop_zero_weight_offsets),
        true,
    );
    let clamps = add_at(rewrites.native_clamp, Arc::new(native_clamp), true);
    let scales_i32 = add_at(rewrites.native_scale, Arc::new(native_scale), true);
    // After tract's declutter, which would fold the unit axes back in.
    let leading_sums = add_at(rewrites.leading_axis_sums, Arc::new(leading_axis_sum), true);
    model.optimize_with_session(&mut codegen.session())?;
    let applied = Applied {
        merged_quantized_einsums: merged.load(Ordering::Relaxed),
        channels_last_depthwise: channels_last.load(Ordering::Relaxed),
        split_reductions: reductions.load(Ordering::Relaxed),
        leading_axis_sums: leading_sums.load(Ordering::Relaxed),
        native_pointwise: pointwise.load(Ordering::Relaxed),
        native_pointwise_f32: pointwise_f32.load(Ordering::Relaxed),
        native_broadcast_mul: broadcast_mul.load(Ordering::Relaxed),
        native_depthwise: native.load(Ordering::Relaxed),
        planar_depthwise: planar.load(Ordering::Relaxed),
        native_direct_conv: direct.load(Ordering::Relaxed),
        native_quantize: quantize.load(Ordering::Relaxed),
        zero_weight_offsets: zero_offsets.load(Ordering::Relaxed),
        native_clamp: clamps.load(Ordering::Relaxed),
        native_scale: scales_i32.load(Ordering::Relaxed),
        native_lut: lut.load(Ordering::Relaxed),
    };
    Ok((model, applied))
}

/// tract's codegen passes, by name ([`pass_names`]), that [`into_optimized`] places ours
/// among (tract 0.23.10): ours go in after constant propagation (index 0) and after the
/// fusions (the last).
pub const TRACT_CODEGEN_PASSES: [&str; 6] = [
    "PropConst",
    "MergeConsecutiveSameRoleAxes",
    "codegen",
    "declutter",
    "PushSplitDown",
    "fuse",
];

/// tract's codegen passes are not [`TRACT_CODEGEN_PASSES`] (another tract version): the
/// graph rewrites' places in the list would be wrong, so [`into_optimized`] refuses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PassListMismatch {
    /// The passes the rewrites are placed for.
    pub expected: Vec<String>,
    /// tract's passes.
    pub found: Vec<String>,
}

impl std::fmt::Display for PassListMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "tract's codegen passes are {:?}, the graph rewrites are placed for {:?} \
             (tract 0.23.10); load with Rewrites::NONE or update rewrite.rs",
            self.found, self.expected
        )
    }
}

impl std::error::Error for PassListMismatch {}

/// The names of `optimizer`'s passes: each one's `Debug` up to any `(` (`PropConst(0)`
/// is `PropConst`; tract's per-op passes print their name, e.g. `codegen`).
pub fn pass_names(optimizer: &Optimizer) -> Vec<String> {
    optimizer
        .passes
        .iter()
        .map(|p| {
            let name = format!("{p:?}");
            name.split('(').next().unwrap_or_default().to_string()
        })
        .collect()
}

/// `Ok` when `found` is [`TRACT_CODEGEN_PASSES`].
pub fn check_codegen_passes(found: &[String]) -> Result<(), PassListMismatch> {
    if found.iter().map(String::as_str).eq(TRACT_CODEGEN_PASSES) {
        return Ok(());
    }
    Err(PassListMismatch {
        expected: TRACT_CODEGEN_PASSES.iter().map(|s| s.to_string()).collect(),
        found: found.to_vec(),
    })
}

/// One rewrite: the patch for one node, or `None` to leave the node as it is.
type Rule = fn(&TypedModel, &TypedNode) -> TractResult<Option<TypedModelPatch>>;

/// A rule that may hold data (what the optimizer pass runs).
type DynRule =
    dyn Fn(&TypedModel, &TypedNode) -> TractResult<Option<TypedModelPatch>> + Send + Sync;

/// A rule as an optimizer pass: patches the first node (in evaluation order) the
/// rule takes, counting the patches. Each rule's patch comes from [`patch_once`], so a
/// later declutter that undoes it cannot make the optimizer loop.
#[derive(Clone)]
struct RulePass {
    rule: Arc<DynRule>,
    applied: Arc<AtomicUsize>,
}

impl std::fmt::Debug for RulePass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RulePass")
            .field("applied", &self.applied)
            .finish_non_exhaustive()
    }
}

impl TypedPass for RulePass {
    fn reset(&mut self) -> TractResult<()> {
        Ok(())
    }

    fn next(
        &mut self,
        _session: &mut OptimizerSession,
        model: &TypedModel,
    ) -> TractResult<Option<TypedModelPatch>> {
        for id in model.eval_order()? {
            if let Some(patch) = (self.rule)(model, model.node(id))? {
                self.applied.fetch_add(1, Ordering::Relaxed);
                return Ok(Some(patch));
            }
        }
        Ok(None)
    }
}

/// An empty patch named for the rule and the node, marked so the optimizer applies it at
/// most once: a later declutter may fold our reshapes and transposes back.
fn patch_once(rule: &str, node: &str) -> TypedModelPatch {
    let name = format!("{rule} {node}");
    let mut patch = TypedModelPatch::new(name.clone());
    patch.dont_apply_twice = Some(name);
    patch
}

/// A once-only patch ([`patch_once`]) putting `op` in place of `node`, on its first
/// input; `None` (the node stays) unless `op` computes the node's very output fact
/// (datum type and shape) from that input.
fn replace_unary<O: TypedOp>(
    rule: &str,
    model: &TypedModel,
    node: &TypedNode,
    op: O,
) -> TractResult<Option<TypedModelPatch>> {
    let input_fact = model.outlet_fact(node.inputs[0])?;
    let output_fact = model.outlet_fact(OutletId::new(node.id, 0))?;
    match op.output_facts(&[input_fact]) {
        Ok(facts)
            if facts[0].datum_type == output_fact.datum_type
                && facts[0].shape == output_fact.shape => {}
        _ => return Ok(None),
    }
    let mut patch = patch_once(rule, &node.name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// `node`'s conv when it is a float depthwise convolution (one filter per channel,
/// kernel and bias as inputs) over an f32 image map, with or without the batch axis
/// (tract drops it from single-image plans): what both depthwise rules rewrite.
fn float_depthwise<'a>(model: &TypedModel, node: &'a TypedNode) -> TractResult<Option<&'a Conv>> {
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    let fact = model.outlet_fact(node.inputs[0])?;
    let c = conv.input_channels();
    let depthwise = conv.group > 1 && conv.group == c && conv.output_channels() == c;
    Ok((depthwise
        && conv.q_params.is_none()
        && node.inputs.len() == 3
        && fact.datum_type == f32::datum_type()
        && (fact.rank() == 4 || fact.rank() == 3))
        .then_some(conv))
}

/// The rule of the module docs: a quantized einsum over merged spatial axes.
pub fn merge_quantized_spatial_axes(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(op) = node.op_as::<EinSum>() else {
        return Ok(None);
    };
    match merge_plan(model, node, op)? {
        Some(plan) => plan.patch(model, node, op).map(Some),
        None => Ok(None),
    }
}

/// Which axes of which operand to merge.
struct MergePlan {
    /// The operand (0 or 1) whose consecutive axes are merged.
    slot: usize,
    /// Their labels, in order; the first one stays and carries the product.
    group: Vec<char>,
}

/// A plan when `node` is a quantized einsum (9 inputs) with two or more non-unit axes
/// that appear, consecutive and in the same order, in one operand and in the output
/// only (spatial axes of a pointwise conv).
fn merge_plan(model: &TypedModel, node: &TypedNode, op: &EinSum) -> TractResult<Option<MergePlan>> {
    if op.q_params.is_none() || node.inputs.len() != 9 || op.axes.output_count() != 1 {
        return Ok(None);
    }
    for slot in 0..2 {
        let fact = model.outlet_fact(node.inputs[slot])?;
        if fact.is_exotic() || fact.rank() != op.axes.rank(InOut::In(slot)) {
            continue;
        }
        let order: Vec<&Axis> = op.axes.axes(InOut::In(slot)).collect();
        // An axis of this operand only, and of the output, touching no other input.
        let free = |a: &Axis| {
            a.inputs[slot].len() == 1
                && a.outputs[0].len() == 1
                && (0..node.inputs.len()).all(|i| i == slot || a.inputs[i].is_empty())
        };
        let mut i = 0;
        while i < order.len() {
            let mut j = i;
            while j < order.len()
                && free(order[j])
                && (j == i || order[j].outputs[0][0] == order[j - 1].outputs[0][0] + 1)
            {
                j += 1;
            }
            if j - i >= 2 {
                let non_unit = (i..j).filter(|&p| !fact.shape[p].is_one()).count();
                if non_unit >= 2 {
                    let group = order[i..j].iter().map(|a| a.repr).collect();
                    return Ok(Some(MergePlan { slot, group }));
                }
            }
            i = j.max(i + 1);
        }
    }
    Ok(None)
}

impl MergePlan {
    fn patch(
        &self,
        model: &TypedModel,
        node: &TypedNode,
        op: &EinSum,
    ) -> TractResult<TypedModelPatch> {
        let name = &node.name;
        let in_fact = model.outlet_fact(node.inputs[self.slot])?;
        let out_fact = model.outlet_fact(OutletId::new(node.id, 0))?;
        let in_at = op.axes.axis(self.group[0])?.inputs[self.slot][0];
        let out_at = op.axes.axis(self.group[0])?.outputs[0][0];
        let n = self.group.len();
        let in_dims: TVec<TDim> = in_fact.shape.iter().skip(in_at).take(n).cloned().collect();
        let out_dims: TVec<TDim> = out_fact
            .shape
            .iter()
            .skip(out_at)
            .take(n)
            .cloned()
            .collect();
        let merged: TDim = in_dims.iter().product();

        let mut patch = patch_once("merge-quantized-spatial-axes", name);
        let mut taps = patch.taps(model, &node.inputs)?;
        taps[self.slot] = patch.wire_node(
            format!("{name}.merge_spatial"),
            AxisOp::Reshape(in_at, in_dims, tvec![merged.clone()]),
            &[taps[self.slot]],
        )?[0];
        let mut axes = op.axes.clone();
        for &label in &self.group[1..] {
            axes = axes.remove_axis(label)?;
        }
        let merged_op = EinSum {
            axes,
            operating_dt: op.operating_dt,
            q_params: op.q_params,
        };
        let wire = patch.wire_node(name, merged_op, &taps)?[0];
        let wire = patch.wire_node(
            format!("{name}.split_spatial"),
            AxisOp::Reshape(out_at, tvec![merged], out_dims),
            &[wire],
        )?[0];
        patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
        Ok(patch)
    }
}

/// Runs the float depthwise convolutions that tract left channel-first (`N×C×H×W`)
/// channel-last instead: transpose in, an `NHWC` conv, transpose back.
///
/// tract's declutter moves the float model's ConvNeXt blocks to channel-last, where its
/// depthwise kernel vectorises over channels. In the int8 model the quantized ops around
/// each depthwise conv keep it channel-first, where the 7×7 taps over a 10×10 or 5×5 map
/// are mostly padding: measured 0.58 ms against 0.22 ms channel-last for 160×10×10. The
/// two transposes cost a copy of the activation each (64 KB there).
///
/// Only small, narrow maps are moved ([`channels_last_pays`]). Measured per element
/// (7×7 taps), tract's channel-last kernel costs 12–17 ns whatever the map, its
/// channel-first one 5 ns at W = 64, 8 at 32–40, 15 at 16, 20 at 20, 33–44 at 5–10: on
/// ConvNeXt-T at 256² moving the 64×64×96 stage made it 3× slower (6.7 against 2.1 ms).
pub fn depthwise_channels_last(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(conv) = float_depthwise(model, node)? else {
        return Ok(None);
    };
    let fact = model.outlet_fact(node.inputs[0])?;
    if conv.pool_spec.data_format != DataFormat::NCHW || !channels_last_pays(&fact.shape) {
        return Ok(None);
    }
    let name = &node.name;
    let mut patch = patch_once("depthwise-channels-last", name);
    let mut taps = patch.taps(model, &node.inputs)?;
    taps[0] = patch.wire_node(
        format!("{name}.to_channels_last"),
        AxisOp::Move(1, 3),
        &[taps[0]],
    )?[0];
    let mut nhwc = conv.clone();
    nhwc.pool_spec.data_format = DataFormat::NHWC;
    let wire = patch.wire_node(name, nhwc, &taps)?[0];
    let wire = patch.wire_node(
        format!("{name}.to_channels_first"),
        AxisOp::Move(3, 1),
        &[wire],
    )?[0];
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Whether an `N×C×H×W` depthwise conv is worth running channel-last: rows of at most 20
/// and at most 64 Ki elements per image (so the two transposes stay cheap; at 16×16×384
/// the kernels are even and the transposes would cost more than they save).
pub fn channels_last_pays(shape: &ShapeFact) -> bool {
    let dims: Vec<Option<usize>> = shape.iter().map(|d| d.to_usize().ok()).collect();
    match dims.as_slice() {
        [_, Some(c), Some(h), Some(w)] => *w <= 20 && c * h * w <= 65_536,
        _ => false,
    }
}

/// The longest axis a max is split along ([`split_slow_reduction`]).
pub const SHORT_AXIS: usize = 16;

/// Replaces a float max over one short inner axis (at most [`SHORT_AXIS`] long), which
/// tract runs on a slow generic path, by a chain of element-wise maxima of its slices
/// (exact). Measured on the RCA branches' spatial pools over 1×5×5×320: 0.42 ms each,
/// against 0.009 ms for tract's mean over the same axis.
///
/// (Splitting the multi-axis means the same way into one-axis means loops: tract's
/// declutter fuses consecutive reductions back.)
pub fn split_slow_reduction(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(reduce) = node.op_as::<Reduce>() else {
        return Ok(None);
    };
    let fact = model.outlet_fact(node.inputs[0])?;
    let (Reducer::Max, &[axis]) = (&reduce.reducer, reduce.axes.as_slice()) else {
        return Ok(None);
    };
    let len = fact.shape[axis].to_usize().unwrap_or(0);
    // The last axis is contiguous: tract's own loop is fine there.
    if fact.datum_type != f32::datum_type()
        || node.inputs.len() != 1
        || !(2..=SHORT_AXIS).contains(&len)
        || axis + 1 == fact.rank()
    {
        return Ok(None);
    }
    let name = &node.name;
    let mut patch = patch_once("split-slow-reduction", name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let slice = |patch: &mut TypedModelPatch, i: usize| {
        patch.wire_node(
            format!("{name}.slice{i}"),
            Slice::new(axis, i, i + 1),
            &[input],
        )
    };
    let mut wire = slice(&mut patch, 0)?[0];
    for i in 1..len {
        let next = slice(&mut patch, i)?[0];
        wire = patch.wire_node(format!("{name}.max{i}"), max(), &[wire, next])?[0];
    }
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Replaces a float sum or mean over a run of axes behind unit axes only (`1×A×B×C`
/// reduced over `A, B`) by the same reduction with the unit axes taken out, so that the
/// reduced axes lead: tract sums leading axes as a column sum of contiguous rows, and
/// the others through a strided generic loop. Both add the rows in order from zero, so
/// the bits are the same. Measured on the int8 model's RCA channel pool (1×7×320×7 over
/// the middle two axes, where its channel MLP wants the channels last): 0.25 ms against
/// 0.004 ms for the same pool over trailing axes in the float model.
pub fn leading_axis_sum(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(reduce) = node.op_as::<Reduce>() else {
        return Ok(None);
    };
    let fact = model.outlet_fact(node.inputs[0])?;
    let axes = &reduce.axes;
    let Some(&first) = axes.first() else {
        return Ok(None);
    };
    let unit = |a: usize| fact.shape[a].to_usize().is_ok_and(|d| d == 1);
    if !matches!(reduce.reducer, Reducer::Sum | Reducer::Mean)
        || fact.datum_type != f32::datum_type()
        || node.inputs.len() != 1
        || first == 0
        || !(0..first).all(unit)
        || axes.iter().enumerate().any(|(i, &a)| a != first + i)
    {
        return Ok(None);
    }
    // tract 0.23.10 sums the leading rows in blocks of `32768 / inner` rows, then adds the
    // blocks' sums: one block is the generic loop's order. Over the last axes (`inner` 1)
    // that loop sums each contiguous run another way.
    let dims: Option<Vec<usize>> = fact.shape.iter().map(|d| d.to_usize().ok()).collect();
    let Some(dims) = dims else {
        return Ok(None);
    };
    let last = first + axes.len();
    let (rows, inner) = (
        dims[first..last].iter().product::<usize>(),
        dims[last..].iter().product::<usize>(),
    );
    if inner <= 1 || rows > 32768 / inner {
        return Ok(None);
    }
    let name = &node.name;
    let mut patch = patch_once("leading-axis-sum", name);
    let mut wire = patch.tap_model(model, node.inputs[0])?;
    for i in 0..first {
        wire = patch.wire_node(format!("{name}.drop_unit{i}"), AxisOp::Rm(0), &[wire])?[0];
    }
    let leading = Reduce::new(axes.iter().map(|a| a - first).collect(), reduce.reducer);
    wire = patch.wire_node(format!("{name}.leading"), leading, &[wire])?[0];
    for i in 0..first {
        wire = patch.wire_node(format!("{name}.unit{i}"), AxisOp::Add(0), &[wire])?[0];
    }
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Whether `model` holds quantized convolutions or matmuls (an int8 model), tract's or
/// already ours.
fn is_quantized(model: &TypedModel) -> bool {
    model.nodes.iter().any(|n| {
        n.op_as::<Conv>().is_some_and(|c| c.q_params.is_some())
            || n.op_as::<EinSum>().is_some_and(|e| e.q_params.is_some())
            || n.op_is::<NativePointwiseI8>()
    })
}

/// Replaces a float depthwise convolution (any stride, no dilation, constant weights and
/// bias, `NCHW` or `NHWC`) by [`NativeDepthwise`], in the layout it has.
pub fn native_depthwise(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    Ok(native_depthwise_with(model, node, true, &TractScales::default())?.map(|(patch, _)| patch))
}

/// [`native_depthwise`], plane by plane where `planar` and the map suits it; with whether
/// the op runs so. An int8 depthwise conv goes to [`native_int8_depthwise`].
fn native_depthwise_with(
    model: &TypedModel,
    node: &TypedNode,
    planar: bool,
    scales: &TractScales,
) -> TractResult<Option<(TypedModelPatch, bool)>> {
    let Some(conv) = float_depthwise(model, node)? else {
        return native_int8_depthwise(model, node, planar, scales);
    };
    let c = conv.input_channels();
    let Some(shape) = conv_shape(model, node, conv)? else {
        return Ok(None);
    };
    let (Some(geometry), true) = (
        shape.depthwise_geometry(c),
        shape.bias.len() == c || shape.bias.len() == 1,
    ) else {
        return Ok(None);
    };
    let ConvShape {
        batched,
        channels_last,
        weights: kernel,
        bias,
        ..
    } = shape;
    let (kh, kw) = (geometry.kh, geometry.kw);
    let kernel = kernel.try_as_plain_ram()?.as_slice::<f32>()?;
    let weights = match conv.kernel_fmt {
        // [kh, kw, 1, C]: tap-major already.
        KernelFormat::HWIO => kernel.to_vec(),
        // [C, 1, kh, kw] and [C, kh, kw, 1]: channel-major.
        KernelFormat::OIHW | KernelFormat::OHWI => {
            let taps = kh * kw;
            (0..taps * c)
                .map(|i| kernel[(i % c) * taps + i / c])
                .collect()
        }
    };
    let bias = bias.try_as_plain_ram()?.as_slice::<f32>()?;
    let bias = if bias.len() == c {
        bias.to_vec()
    } else {
        vec![bias[0]; c]
    };
    let op = NativeDepthwise::new(geometry, channels_last, weights, bias)?;
    let op = if batched { op } else { op.unbatched() };
    let op = if planar { op } else { op.channel_last_only() };
    // In an int8 model these convs are float islands between requantizations: fused
    // multiply-adds flipped enough int8 steps there to cost the EfficientNet-Lite0 int8
    // model 1.17 points of R@1 on the 600-query sim split, so there the kernel rounds as
    // tract does, and the descriptors are tract's.
    let mut op = if is_quantized(model) {
        op.unfused()
    } else {
        op
    };
    // The int8 ends, `i8 → dequantize → clip →` this conv `→ clip → quantize → i8`, or
    // the float clip behind it.
    let (mut first, mut last) = (node.inputs[0], OutletId::new(node.id, 0));
    if let Some((input, end)) = int8_input(model, node)? {
        op = op.with_input_i8(end);
        first = input;
    } else if let Some((input, (lo, hi))) = float_clip_before(model, node)? {
        op = op.with_input_clip(Clip { lo, hi });
        first = input;
    }
    if let Some((output, end)) = int8_output(model, node)? {
        op = op.with_output_i8(end);
        last = output;
    } else if let Some((output, (lo, hi))) = float_clip(model, node)? {
        op = op.with_output_clip(Clip { lo, hi });
        last = OutletId::new(output.id, 0);
    }
    let (input_fact, output_fact) = (model.outlet_fact(first)?, model.outlet_fact(last)?);
    match op.output_facts(&[input_fact]) {
        Ok(facts)
            if facts[0].datum_type == output_fact.datum_type
                && facts[0].shape == output_fact.shape => {}
        _ => return Ok(None),
    }
    let planes = op.planar();
    let mut patch = patch_once("native-depthwise", &node.name);
    let input = patch.tap_model(model, first)?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    patch.shunt_outside(model, last, wire)?;
    Ok(Some((patch, planes)))
}

/// An int8 depthwise conv (ONNX `QLinearConv` with one filter per channel: i8 map and
/// weights, i32 bias, constant zero points and scales, per-channel combined scales in
/// tract's own plan, [`TractScales`]) on [`NativeDepthwise`]: the float kernel's sums of
/// `(x − x0) · (w − w0)` are exact integers ([`requantize::exact_sums`]), requantized as
/// tract does ([`Requantize`]), so the output is tract's, bit for bit. Plane by plane
/// where `planar` and the map suits it.
fn native_int8_depthwise(
    model: &TypedModel,
    node: &TypedNode,
    planar: bool,
    scales: &TractScales,
) -> TractResult<Option<(TypedModelPatch, bool)>> {
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    let c = conv.input_channels();
    if conv.q_params != Some(i8::datum_type())
        || !(conv.group > 1 && conv.group == c && conv.output_channels() == c)
    {
        return Ok(None);
    }
    let (Some(shape), Some(q)) = (
        conv_shape(model, node, conv)?,
        QuantInputs::of(model, node, c, scales)?,
    ) else {
        return Ok(None);
    };
    let y = model.outlet_fact(OutletId::new(node.id, 0))?;
    let Some(geometry) = shape.depthwise_geometry(c) else {
        return Ok(None);
    };
    if y.datum_type != i8::datum_type() {
        return Ok(None);
    }
    let channels_last = shape.channels_last;
    let kernel = shape.weights.cast_to::<i32>()?;
    let kernel = kernel.try_as_plain_ram()?;
    let kernel = kernel.as_slice::<i32>()?;
    let taps = geometry.kh * geometry.kw;
    // Tap-major, less the weights' zero point: `[kh·kw, C]`.
    let tap_major: Vec<i32> = match conv.kernel_fmt {
        KernelFormat::HWIO => (0..taps * c).map(|i| kernel[i] - q.w0(i % c)).collect(),
        KernelFormat::OIHW | KernelFormat::OHWI => (0..taps * c)
            .map(|i| kernel[(i % c) * taps + i / c] - q.w0(i % c))
            .collect(),
    };
    let widest = tap_major
        .iter()
        .map(|w| w.unsigned_abs())
        .max()
        .unwrap_or(0);
    if !requantize::exact_sums(taps, widest) {
        return Ok(None);
    }
    let x0 = q.x0;
    let Some(end) = Requantize::new(q.bias, q.scale, q.y0) else {
        return Ok(None);
    };
    let weights = tap_major.iter().map(|&w| w as f32).collect();
    let op = NativeDepthwise::new(geometry, channels_last, weights, vec![0.0; c])?
        .with_input_i8(Int8Input {
            scale: 1.0,
            zero_point: x0,
            lo: f32::NEG_INFINITY,
            hi: f32::INFINITY,
        })
        .with_requantize(end);
    // Its integer kernel where the CPU has it and it pays (channel-first maps, strides 1
    // and 2, rows of at least `int8::MIN_ROW` outputs).
    let op = match int8::Int8Kernel::new(geometry, &tap_major, x0) {
        Some(kernel) if int8::accelerated() && !channels_last && int8::suits(&geometry) => {
            op.with_int8_kernel(kernel)
        }
        _ => op,
    };
    let op = if shape.batched { op } else { op.unbatched() };
    let op = if planar { op } else { op.channel_last_only() };
    let planes = op.planar() && !op.runs_int8_kernel();
    match op.output_facts(&[model.outlet_fact(node.inputs[0])?]) {
        Ok(facts) if facts[0].datum_type == y.datum_type && facts[0].shape == y.shape => {}
        _ => return Ok(None),
    }
    let mut patch = patch_once("native-depthwise", &node.name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some((patch, planes)))
}

/// What the native conv rules read off a float 2-D conv node: its layout, the input map's
/// size, the kernel, strides and zero padding, and its constant f32 weights and bias.
struct ConvShape {
    batched: bool,
    channels_last: bool,
    /// Input channels, as the map has them.
    c: usize,
    h: usize,
    w: usize,
    kernel: (usize, usize),
    strides: (usize, usize),
    /// `((top, bottom), (left, right))`.
    pads: ((usize, usize), (usize, usize)),
    weights: Arc<Tensor>,
    bias: Arc<Tensor>,
}

impl ConvShape {
    /// The [`Geometry`] of a depthwise conv over `c` channels, when the map and the
    /// weights have them.
    fn depthwise_geometry(&self, c: usize) -> Option<Geometry> {
        let (kh, kw) = self.kernel;
        if self.c != c || self.weights.len() != c * kh * kw {
            return None;
        }
        Geometry::strided(
            c,
            self.h,
            self.w,
            self.kernel,
            self.pads.0,
            self.pads.1,
            self.strides,
        )
    }
}

/// `node`'s [`ConvShape`], or `None` for a conv the native ops do not take (dilated, not
/// 2-D, a symbolic or mis-ranked input, non-constant or non-f32 weights or bias). A
/// quantized conv (i8 map, i8 weights, i32 bias and six constant quantization inputs) has
/// its integer weights and bias here; the caller reads the rest.
fn conv_shape(model: &TypedModel, node: &TypedNode, conv: &Conv) -> TractResult<Option<ConvShape>> {
    let spec = &conv.pool_spec;
    let fact = model.outlet_fact(node.inputs[0])?;
    let (channels_last, batched) = match spec.data_format {
        DataFormat::NCHW => (false, true),
        DataFormat::NHWC => (true, true),
        DataFormat::CHW => (false, false),
        DataFormat::HWC => (true, false),
    };
    let ones = |v: &Option<TVec<usize>>| !v.as_ref().is_some_and(|v| v.iter().any(|&d| d != 1));
    let (inputs, map, weight_dt, bias_dt) = match conv.q_params {
        None => (3, f32::datum_type(), f32::datum_type(), f32::datum_type()),
        Some(_) => (9, i8::datum_type(), i8::datum_type(), i32::datum_type()),
    };
    if node.inputs.len() != inputs
        || fact.datum_type != map
        || fact.rank() != 3 + batched as usize
        || spec.kernel_shape.len() != 2
        || !ones(&spec.dilations)
    {
        return Ok(None);
    }
    let strides = match spec.strides.as_deref() {
        None => (1, 1),
        Some(&[sy, sx]) => (sy, sx),
        Some(_) => return Ok(None),
    };
    let dims: Vec<Option<usize>> = fact.shape.iter().map(|d| d.to_usize().ok()).collect();
    let (h, w, c) = match (channels_last, &dims[batched as usize..]) {
        (false, &[Some(c), Some(h), Some(w)]) | (true, &[Some(h), Some(w), Some(c)]) => (h, w, c),
        _ => return Ok(None),
    };
    let konst = |i: usize| model.outlet_fact(node.inputs[i]).map(|f| f.konst.clone());
    let (Some(weights), Some(bias)) = (konst(1)?, konst(2)?) else {
        return Ok(None);
    };
    if weights.datum_type() != weight_dt || bias.datum_type() != bias_dt {
        return Ok(None);
    }
    let kernel = (spec.kernel_shape[0], spec.kernel_shape[1]);
    let p = spec.padding.compute(
        &[h, w],
        &[kernel.0, kernel.1],
        &[1, 1],
        &[strides.0, strides.1],
    );
    Ok(Some(ConvShape {
        batched,
        channels_last,
        c,
        h,
        w,
        kernel,
        strides,
        pads: (
            (p[0].pad_before, p[0].pad_after),
            (p[1].pad_before, p[1].pad_after),
        ),
        weights,
        bias,
    }))
}

/// The rule of the module docs: a float, ungrouped, undilated 2-D conv over at most
/// [`direct::kernel::MAX_INPUT_CHANNELS`] channel-first channels with constant weights
/// and bias (and output rows of at least one kernel block), with the clip behind folded
/// in, on [`NativeDirectConv`]. Only where the CPU has a vector build (whose fused
/// multiply-adds are tract's matmul's).
pub fn native_direct_conv(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    if !direct::kernel::accelerated()
        || conv.group != 1
        || conv.q_params.is_some()
        || node.inputs.len() != 3
    {
        return Ok(None);
    }
    let Some(ConvShape {
        batched,
        channels_last: false,
        c: c_in,
        h,
        w,
        kernel: (kh, kw),
        strides,
        pads,
        weights: kernel,
        bias,
    }) = conv_shape(model, node, conv)?
    else {
        return Ok(None);
    };
    let c_out = conv.output_channels();
    if c_in != conv.input_channels()
        || kernel.len() != c_out * c_in * kh * kw
        || !(bias.len() == c_out || bias.len() == 1)
    {
        return Ok(None);
    }
    let Some(geometry) =
        direct::Geometry::new((c_in, c_out), (h, w), (kh, kw), pads.0, pads.1, strides)
    else {
        return Ok(None);
    };
    // The weights as `c_out × c_in × kh × kw`.
    let kernel = kernel.try_as_plain_ram()?;
    let kernel = kernel.as_slice::<f32>()?;
    let at = |o: usize, i: usize, y: usize, x: usize| match conv.kernel_fmt {
        KernelFormat::OIHW => ((o * c_in + i) * kh + y) * kw + x,
        KernelFormat::OHWI => ((o * kh + y) * kw + x) * c_in + i,
        KernelFormat::HWIO => ((y * kw + x) * c_in + i) * c_out + o,
    };
    let mut weights = Vec::with_capacity(kernel.len());
    for o in 0..c_out {
        for i in 0..c_in {
            for y in 0..kh {
                for x in 0..kw {
                    weights.push(kernel[at(o, i, y, x)]);
                }
            }
        }
    }
    let bias = bias.try_as_plain_ram()?;
    let bias = bias.as_slice::<f32>()?;
    let bias = if bias.len() == c_out {
        bias.to_vec()
    } else {
        vec![bias[0]; c_out]
    };
    let (clip, last) = match float_clip(model, node)? {
        Some((min, (lo, hi))) => (Some(Clip { lo, hi }), OutletId::new(min.id, 0)),
        None => (None, OutletId::new(node.id, 0)),
    };
    let conv = DirectConv::new(geometry, &weights, bias, clip).map_err(|e| format_err!("{e:?}"))?;
    let op = NativeDirectConv { conv, batched };
    match op.output_facts(&[model.outlet_fact(node.inputs[0])?]) {
        Ok(facts)
            if facts[0].datum_type == model.outlet_fact(last)?.datum_type
                && facts[0].shape == model.outlet_fact(last)?.shape => {}
        _ => return Ok(None),
    }
    let mut patch = patch_once("native-direct-conv", &node.name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    patch.shunt_outside(model, last, wire)?;
    Ok(Some(patch))
}

/// The node fed by `node`'s only output, when that output feeds nothing else (and is not
/// a model output).
fn only_successor<'a>(model: &'a TypedModel, node: &TypedNode) -> Option<&'a TypedNode> {
    let [succ] = node.outputs.first()?.successors.as_slice() else {
        return None;
    };
    (!model
        .output_outlets()
        .ok()?
        .contains(&OutletId::new(node.id, 0)))
    .then(|| model.node(succ.node))
}

/// The bound of a float `Max` (`min == false`) or `Min` node whose second operand is a
/// one-element constant, and the node's other input.
fn clip_bound(
    model: &TypedModel,
    node: &TypedNode,
    min: bool,
) -> TractResult<Option<(OutletId, f32)>> {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    use tract_onnx::tract_core::ops::math::{Max, Min};
    let Some(op) = node.op_as::<TypedBinOp>() else {
        return Ok(None);
    };
    let kind = if min {
        op.0.is::<Min>()
    } else {
        op.0.is::<Max>()
    };
    if !kind || node.inputs.len() != 2 {
        return Ok(None);
    }
    let (x, k) = (
        model.outlet_fact(node.inputs[0])?,
        model.outlet_fact(node.inputs[1])?,
    );
    let Some(k) = &k.konst else {
        return Ok(None);
    };
    if x.datum_type != f32::datum_type()
        || k.datum_type() != f32::datum_type()
        || x.konst.is_some()
        || k.len() != 1
        || k.rank() > x.rank()
    {
        return Ok(None);
    }
    let v = k.try_as_plain_ram()?;
    Ok(Some((node.inputs[0], v.as_slice::<f32>()?[0])))
}

/// `dequantize → Max → Min` in front of the depthwise conv `node`, each feeding only the
/// next: the i8 outlet they start from and the end to fuse.
fn int8_input(model: &TypedModel, node: &TypedNode) -> TractResult<Option<(OutletId, Int8Input)>> {
    use tract_onnx::tract_core::ops::quant::DequantizeLinearF32;
    let single = |n: &TypedNode| only_successor(model, n).is_some();
    let Some((into_max, (lo, hi))) = float_clip_before(model, node)? else {
        return Ok(None);
    };
    let dq = model.node(into_max.node);
    let Some(d) = dq.op_as::<DequantizeLinearF32>() else {
        return Ok(None);
    };
    let source = model.outlet_fact(dq.inputs[0])?;
    if !single(dq) || source.datum_type != i8::datum_type() {
        return Ok(None);
    }
    let end = Int8Input {
        scale: d.scale,
        zero_point: d.zero_point,
        lo,
        hi,
    };
    Ok(Some((dq.inputs[0], end)))
}

/// `Max → Min` in front of `node` (its first input), each feeding only the next: what the
/// `Max` reads and the bounds (lo, hi).
fn float_clip_before(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<(OutletId, (f32, f32))>> {
    let single = |n: &TypedNode| only_successor(model, n).is_some();
    let min = model.node(node.inputs[0].node);
    let Some((into_min, hi)) = clip_bound(model, min, true)? else {
        return Ok(None);
    };
    let max = model.node(into_min.node);
    let Some((into_max, lo)) = clip_bound(model, max, false)? else {
        return Ok(None);
    };
    if !(single(min) && single(max)) {
        return Ok(None);
    }
    Ok(Some((into_max, (lo, hi))))
}

/// `Max → Min` behind `node`, the `Max` fed only by `node` and the `Min` only by the
/// `Max`: the `Min` node and the bounds (lo, hi).
fn float_clip<'a>(
    model: &'a TypedModel,
    node: &TypedNode,
) -> TractResult<Option<(&'a TypedNode, (f32, f32))>> {
    let Some(max) = only_successor(model, node) else {
        return Ok(None);
    };
    let Some((_, lo)) = clip_bound(model, max, false)?.filter(|(x, _)| x.node == node.id) else {
        return Ok(None);
    };
    let Some(min) = only_successor(model, max) else {
        return Ok(None);
    };
    let Some((_, hi)) = clip_bound(model, min, true)?.filter(|(x, _)| x.node == max.id) else {
        return Ok(None);
    };
    Ok(Some((min, (lo, hi))))
}

/// `Max → Min → quantize` behind the depthwise conv `node`, each fed only by the one
/// before: the i8 outlet they end at and the end to fuse.
fn int8_output(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<(OutletId, Int8Output)>> {
    let Some((min, (lo, hi))) = float_clip(model, node)? else {
        return Ok(None);
    };
    let Some(q) = only_successor(model, min) else {
        return Ok(None);
    };
    let Some(quantize) = q
        .op_as::<ElementWiseOp>()
        .filter(|op| op.1.is_none())
        .and_then(|op| op.0.downcast_ref::<QuantizeLinearI8>())
    else {
        return Ok(None);
    };
    let out = OutletId::new(q.id, 0);
    if model.outlet_fact(out)?.datum_type != i8::datum_type() {
        return Ok(None);
    }
    let end = Int8Output {
        lo,
        hi,
        scale: quantize.scale,
        zero_point: quantize.zero_point,
    };
    Ok(Some((out, end)))
}

/// Replaces a quantized einsum that is a 1×1 convolution of an i8 map (tract's lowering of
/// ONNX `QLinearConv`: activation, `[O, I]` kernel, bias, then the six zero points and
/// scales, all constant) by [`NativePointwiseI8`], when the CPU has its AVX2 kernel.
///
/// The requantization scales are those of tract's own plan for the same graph
/// ([`TractScales`]): tract folds `x_scale · w_scale / y_scale` either as written or, when
/// its declutter gets to the division first, as a product with the reciprocal, and the
/// two differ in the last bit for some channels, enough to flip the odd int8 step.
///
/// Only per-channel combined scales: for a uniform one tract requantizes with a
/// fixed-point multiplier (`QScale`) instead of the `f32` multiply the op reproduces, so
/// those einsums stay tract's.
pub fn native_pointwise(
    model: &TypedModel,
    node: &TypedNode,
    scales: &TractScales,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(op) = node.op_as::<EinSum>() else {
        return Ok(None);
    };
    if !pointwise::kernel::accelerated()
        || op.q_params.is_none()
        || node.inputs.len() != 9
        || op.axes.output_count() != 1
    {
        return Ok(None);
    }
    let x = model.outlet_fact(node.inputs[0])?;
    let y = model.outlet_fact(OutletId::new(node.id, 0))?;
    // Plain i8 in and out: a quantized output type would carry parameters of its own.
    if x.datum_type != i8::datum_type()
        || y.datum_type != i8::datum_type()
        || x.is_exotic()
        || op.axes.rank(InOut::In(0)) != x.rank()
        || op.axes.rank(InOut::In(1)) != 2
    {
        return Ok(None);
    }
    let Some(layout) = pointwise_layout(op, x, y) else {
        return Ok(None);
    };
    let Some(conv) = pointwise_conv(model, node, &layout, scales)? else {
        return Ok(None);
    };
    let op = NativePointwiseI8 {
        axis: layout.axis,
        conv: Arc::new(conv),
    };
    let mut patch = patch_once("native-pointwise", &node.name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    let wire = layout.wire_unit_axes(&mut patch, &node.name, wire)?;
    let fact = patch.outlet_fact(wire)?;
    if fact.datum_type != y.datum_type || fact.shape != y.shape {
        return Ok(None);
    }
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Fewest pixels per image for [`native_pointwise_f32`]: below, the einsum is a vector
/// product (the heads' `Gemm`s, the RCA's pooled maps), which tract runs without packing.
const MIN_POINTWISE_PIXELS: usize = 16;

/// A float `EinSum` that is a 1×1 convolution of one map by a constant kernel, with the
/// `Add` of a per-channel constant after it and a `Max` → `Min` clamp after that where
/// each feeds only the next: one [`NativePointwiseF32`] (same sums, same order, so the
/// same bits as tract's fused matmul).
pub fn native_pointwise_f32(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(op) = node.op_as::<EinSum>() else {
        return Ok(None);
    };
    if !pointwise::kernel_f32::accelerated()
        || op.q_params.is_some()
        || node.inputs.len() != 2
        || op.axes.output_count() != 1
    {
        return Ok(None);
    }
    let x = model.outlet_fact(node.inputs[0])?;
    let w = model.outlet_fact(node.inputs[1])?;
    let y = model.outlet_fact(OutletId::new(node.id, 0))?;
    let f32_dt = f32::datum_type();
    if [x.datum_type, w.datum_type, y.datum_type] != [f32_dt; 3]
        || x.is_exotic()
        || x.konst.is_some()
        || op.axes.rank(InOut::In(0)) != x.rank()
        || op.axes.rank(InOut::In(1)) != 2
    {
        return Ok(None);
    }
    let Some(kernel) = &w.konst else {
        return Ok(None);
    };
    let Some(layout) = pointwise_layout(op, x, y) else {
        return Ok(None);
    };
    let (k, m) = (layout.k, layout.m);
    let pixels = x
        .shape
        .iter()
        .skip(layout.axis + 1)
        .product::<TDim>()
        .to_usize();
    if !matches!(pixels, Ok(p) if p >= MIN_POINTWISE_PIXELS) || kernel.len() != m * k {
        return Ok(None);
    }
    let kernel = kernel.try_as_plain_ram()?;
    let kernel = kernel.as_slice::<f32>()?;
    let weights: Vec<f32> = (0..m)
        .flat_map(|o| {
            (0..k).map(move |i| match layout.m_in_kernel {
                0 => kernel[o * k + i],
                _ => kernel[i * m + o],
            })
        })
        .collect();
    let m_out = layout.m_out;
    let (mut last, mut bias, mut clamp) = (node, None, (None, None));
    if let Some(add) = only_successor(model, last) {
        if let Some(b) = channel_constant(model, add, OutletId::new(last.id, 0), m_out, m)? {
            bias = Some(b);
            last = add;
        }
    }
    if let Some(max) = only_successor(model, last) {
        if let Some((input, lo)) = clip_bound(model, max, false)? {
            if input == OutletId::new(last.id, 0) {
                clamp.0 = Some(lo);
                last = max;
                if let Some(min) = only_successor(model, last) {
                    if let Some((input, hi)) = clip_bound(model, min, true)? {
                        if input == OutletId::new(last.id, 0) {
                            clamp.1 = Some(hi);
                            last = min;
                        }
                    }
                }
            }
        }
    }
    let Ok(conv) = PointwiseF32::new(m, k, weights, bias, clamp) else {
        return Ok(None);
    };
    let op = NativePointwiseF32 {
        axis: layout.axis,
        conv: Arc::new(conv),
    };
    let mut patch = patch_once("native-pointwise-f32", &node.name);
    let input = patch.tap_model(model, node.inputs[0])?;
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    let wire = layout.wire_unit_axes(&mut patch, &node.name, wire)?;
    let want = model.outlet_fact(OutletId::new(last.id, 0))?;
    let fact = patch.outlet_fact(wire)?;
    if fact.datum_type != want.datum_type || fact.shape != want.shape {
        return Ok(None);
    }
    patch.shunt_outside(model, OutletId::new(last.id, 0), wire)?;
    Ok(Some(patch))
}

/// The `m` values of a float `Add` node's constant operand when `from` is its other
/// operand and the constant varies along output axis `axis` only (a bias).
fn channel_constant(
    model: &TypedModel,
    node: &TypedNode,
    from: OutletId,
    axis: usize,
    m: usize,
) -> TractResult<Option<Vec<f32>>> {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    use tract_onnx::tract_core::ops::math::Add;
    let Some(op) = node.op_as::<TypedBinOp>() else {
        return Ok(None);
    };
    if !op.0.is::<Add>() || node.inputs.len() != 2 {
        return Ok(None);
    }
    let other = match (node.inputs[0] == from, node.inputs[1] == from) {
        (true, false) => node.inputs[1],
        (false, true) => node.inputs[0],
        _ => return Ok(None),
    };
    let (x, c) = (model.outlet_fact(from)?, model.outlet_fact(other)?);
    let Some(c) = &c.konst else {
        return Ok(None);
    };
    let out = model.outlet_fact(OutletId::new(node.id, 0))?;
    if c.datum_type() != f32::datum_type()
        || c.rank() > x.rank()
        || c.len() != m
        || out.shape != x.shape
    {
        return Ok(None);
    }
    // Right-aligned broadcast: the constant's axis `j` is output axis `j + skip`.
    let skip = x.rank() - c.rank();
    let along = c
        .shape()
        .iter()
        .enumerate()
        .all(|(j, &d)| if j + skip == axis { d == m } else { d == 1 });
    if !along && m != 1 {
        return Ok(None);
    }
    let v = c.try_as_plain_ram()?;
    Ok(Some(v.as_slice::<f32>()?.to_vec()))
}

/// Where a quantized einsum's axes sit, when it is a 1×1 convolution of one map.
struct PointwiseLayout {
    /// The channel axis of the map (and of the output, less the added unit axes).
    axis: usize,
    /// Output positions of unit axes the map does not have, in order.
    added: Vec<usize>,
    /// Map positions of unit axes the output does not have (tract drops a unit batch
    /// axis), in order.
    dropped: Vec<usize>,
    /// Input channels.
    k: usize,
    /// Output channels.
    m: usize,
    /// The output's channel axis.
    m_out: usize,
    /// The kernel's output-channel axis (0: `[O, I]`, 1: `[I, O]`).
    m_in_kernel: usize,
}

impl PointwiseLayout {
    /// From the op's output (the map's axes, channels replaced) to the einsum's: the
    /// dropped unit axes removed, then the added ones inserted.
    fn wire_unit_axes(
        &self,
        patch: &mut TypedModelPatch,
        name: &str,
        mut wire: OutletId,
    ) -> TractResult<OutletId> {
        for (i, &at) in self.dropped.iter().enumerate().rev() {
            wire = patch.wire_node(format!("{name}.drop_axis{i}"), AxisOp::Rm(at), &[wire])?[0];
        }
        for (i, &at) in self.added.iter().enumerate() {
            wire = patch.wire_node(format!("{name}.unit_axis{i}"), AxisOp::Add(at), &[wire])?[0];
        }
        Ok(wire)
    }
}

/// The [`PointwiseLayout`] of `op` (map fact `x`, output fact `y`), or `None`.
fn pointwise_layout(op: &EinSum, x: &TypedFact, y: &TypedFact) -> Option<PointwiseLayout> {
    // The input-channel axis (in the map and the kernel, not the output), the
    // output-channel axis (in the kernel and the output), the map's other axes in the
    // output in their order, and unit axes of the output only (tract adds the batch axis
    // back after a batch-less map).
    let (mut k_axis, mut m_axis) = (None, None);
    let (mut kept, mut added, mut dropped) = (Vec::new(), Vec::new(), Vec::new());
    for axis in op.axes.iter_all_axes() {
        let (a, b, c) = (&axis.inputs[0], &axis.inputs[1], &axis.outputs[0]);
        match (a.as_slice(), b.as_slice(), c.as_slice()) {
            (&[i], &[j], &[]) if k_axis.is_none() => k_axis = Some((i, j)),
            (&[], &[j], &[o]) if m_axis.is_none() => m_axis = Some((j, o)),
            (&[i], &[], &[o]) => kept.push((i, o)),
            (&[], &[], &[o]) if y.shape[o].is_one() => added.push(o),
            (&[i], &[], &[]) if x.shape[i].is_one() => dropped.push(i),
            (&[], &[], &[]) => {}
            _ => return None,
        }
    }
    let (Some((axis, k_in_kernel)), Some((m_in_kernel, m_out))) = (k_axis, m_axis) else {
        return None;
    };
    kept.push((axis, m_out));
    added.sort_unstable();
    dropped.sort_unstable();
    // Without the dropped and the added unit axes, every axis of the map keeps its place.
    let in_place = kept.iter().all(|&(i, o)| {
        let gone = dropped.iter().filter(|&&d| d < i).count();
        let new = added.iter().filter(|&&a| a < o).count();
        i - gone == o - new
    });
    if !in_place
        || kept.len() + dropped.len() != x.rank()
        || dropped.contains(&axis)
        || k_in_kernel == m_in_kernel
    {
        return None;
    }
    let (Ok(k), Ok(m)) = (x.shape[axis].to_usize(), y.shape[m_out].to_usize()) else {
        return None;
    };
    Some(PointwiseLayout {
        axis,
        added,
        dropped,
        k,
        m,
        m_out,
        m_in_kernel,
    })
}

/// The [`Pointwise`] of a quantized einsum laid out as `layout`: its eight constant
/// inputs (kernel, bias, zero points and scales) read and folded, the scales taken from
/// tract's plan; `None` when an input is not constant or not of the expected form.
fn pointwise_conv(
    model: &TypedModel,
    node: &TypedNode,
    layout: &PointwiseLayout,
    scales: &TractScales,
) -> TractResult<Option<Pointwise>> {
    let (k, m, m_in_kernel) = (layout.k, layout.m, layout.m_in_kernel);
    let (Some(q), Some(kernel)) = (
        QuantInputs::of(model, node, m, scales)?,
        plain_ints(model.outlet_fact(node.inputs[1])?.konst.clone())?.filter(|v| v.len() == m * k),
    ) else {
        return Ok(None);
    };
    let mut weights = Vec::with_capacity(m * k);
    for o in 0..m {
        for i in 0..k {
            let raw = if m_in_kernel == 0 {
                kernel[o * k + i]
            } else {
                kernel[i * m + o]
            };
            let Ok(w) = i16::try_from(raw - q.w0(o)) else {
                return Ok(None);
            };
            weights.push(w);
        }
    }
    Ok(Pointwise::new(m, k, weights, &q.bias, q.x0, q.scale, q.y0))
}

/// The values of a constant of plain integers (not a quantized type) as i32.
fn plain_ints(t: Option<Arc<Tensor>>) -> TractResult<Option<Vec<i32>>> {
    let Some(t) = t.filter(|t| !t.datum_type().is_quantized() && t.datum_type().is_integer())
    else {
        return Ok(None);
    };
    let v = t.cast_to::<i32>()?;
    Ok(Some(v.try_as_plain_ram()?.as_slice::<i32>()?.to_vec()))
}

/// The values of a constant of f32.
fn plain_floats(t: Option<Arc<Tensor>>) -> TractResult<Option<Vec<f32>>> {
    let Some(t) = t.filter(|t| t.datum_type() == f32::datum_type()) else {
        return Ok(None);
    };
    Ok(Some(t.try_as_plain_ram()?.as_slice::<f32>()?.to_vec()))
}

/// The constant inputs 2 to 8 of a quantized conv or einsum with `m` output channels (ONNX
/// `QLinearConv`'s after the activation and kernel: bias, then the zero point and scale of
/// the activation, the weights and the output), with tract's own combined scales.
///
/// Those scales are the very floats of tract's plan ([`TractScales`]): tract folds
/// `x_scale · w_scale / y_scale` either as written or, when its declutter gets to the
/// division first, as a product with the reciprocal, and the two differ in the last bit
/// for some channels, enough to flip the odd int8 step. Only per-channel ones: for a
/// uniform scale tract requantizes with a fixed-point multiplier (`QScale`) instead of the
/// `f32` multiply our ops reproduce.
struct QuantInputs {
    /// The bias, per output channel.
    bias: Vec<i32>,
    /// The activation's zero point.
    x0: i32,
    /// The weights' zero point: one, or one per output channel.
    w0: Vec<i32>,
    /// The output's zero point.
    y0: i32,
    /// tract's combined scale, per output channel.
    scale: Vec<f32>,
}

impl QuantInputs {
    fn of(
        model: &TypedModel,
        node: &TypedNode,
        m: usize,
        scales: &TractScales,
    ) -> TractResult<Option<QuantInputs>> {
        if node.inputs.len() != 9 {
            return Ok(None);
        }
        let konst = |i: usize| model.outlet_fact(node.inputs[i]).map(|f| f.konst.clone());
        // One value, or one per output channel.
        let per_channel = |v: Vec<i32>| (v.len() == 1 || v.len() == m).then_some(v);
        let one = |v: &Vec<i32>| v.len() == 1;
        let (Some(bias), Some(x0), Some(w0), Some(y0)) = (
            plain_ints(konst(2)?)?.and_then(per_channel),
            plain_ints(konst(3)?)?.filter(one),
            plain_ints(konst(5)?)?.and_then(per_channel),
            plain_ints(konst(7)?)?.filter(one),
        ) else {
            return Ok(None);
        };
        let (Some(x_scale), Some(w_scale), Some(y_scale)) = (
            plain_floats(konst(4)?)?.filter(|v| v.len() == 1),
            plain_floats(konst(6)?)?.filter(|v| v.len() == m),
            plain_floats(konst(8)?)?.filter(|v| v.len() == 1),
        ) else {
            return Ok(None);
        };
        let Some(scale) = scales.get(&node.name).filter(|s| s.len() == m) else {
            return Ok(None);
        };
        // The plan's scales are the scales of this node (either way of folding them).
        let close = scale.iter().zip(&w_scale).all(|(&s, &w)| {
            let want = x_scale[0] * w / y_scale[0];
            (s - want).abs() <= want.abs() * 1e-6
        });
        if !close || scale.iter().all(|s| s.to_bits() == scale[0].to_bits()) {
            return Ok(None);
        }
        let bias = (0..m)
            .map(|o| if bias.len() == 1 { bias[0] } else { bias[o] })
            .collect();
        Ok(Some(QuantInputs {
            bias,
            x0: x0[0],
            w0,
            y0: y0[0],
            scale: scale.to_vec(),
        }))
    }

    /// The weights' zero point of output channel `o`.
    fn w0(&self, o: usize) -> i32 {
        if self.w0.len() == 1 {
            self.w0[0]
        } else {
            self.w0[o]
        }
    }
}

/// The combined requantization scale of each quantized einsum and conv in tract's own
/// plan, by node name: the constant tract's lowering names `{einsum}.abc_scales`, or for a
/// conv lowered through im2col `{conv}.scale.fix-rank`.
#[derive(Clone, Debug, Default)]
pub struct TractScales(std::collections::HashMap<String, Vec<f32>>);

impl TractScales {
    /// Runs tract's codegen on a copy of the decluttered `model` and collects the scales.
    pub fn of(model: &TypedModel) -> TractResult<TractScales> {
        let mut plan = model.clone();
        plan.optimize_with_session(&mut Optimizer::codegen().session())?;
        let mut scales = std::collections::HashMap::new();
        for node in plan.nodes() {
            // An einsum keeps `.abc_scales`; a conv's, broadcast to the output's rank,
            // is the `Scale` op's `.scale.fix-rank`.
            let (Some(einsum), Some(c)) = (
                node.name
                    .strip_suffix(".abc_scales")
                    .or_else(|| node.name.strip_suffix(".scale.fix-rank")),
                node.op_as::<tract_onnx::tract_core::ops::konst::Const>(),
            ) else {
                continue;
            };
            if let Ok(view) = c.val().try_as_plain_ram() {
                if let Ok(v) = view.as_slice::<f32>() {
                    scales
                        .entry(einsum.to_string())
                        .or_insert_with(|| v.to_vec());
                }
            }
        }
        Ok(TractScales(scales))
    }

    /// The scales of the einsum `name`, if tract's plan has them.
    pub fn get(&self, name: &str) -> Option<&[f32]> {
        self.0.get(name).map(Vec::as_slice)
    }
}

/// Replaces tract's element-wise `QuantizeLinearI8` (f32 in) by [`NativeQuantizeI8`]:
/// the same integers, vectorised.
pub fn native_quantize(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    let Some(q) = node
        .op_as::<ElementWiseOp>()
        .and_then(|op| op.0.downcast_ref::<QuantizeLinearI8>())
    else {
        return Ok(None);
    };
    let fact = model.outlet_fact(node.inputs[0])?;
    if node.inputs.len() != 1 || fact.datum_type != f32::datum_type() || fact.is_exotic() {
        return Ok(None);
    }
    let op = NativeQuantizeI8 {
        scale: q.scale,
        zero_point: q.zero_point,
    };
    // Only where tract's output is a plain i8 too (no attached quantization parameters).
    replace_unary("native-quantize", model, node, op)
}

/// Whether `node` is tract's two-input binary op `name` (`"Sub"`, `"Mul"`, …).
fn is_bin_op(node: &TypedNode, name: &str) -> bool {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    node.inputs.len() == 2
        && node
            .op_as::<TypedBinOp>()
            .is_some_and(|b| b.0.name() == name)
}

/// Drops an integer `x − c · s` where the constant `c` is all zeros and the difference
/// has `x`'s shape: what tract's quantized matmul lowering wires for the weights' zero
/// point (`minus_b0_A`, with `b0_sum_a = b0 · Σ activations`) even when that zero point
/// is 0. Exact: `0 · s` is 0 and `x − 0` is `x` in wrapping integer arithmetic, and the
/// product and the activation sum behind it are no longer computed.
pub fn drop_zero_weight_offsets(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    if !is_bin_op(node, "Sub") {
        return Ok(None);
    }
    let (x, y) = (model.outlet_fact(node.inputs[0])?, &node.outputs[0].fact);
    if !x.datum_type.is_integer() || x.datum_type != y.datum_type || x.shape != y.shape {
        return Ok(None);
    }
    let product = model.node(node.inputs[1].node);
    if !is_bin_op(product, "Mul") {
        return Ok(None);
    }
    let zero = |o: &OutletId| -> TractResult<bool> {
        Ok(match &model.outlet_fact(*o)?.konst {
            Some(k) if k.datum_type().is_integer() => {
                let k = k.cast_to::<i64>()?;
                k.try_as_plain_ram()?
                    .as_slice::<i64>()?
                    .iter()
                    .all(|&v| v == 0)
            }
            _ => false,
        })
    };
    let mut any_zero = false;
    for i in &product.inputs {
        any_zero |= zero(i)?;
    }
    if !any_zero {
        return Ok(None);
    }
    TypedModelPatch::rewire(model, &node.inputs[..1], &[node.id.into()], &|_p, xs| {
        Ok(xs.into())
    })
    .map(Some)
}

/// The single value of an i32 constant of one element on `outlet`, if it is one.
fn i32_scalar(model: &TypedModel, outlet: OutletId) -> TractResult<Option<i32>> {
    let fact = model.outlet_fact(outlet)?;
    Ok(match &fact.konst {
        Some(k) if k.datum_type() == i32::datum_type() && k.len() == 1 => {
            k.try_as_plain_ram()?.as_slice::<i32>()?.first().copied()
        }
        _ => None,
    })
}

/// Replaces an i32 `Max(Min(x, hi), lo)` with constant one-element bounds, the `Min` used
/// by the `Max` alone and both of `x`'s shape, by [`NativeClampI32`]: tract's clamp
/// before each int8 conv's cast, two broadcasting passes, as one.
pub fn native_clamp(model: &TypedModel, node: &TypedNode) -> TractResult<Option<TypedModelPatch>> {
    // The map and the bound of a binary op with one scalar constant input.
    let split = |n: &TypedNode| -> TractResult<Option<(OutletId, i32)>> {
        Ok(
            match (
                i32_scalar(model, n.inputs[0])?,
                i32_scalar(model, n.inputs[1])?,
            ) {
                (None, Some(c)) => Some((n.inputs[0], c)),
                (Some(c), None) => Some((n.inputs[1], c)),
                _ => None,
            },
        )
    };
    if !is_bin_op(node, "Max") {
        return Ok(None);
    }
    let Some((inner, lo)) = split(node)? else {
        return Ok(None);
    };
    let min = model.node(inner.node);
    if !is_bin_op(min, "Min") || model.outlet_successors(inner).len() != 1 {
        return Ok(None);
    }
    let Some((x, hi)) = split(min)? else {
        return Ok(None);
    };
    let (xf, yf) = (model.outlet_fact(x)?, &node.outputs[0].fact);
    if xf.datum_type != i32::datum_type() || yf.datum_type != xf.datum_type || xf.shape != yf.shape
    {
        return Ok(None);
    }
    let mut patch = patch_once("native-clamp", &node.name);
    let input = patch.tap_model(model, x)?;
    let wire = patch.wire_node(&node.name, NativeClampI32 { lo, hi }, &[input])?[0];
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Replaces tract's `Scale` of an i32 map by a constant f32 multiplier that varies along
/// one axis (per-channel requantization; a uniform one tract turns into a fixed-point
/// `QScale` itself), and the `Add` of a one-element i32 constant behind it where the
/// `Scale` feeds only that, by [`NativeScaleI32`]: the same integers in one pass.
pub fn native_scale(model: &TypedModel, node: &TypedNode) -> TractResult<Option<TypedModelPatch>> {
    if !is_bin_op(node, "Scale") {
        return Ok(None);
    }
    let (af, xf) = (
        model.outlet_fact(node.inputs[0])?,
        model.outlet_fact(node.inputs[1])?,
    );
    let (Some(a), Some(shape)) = (&af.konst, xf.shape.as_concrete()) else {
        return Ok(None);
    };
    if a.datum_type() != f32::datum_type()
        || xf.datum_type != i32::datum_type()
        || node.outputs[0].fact.datum_type != i32::datum_type()
        || node.outputs[0].fact.shape != xf.shape
        || a.rank() > shape.len()
    {
        return Ok(None);
    }
    // The multiplier's one non-unit axis, aligned to the map's trailing axes.
    let lead = shape.len() - a.rank();
    let varying: Vec<usize> = (0..a.rank()).filter(|&i| a.shape()[i] != 1).collect();
    let [k] = varying[..] else {
        return Ok(None);
    };
    let axis = lead + k;
    if shape[axis] != a.shape()[k] {
        return Ok(None);
    }
    let scale = a.try_as_plain_ram()?.as_slice::<f32>()?.to_vec();
    let inner = shape[axis + 1..].iter().product::<usize>();
    if inner == 0 {
        return Ok(None);
    }
    // The zero point's `Add`, when the `Scale` feeds it alone.
    let out = OutletId::new(node.id, 0);
    let mut last = out;
    let mut zero_point = 0;
    if let [succ] = model.outlet_successors(out) {
        let add = model.node(succ.node);
        if is_bin_op(add, "Add") && add.outputs[0].fact.datum_type == i32::datum_type() {
            let other = add.inputs[1 - succ.slot];
            if let Some(c) = i32_scalar(model, other)? {
                if add.outputs[0].fact.shape == xf.shape {
                    zero_point = c;
                    last = OutletId::new(add.id, 0);
                }
            }
        }
    }
    let mut patch = patch_once("native-scale", &node.name);
    let input = patch.tap_model(model, node.inputs[1])?;
    let op = NativeScaleI32 {
        scale,
        inner,
        zero_point,
    };
    let wire = patch.wire_node(&node.name, op, &[input])?[0];
    patch.shunt_outside(model, last, wire)?;
    Ok(Some(patch))
}

/// Replaces a float `Mul` of two maps that both broadcast (neither has the output's
/// shape) by [`NativeBroadcastMul`].
pub fn native_broadcast_mul(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<TypedModelPatch>> {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    use tract_onnx::tract_core::ops::math::Mul;
    let Some(op) = node.op_as::<TypedBinOp>() else {
        return Ok(None);
    };
    if !op.0.is::<Mul>() || node.inputs.len() != 2 {
        return Ok(None);
    }
    let (a, b) = (
        model.outlet_fact(node.inputs[0])?,
        model.outlet_fact(node.inputs[1])?,
    );
    let y = model.outlet_fact(OutletId::new(node.id, 0))?;
    let (Some(sa), Some(sb), Some(sy)) = (
        a.shape.as_concrete(),
        b.shape.as_concrete(),
        y.shape.as_concrete(),
    ) else {
        return Ok(None);
    };
    let f32_dt = f32::datum_type();
    if [a.datum_type, b.datum_type, y.datum_type] != [f32_dt; 3]
        || a.konst.is_some()
        || b.konst.is_some()
        || a.is_exotic()
        || b.is_exotic()
        || sa == sy
        || sb == sy
    {
        return Ok(None);
    }
    let op = NativeBroadcastMul { shape: sy.into() };
    if op.output_facts(&[a, b]).is_err() {
        return Ok(None);
    }
    let mut patch = patch_once("native-broadcast-mul", &node.name);
    let inputs = [
        patch.tap_model(model, node.inputs[0])?,
        patch.tap_model(model, node.inputs[1])?,
    ];
    let wire = patch.wire_node(&node.name, op, &inputs)?[0];
    patch.shunt_outside(model, OutletId::new(node.id, 0), wire)?;
    Ok(Some(patch))
}

/// Replaces tract's element-wise `LookupTable` (a 256-byte table over i8 or u8) by
/// [`NativeLut`]: the same bytes, 64 at a time.
pub fn native_lut(model: &TypedModel, node: &TypedNode) -> TractResult<Option<TypedModelPatch>> {
    let Some(lut) = node
        .op_as::<ElementWiseOp>()
        .and_then(|op| op.0.downcast_ref::<LookupTable>())
    else {
        return Ok(None);
    };
    let Ok(table) = <[u8; 256]>::try_from(lut.table.table()) else {
        return Ok(None);
    };
    if node.inputs.len() != 1 || model.outlet_fact(node.inputs[0])?.is_exotic() {
        return Ok(None);
    }
    replace_unary("native-lut", model, node, NativeLut { table })
}

#[cfg(test)]
mod tests;
