//! Each rewrite rule on a tiny hand-built model, against tract's untouched result (as
//! tract's `test-rt/suite-unit` checks its own ops): the model optimized with that rule
//! alone and with none, run on random inputs; and the rule applied by itself to the
//! decluttered model, to show it fired on the node it is meant for. The end-to-end check
//! on the bundled models is `host-tests/tests/pipeline_int8.rs`.

use super::*;
use crate::EncoderError;
use ceusp_edge::Error as _;
use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
use rand_xoshiro::SplitMix64;
use tract_onnx::tract_core::ops::cnn::{PaddingSpec, PoolSpec};
use tract_onnx::tract_core::ops::quant::{lookup_table, quantize_linear_i8};

/// Only the rewrite `set` turns on.
fn only(set: fn(&mut Rewrites)) -> Rewrites {
    let mut r = Rewrites::NONE;
    set(&mut r);
    r
}

/// tract's kernels as the encoder has them: set before tract first picks a kernel (no AMX
/// int8 matmuls, which crash; and `amx_int8_kernels_are_left_out` reads the choice).
fn as_the_encoder() {
    crate::avoid_faulty_kernels();
}

/// `model` optimized with `rewrites`, with what they changed.
fn optimized(model: &TypedModel, rewrites: Rewrites) -> (TypedModel, Applied) {
    as_the_encoder();
    into_optimized(model.clone(), rewrites).unwrap()
}

/// The first output of `model` on `input`.
fn run(model: &TypedModel, input: &Tensor) -> Tensor {
    as_the_encoder();
    let plan = model.clone().into_runnable().unwrap();
    plan.run(tvec!(input.clone().into_tvalue())).unwrap()[0]
        .clone()
        .into_tensor()
}

/// A tensor of `shape` from a seed: `f32` in `[-range, range)`.
fn random(shape: &[usize], seed: u64, range: f32) -> Tensor {
    let mut rng = SplitMix64::seed_from_u64(seed);
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| ((rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * range)
        .collect();
    Tensor::from_shape(shape, &v).unwrap()
}

/// The source fact of a one-input model.
fn input_shape(model: &TypedModel) -> Vec<usize> {
    let fact = model.input_fact(0).unwrap();
    fact.shape.as_concrete().unwrap().to_vec()
}

/// Inputs for `model`: floats in `[-range, range)`, cast to the source's type.
fn inputs(model: &TypedModel, range: f32) -> Vec<Tensor> {
    let dt = model.input_fact(0).unwrap().datum_type;
    (0..8)
        .map(|seed| {
            let t = random(&input_shape(model), seed, range);
            if dt == f32::datum_type() {
                t
            } else {
                t.cast_to_dt(dt).unwrap().into_owned()
            }
        })
        .collect()
}

/// The model with only `rule` on computes what it computes with no rule, to the bit
/// (`tolerance` 0) or within `tolerance` per element, and the rule fired `fired` times.
fn against_stock(
    model: &TypedModel,
    rule: Rewrites,
    count: fn(&Applied) -> usize,
    fired: usize,
    range: f32,
    tolerance: f32,
) -> TypedModel {
    let (stock, none) = optimized(model, Rewrites::NONE);
    assert_eq!(none, Applied::default());
    let (ours, applied) = optimized(model, rule);
    assert_eq!(count(&applied), fired, "{applied:?}");
    for input in inputs(model, range) {
        let (want, got) = (run(&stock, &input), run(&ours, &input));
        assert_eq!(want.datum_type(), got.datum_type());
        assert_eq!(want.shape(), got.shape());
        if tolerance == 0.0 {
            assert_eq!(want, got, "{applied:?}");
        } else {
            let (w, g) = (
                want.to_plain_array_view::<f32>().unwrap(),
                got.to_plain_array_view::<f32>().unwrap(),
            );
            let worst = w
                .iter()
                .zip(g.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= tolerance, "max |Δ| {worst} > {tolerance}");
        }
    }
    ours
}

/// Applies `rule` by itself, once, to the decluttered `model` (where [`into_optimized`]
/// runs it): it must patch `target` (a node of the decluttered model, by operator) and
/// leave the results as they were. Returns the patched model.
fn rule_alone(
    model: &TypedModel,
    rule: &DynRule,
    target: fn(&TypedNode) -> bool,
    range: f32,
    tolerance: f32,
) -> TypedModel {
    as_the_encoder();
    let mut decluttered = model.clone();
    decluttered.declutter().unwrap();
    let node = decluttered
        .nodes()
        .iter()
        .find(|n| target(n))
        .unwrap_or_else(|| panic!("no target node in {decluttered}"));
    let patch = rule(&decluttered, node)
        .unwrap()
        .unwrap_or_else(|| panic!("the rule left {node}"));
    let mut patched = decluttered.clone();
    patch.apply(&mut patched).unwrap();
    // The node, as it was, is gone (a rule may reuse its name for the new op).
    let same =
        |n: &TypedNode| n.name == node.name && format!("{:?}", n.op) == format!("{:?}", node.op);
    assert!(!patched.nodes().iter().any(same), "{node} still there");
    for input in inputs(model, range) {
        let (want, got) = (run(&decluttered, &input), run(&patched, &input));
        if tolerance == 0.0 {
            assert_eq!(want, got);
        } else {
            want.close_enough(&got, Approximation::Approximate).unwrap();
        }
    }
    patched
}

/// A quantized 1×1 convolution over `N×C×H×W` i8 (what ONNX `QLinearConv` becomes),
/// behind a float quantizer: `f32 [1,3,h,w] → QuantizeLinear → QLinearConv → i8 [1,5,h,w]`,
/// with one weight scale.
fn quantized_pointwise(h: usize, w: usize) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 3, h, w])).unwrap();
    let y = wire_quantized_pointwise(&mut m, x, 5, tensor0(0.02f32));
    m.select_output_outlets(&[y]).unwrap();
    m
}

/// The same with a weight scale per output channel (the EfficientNet-Lite0 recipe's).
fn quantized_pointwise_per_channel(h: usize, w: usize) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 3, h, w])).unwrap();
    let scales = tensor1(&[0.02f32, 0.031, 0.011, 0.05, 0.007]);
    let y = wire_quantized_pointwise(&mut m, x, 5, scales);
    m.select_output_outlets(&[y]).unwrap();
    m
}

/// A block of the int8 EfficientNet-Lite0 graph: quantizer, per-channel quantized 1×1
/// conv to 8 channels, dequantizer, ReLU6, float depthwise 3×3, ReLU6, quantizer
/// (`f32 [1,3,6,7] → i8 [1,8,6,7]`).
fn int8_block() -> TypedModel {
    use tract_onnx::tract_core::ops::quant::DequantizeLinearF32;
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 3, 6, 7])).unwrap();
    let scales: Vec<f32> = (0..8).map(|i| 0.01 + 0.004 * i as f32).collect();
    let y = wire_quantized_pointwise(&mut m, x, 8, tensor1(&scales));
    let y = m
        .wire_node("dequantize", DequantizeLinearF32::new(0.03, 2), &[y])
        .unwrap()[0];
    let y = wire_relu6(&mut m, "act1", y);
    let y = wire_depthwise(&mut m, y, 8, 3);
    let y = wire_relu6(&mut m, "act2", y);
    let y = m
        .wire_node("requantize", quantize_linear_i8(40.0, -7), &[y])
        .unwrap();
    m.select_output_outlets(&y).unwrap();
    m
}

/// ReLU6 as tract declutters ONNX `Clip(0, 6)`: `Max` with 0, then `Min` with 6.
fn wire_relu6(m: &mut TypedModel, name: &str, y: OutletId) -> OutletId {
    use tract_onnx::tract_core::ops::math::min;
    let bound = |m: &mut TypedModel, what: &str, v: f32| {
        m.add_const(
            format!("{name}.{what}"),
            Tensor::from_shape(&[1, 1, 1, 1], &[v]).unwrap(),
        )
        .unwrap()
    };
    let (zero, six) = (bound(m, "zero", 0.0), bound(m, "six", 6.0));
    let y = m
        .wire_node(format!("{name}.max"), max(), &[y, zero])
        .unwrap()[0];
    m.wire_node(format!("{name}.min"), min(), &[y, six])
        .unwrap()[0]
}

/// A 1×1 convolution of `ci` to `co` channels (quantized with `q_params`).
fn pointwise_conv(ci: usize, co: usize, q_params: Option<DatumType>) -> Conv {
    Conv {
        pool_spec: PoolSpec {
            data_format: DataFormat::NCHW,
            kernel_shape: tvec![1, 1],
            padding: PaddingSpec::Valid,
            dilations: None,
            strides: None,
            input_channels: ci,
            output_channels: co,
        },
        kernel_fmt: KernelFormat::OIHW,
        group: 1,
        q_params,
    }
}

/// Quantizer and quantized 1×1 conv from `x` (`f32 [1,3,h,w]`) to `co` channels, weight
/// zero point 1, weight scale `k_scale` (one, or one per output channel).
fn wire_quantized_pointwise(
    m: &mut TypedModel,
    x: OutletId,
    co: usize,
    k_scale: Tensor,
) -> OutletId {
    wire_quantized_pointwise_k0(m, x, co, k_scale, tensor0(1i32))
}

/// [`wire_quantized_pointwise`] with weight zero point(s) `k0`.
fn wire_quantized_pointwise_k0(
    m: &mut TypedModel,
    x: OutletId,
    co: usize,
    k_scale: Tensor,
    k0: Tensor,
) -> OutletId {
    let ci = 3;
    let q = m
        .wire_node("quantize", quantize_linear_i8(20.0, -3), &[x])
        .unwrap()[0];
    let k: Vec<i8> = (0..co * ci).map(|i| ((i * 37) % 255) as i8).collect();
    let k = m
        .add_const("k", Tensor::from_shape(&[co, ci, 1, 1], &k).unwrap())
        .unwrap();
    let bias: Vec<i32> = [5i32, -7, 0, 100, -300, 40, 1, -2]
        .into_iter()
        .take(co)
        .collect();
    let b = m.add_const("b", tensor1(&bias)).unwrap();
    let mut wires = vec![q, k, b];
    for (name, t) in [
        ("x0", tensor0(-3i32)),
        ("x_scale", tensor0(0.05f32)),
        ("k0", k0),
        ("k_scale", k_scale),
        ("y0", tensor0(2i32)),
        ("y_scale", tensor0(0.03f32)),
    ] {
        wires.push(m.add_const(name, t).unwrap());
    }
    let conv = pointwise_conv(ci, co, Some(i8::datum_type()));
    m.wire_node("conv", conv, &wires).unwrap()[0]
}

/// A float depthwise `k×k` "same" convolution over `1×C×H×W` (ConvNeXt's 7×7).
fn depthwise(c: usize, h: usize, w: usize, k: usize) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, c, h, w])).unwrap();
    let y = wire_depthwise(&mut m, x, c, k);
    m.select_output_outlets(&[y]).unwrap();
    m
}

/// A float depthwise `k×k` "same" convolution of `x` (`1×C×H×W`).
fn wire_depthwise(m: &mut TypedModel, x: OutletId, c: usize, k: usize) -> OutletId {
    wire_depthwise_strided(m, x, c, k, 1)
}

/// The same with a stride (EfficientNet-Lite's downsampling 3×3 and 5×5).
fn wire_depthwise_strided(
    m: &mut TypedModel,
    x: OutletId,
    c: usize,
    k: usize,
    stride: usize,
) -> OutletId {
    wire_conv(m, x, (c, c, c), k, stride)
}

/// A `k×k` "same" conv op (padding `k / 2`) of `ci` to `co` channels in `group` groups,
/// over `N×C×H×W`, quantized with `q_params`.
fn square_conv(
    (ci, co, group): (usize, usize, usize),
    k: usize,
    stride: usize,
    q_params: Option<DatumType>,
) -> Conv {
    let p = k / 2;
    Conv {
        pool_spec: PoolSpec {
            data_format: DataFormat::NCHW,
            kernel_shape: tvec![k, k],
            padding: PaddingSpec::Explicit(tvec![p, p], tvec![p, p]),
            dilations: None,
            strides: (stride > 1).then(|| tvec![stride, stride]),
            input_channels: ci,
            output_channels: co,
        },
        kernel_fmt: KernelFormat::OIHW,
        group,
        q_params,
    }
}

/// A `k×k` conv of `ci` to `co` channels in `group` groups on `x` (`f32 [1, ci, h, w]`),
/// padding `k / 2`, the given stride, random weights and bias.
fn wire_conv(
    m: &mut TypedModel,
    x: OutletId,
    (ci, co, group): (usize, usize, usize),
    k: usize,
    stride: usize,
) -> OutletId {
    let seed = if group > 1 { 99 } else { 97 };
    let kernel = m
        .add_const("k", random(&[co, ci / group, k, k], seed, 0.5))
        .unwrap();
    let bias = m.add_const("b", random(&[co], seed - 1, 1.0)).unwrap();
    let conv = square_conv((ci, co, group), k, stride, None);
    let name = if group > 1 { "dwconv" } else { "conv" };
    m.wire_node(name, conv, &[x, kernel, bias]).unwrap()[0]
}

/// A float MobileNet-style block on `x` (`f32 [1,4,h,w]`): 1×1 conv to 12 channels with
/// bias, ReLU6, 1×1 conv back to 4 with bias, the residual `Add` of `x`.
fn float_pointwise_block(h: usize, w: usize) -> TypedModel {
    use tract_onnx::tract_core::ops::math::add;
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 4, h, w])).unwrap();
    let pointwise = |m: &mut TypedModel, name: &str, x: OutletId, ci: usize, co: usize| {
        let kernel = m
            .add_const(format!("{name}.k"), random(&[co, ci, 1, 1], co as u64, 0.5))
            .unwrap();
        let bias = m
            .add_const(format!("{name}.b"), random(&[co], ci as u64, 1.0))
            .unwrap();
        m.wire_node(name, pointwise_conv(ci, co, None), &[x, kernel, bias])
            .unwrap()[0]
    };
    let y = pointwise(&mut m, "expand", x, 4, 12);
    let y = wire_relu6(&mut m, "act", y);
    let y = pointwise(&mut m, "project", y, 12, 4);
    let y = m.wire_node("residual", add(), &[y, x]).unwrap()[0];
    m.select_output_outlets(&[y]).unwrap();
    m
}

/// A max over `axis` of a float `shape` (the RCA branches' pools, as ONNX `ReduceMax`).
fn max_over(shape: &[usize], axis: usize) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact(shape)).unwrap();
    let reduce = Reduce {
        axes: tvec![axis],
        reducer: Reducer::Max,
    };
    let y = m.wire_node("max", reduce, &[x]).unwrap();
    m.select_output_outlets(&y).unwrap();
    m
}

/// A float quantizer alone: `f32 [2,3,37] → i8`.
fn quantizer() -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([2, 3, 37])).unwrap();
    let y = m
        .wire_node("quantize", quantize_linear_i8(21.388988, -5), &[x])
        .unwrap();
    m.select_output_outlets(&y).unwrap();
    m
}

/// A byte table over i8 (what tract folds an int8 GELU into): `i8 [3,100] → i8`.
fn lut() -> TypedModel {
    as_the_encoder();
    let table: Vec<u8> = (0..=255u8).map(|i| i.wrapping_mul(167) ^ 0x5a).collect();
    let mut m = TypedModel::default();
    let x = m.add_source("x", i8::fact([3, 100])).unwrap();
    let op = lookup_table(tract_onnx::prelude::tract_linalg::routines::lut_u8(&table).unwrap());
    let y = m.wire_node("gelu", op, &[x]).unwrap();
    m.select_output_outlets(&y).unwrap();
    m
}

fn has<O: Op>(m: &TypedModel) -> usize {
    m.nodes().iter().filter(|n| n.op_is::<O>()).count()
}

/// The first `O` op of `m` (panics when there is none).
fn first<O: Op>(m: &TypedModel) -> &O {
    m.nodes()
        .iter()
        .find_map(|n| n.op_as::<O>())
        .unwrap_or_else(|| panic!("no {} in {m}", std::any::type_name::<O>()))
}

fn is_quantized_einsum(n: &TypedNode) -> bool {
    n.op_as::<EinSum>().is_some_and(|e| e.q_params.is_some())
}

fn is_conv(n: &TypedNode) -> bool {
    n.op_is::<Conv>()
}

fn is_max(n: &TypedNode) -> bool {
    n.op_is::<Reduce>()
}

fn is_element_wise<O: ElementWiseMiniOp>(n: &TypedNode) -> bool {
    n.op_as::<ElementWiseOp>()
        .is_some_and(|op| op.0.downcast_ref::<O>().is_some())
}

#[test]
fn merge_quantized_spatial_axes_on_a_quantized_pointwise_conv() {
    let model = quantized_pointwise(4, 6);
    let rule = only(|r| r.merge_quantized_spatial_axes = true);
    against_stock(&model, rule, |a| a.merged_quantized_einsums, 1, 8.0, 0.0);
    let patched = rule_alone(
        &model,
        &merge_quantized_spatial_axes,
        is_quantized_einsum,
        8.0,
        0.0,
    );
    // One einsum, now over H·W = 24 between the two reshapes.
    let einsum = patched
        .nodes()
        .iter()
        .find(|n| is_quantized_einsum(n))
        .unwrap();
    let shape = &patched.outlet_fact(einsum.id.into()).unwrap().shape;
    assert_eq!(shape.as_concrete(), Some(&[1, 5, 24][..]), "{patched}");
    // A single row, or a float einsum: nothing to merge.
    let mut one_row = quantized_pointwise(1, 6);
    one_row.declutter().unwrap();
    let einsum = one_row
        .nodes()
        .iter()
        .find(|n| is_quantized_einsum(n))
        .unwrap();
    assert!(merge_quantized_spatial_axes(&one_row, einsum)
        .unwrap()
        .is_none());
}

/// Symmetric weights with per-channel zero points (all 0, as the int8 recipe writes
/// them): tract's correction for the weight zero point is dropped, to the bit (a scalar 0
/// tract folds itself); with a nonzero one nothing is dropped.
#[test]
fn zero_weight_offsets_are_dropped_exactly() {
    let rule = only(|r| r.zero_weight_offsets = true);
    let scales = || tensor1(&[0.02f32, 0.031, 0.011, 0.05, 0.007]);
    for (k0, fires) in [([0i32; 5], 1), ([0, 1, 0, -2, 0], 0)] {
        let mut m = TypedModel::default();
        let x = m.add_source("x", f32::fact([1, 3, 4, 6])).unwrap();
        let y = wire_quantized_pointwise_k0(&mut m, x, 5, scales(), tensor1(&k0));
        m.select_output_outlets(&[y]).unwrap();
        against_stock(&m, rule, |a| a.zero_weight_offsets, fires, 8.0, 0.0);
    }
}

/// tract's i32 clamp before an int8 conv's cast (`Min` then `Max` with constant bounds)
/// as one [`NativeClampI32`], to the bit; on the per-channel quantized conv, where tract
/// keeps the two ops apart.
#[test]
fn native_clamp_on_a_quantized_conv() {
    use crate::clamp::NativeClampI32;
    let rule = only(|r| r.native_clamp = true);
    let scales = tensor1(&[0.02f32, 0.031, 0.011, 0.05, 0.007]);
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 3, 4, 6])).unwrap();
    let y = wire_quantized_pointwise_k0(&mut m, x, 5, scales, tensor1(&[0i32; 5]));
    m.select_output_outlets(&[y]).unwrap();
    let ours = against_stock(&m, rule, |a| a.native_clamp, 1, 8.0, 0.0);
    assert_eq!(has::<NativeClampI32>(&ours), 1, "{ours}");
}

/// tract's per-channel requantizing `Scale` and the zero point's `Add` behind it as one
/// [`NativeScaleI32`], to the bit; on the per-channel quantized conv, where tract keeps
/// them (a uniform scale it turns into a fixed-point `QScale` itself, left alone).
#[test]
fn native_scale_on_a_quantized_conv() {
    use crate::scale::NativeScaleI32;
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    let rule = only(|r| r.native_scale = true);
    for (scales, fires) in [
        (tensor1(&[0.02f32, 0.031, 0.011, 0.05, 0.007]), 1),
        (tensor1(&[0.02f32; 5]), 0),
    ] {
        let mut m = TypedModel::default();
        let x = m.add_source("x", f32::fact([1, 3, 4, 6])).unwrap();
        let y = wire_quantized_pointwise_k0(&mut m, x, 5, scales, tensor1(&[0i32; 5]));
        m.select_output_outlets(&[y]).unwrap();
        let ours = against_stock(&m, rule, |a| a.native_scale, fires, 8.0, 0.0);
        assert_eq!(has::<NativeScaleI32>(&ours), fires, "{ours}");
        if fires == 1 {
            // The zero point's `Add` went in with it.
            let zero_point = ours
                .nodes()
                .iter()
                .find_map(|n| n.op_as::<NativeScaleI32>())
                .map(|op| op.zero_point);
            let adds = ours
                .nodes()
                .iter()
                .filter(|n| n.op_as::<TypedBinOp>().is_some_and(|b| b.0.name() == "Add"))
                .filter(|n| n.outputs[0].fact.datum_type == i32::datum_type())
                .count();
            assert_eq!((zero_point, adds), (Some(2), 0), "{ours}");
        }
    }
}

#[test]
fn native_pointwise_on_a_per_channel_quantized_pointwise_conv() {
    let fires = pointwise::kernel::accelerated() as usize;
    println!("pointwise kernel: {}", pointwise::kernel::variant());
    let rule = only(|r| r.native_pointwise = true);
    for (h, w) in [(4, 6), (1, 1), (3, 5)] {
        let model = quantized_pointwise_per_channel(h, w);
        let ours = against_stock(&model, rule, |a| a.native_pointwise, fires, 8.0, 0.0);
        assert_eq!(has::<NativePointwiseI8>(&ours), fires, "{ours}");
    }
    if fires == 1 {
        let mut model = quantized_pointwise_per_channel(4, 6);
        model.declutter().unwrap();
        let scales = TractScales::of(&model).unwrap();
        let rule = move |m: &TypedModel, n: &TypedNode| native_pointwise(m, n, &scales);
        let patched = rule_alone(&model, &rule, is_quantized_einsum, 8.0, 0.0);
        assert_eq!(has::<NativePointwiseI8>(&patched), 1);
    }
    // The requantization scales are the very floats of tract's plan (its declutter turns
    // the division by the output scale into a product with the reciprocal; a last-bit
    // difference flips the odd int8 step).
    if fires == 1 {
        let model = quantized_pointwise_per_channel(4, 6);
        let (stock, _) = optimized(&model, Rewrites::NONE);
        let tracts = stock
            .nodes()
            .iter()
            .find(|n| n.name.ends_with("abc_scales"))
            .and_then(|n| n.op_as::<tract_onnx::tract_core::ops::konst::Const>())
            .map(|c| c.val().clone())
            .unwrap_or_else(|| panic!("no abc_scales in {stock}"));
        let tracts = tracts.try_as_plain_ram().unwrap();
        let (ours, _) = optimized(&model, rule);
        let op = first::<NativePointwiseI8>(&ours);
        let bits = |v: &[f32]| v.iter().map(|s| s.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(op.conv.scale()),
            bits(tracts.as_slice::<f32>().unwrap())
        );
    }
    // One weight scale: tract requantizes with its fixed-point multiplier there, which
    // the op does not reproduce, so the rule leaves it.
    let uniform = quantized_pointwise(4, 6);
    against_stock(&uniform, rule, |a| a.native_pointwise, 0, 8.0, 0.0);
}

/// Float 1×1 convs, their bias and ReLU6 fused: tract's fused matmul, to the bit; maps of
/// fewer than 16 pixels stay tract's.
#[test]
fn native_pointwise_f32_on_a_float_block_is_tracts_to_the_bit() {
    let fires = pointwise::kernel_f32::accelerated() as usize;
    println!(
        "float pointwise kernel: {}",
        pointwise::kernel_f32::variant()
    );
    let rule = only(|r| r.native_pointwise_f32 = true);
    for (h, w, n) in [(7, 9, 2), (1, 16, 2), (16, 17, 2), (3, 5, 0)] {
        let model = float_pointwise_block(h, w);
        let ours = against_stock(
            &model,
            rule,
            |a| a.native_pointwise_f32,
            fires * n,
            8.0,
            0.0,
        );
        assert_eq!(has::<NativePointwiseF32>(&ours), fires * n, "{ours}");
    }
    if fires == 1 {
        let model = float_pointwise_block(7, 9);
        let is_einsum = |n: &TypedNode| n.op_is::<EinSum>();
        let patched = rule_alone(&model, &native_pointwise_f32, is_einsum, 8.0, 0.0);
        // The first conv took its bias and both clamps; the second its bias only.
        let ops: Vec<_> = patched
            .nodes()
            .iter()
            .filter_map(|n| n.op_as::<NativePointwiseF32>())
            .collect();
        assert_eq!(ops.len(), 1);
        assert_eq!((ops[0].conv.k, ops[0].conv.m), (4, 12));
        assert!(
            !patched.nodes().iter().any(|n| n.name == "act.min"),
            "{patched}"
        );
    }
}

/// In an int8 graph the depthwise kernel rounds as tract does: the very same bits.
#[test]
fn native_depthwise_in_an_int8_graph_is_tracts_to_the_bit() {
    let model = int8_block();
    let rule = only(|r| r.native_depthwise = true);
    let ours = against_stock(&model, rule, |a| a.native_depthwise, 1, 8.0, 0.0);
    let dw = first::<NativeDepthwise>(&ours);
    assert!(!dw.fused);
    // The dequantizer and the clips and quantizer around it are folded in.
    assert!(dw.input_i8.is_some() && dw.output_i8.is_some(), "{ours}");
    assert_eq!(ours.input_fact(0).unwrap().datum_type, f32::datum_type());
    // With the quantized conv native too.
    let both = only(|r| {
        r.native_depthwise = true;
        r.native_pointwise = true;
    });
    let fires = pointwise::kernel::accelerated() as usize;
    against_stock(&model, both, |a| a.native_pointwise, fires, 8.0, 0.0);
}

#[test]
fn depthwise_channels_last_on_a_narrow_depthwise_conv() {
    let model = depthwise(16, 6, 7, 7);
    let rule = only(|r| r.depthwise_channels_last = true);
    against_stock(&model, rule, |a| a.channels_last_depthwise, 1, 1.0, 0.0);
    let patched = rule_alone(&model, &depthwise_channels_last, is_conv, 1.0, 0.0);
    let conv = patched.nodes().iter().find(|n| is_conv(n)).unwrap();
    assert_eq!(
        conv.op_as::<Conv>().unwrap().pool_spec.data_format,
        DataFormat::NHWC
    );
    // A wide map stays channel-first (channels_last_pays).
    let mut wide = depthwise(16, 6, 32, 7);
    wide.declutter().unwrap();
    let conv = wide.nodes().iter().find(|n| is_conv(n)).unwrap();
    assert!(depthwise_channels_last(&wide, conv).unwrap().is_none());
}

#[test]
fn split_slow_reduction_on_a_short_max_pool() {
    for (shape, axis) in [([1, 5, 6, 8], 1), ([1, 5, 6, 8], 2), ([2, 16, 3, 2], 1)] {
        let model = max_over(&shape, axis);
        let rule = only(|r| r.split_slow_reductions = true);
        let ours = against_stock(&model, rule, |a| a.split_reductions, 1, 100.0, 0.0);
        assert_eq!(has::<Reduce>(&ours), 0, "{ours}");
        let patched = rule_alone(&model, &split_slow_reduction, is_max, 100.0, 0.0);
        assert_eq!(has::<Reduce>(&patched), 0);
    }
    // The last axis, a long one, or a mean: left to tract.
    for model in [max_over(&[1, 5, 6, 8], 3), max_over(&[1, 17, 6, 8], 1)] {
        let (_, applied) = optimized(&model, Rewrites::ALL);
        assert_eq!(applied.split_reductions, 0);
    }
}

#[test]
fn native_depthwise_on_a_depthwise_conv() {
    // Channel-first (as the int8 model has them) and channel-last (as the channels-last
    // rule leaves them), channel counts on and off the 16/8-lane blocks.
    for (c, h, w) in [(16, 6, 7), (20, 5, 5), (9, 10, 12)] {
        let model = depthwise(c, h, w, 7);
        let rule = only(|r| r.native_depthwise = true);
        // Fused multiply-adds in a float model: within float rounding of tract's.
        let ours = against_stock(&model, rule, |a| a.native_depthwise, 1, 1.0, 1e-5);
        assert_eq!(has::<NativeDepthwise>(&ours), 1, "{ours}");
        rule_alone(&model, &native_depthwise, is_conv, 1.0, 1e-5);
        // Placed first, it claims the conv before the channel-last rule sees it.
        let (all, applied) = optimized(&model, Rewrites::ALL);
        assert_eq!(
            (applied.native_depthwise, applied.channels_last_depthwise),
            (1, 0)
        );
        assert_eq!(has::<NativeDepthwise>(&all), 1);
    }
    // Stride 2, as EfficientNet-Lite downsamples: 3×3 and 5×5 over even and odd maps.
    for (c, h, w, k) in [(16, 12, 12, 3), (24, 9, 11, 5)] {
        let mut model = TypedModel::default();
        let x = model.add_source("x", f32::fact([1, c, h, w])).unwrap();
        let y = wire_depthwise_strided(&mut model, x, c, k, 2);
        model.select_output_outlets(&[y]).unwrap();
        let rule = only(|r| r.native_depthwise = true);
        let ours = against_stock(&model, rule, |a| a.native_depthwise, 1, 1.0, 1e-5);
        let op = first::<NativeDepthwise>(&ours);
        assert_eq!((op.geometry.stride_h, op.geometry.stride_w), (2, 2));
    }
    // The ReLU6s in front and behind are folded in (channel-first: on the transposes),
    // and they clip what tract's `Max` and `Min` clip.
    let mut model = TypedModel::default();
    let x = model.add_source("x", f32::fact([1, 20, 9, 10])).unwrap();
    let x = wire_relu6(&mut model, "pre", x);
    let y = wire_depthwise(&mut model, x, 20, 3);
    let y = wire_relu6(&mut model, "act", y);
    model.select_output_outlets(&[y]).unwrap();
    let rule = only(|r| r.native_depthwise = true);
    let ours = against_stock(&model, rule, |a| a.native_depthwise, 1, 8.0, 1e-5);
    let op = first::<NativeDepthwise>(&ours);
    assert_eq!(op.output_clip, Some(Clip { lo: 0.0, hi: 6.0 }));
    assert_eq!(op.input_clip, Some(Clip { lo: 0.0, hi: 6.0 }));
    let clips = |n: &TypedNode| n.name.starts_with("act.") || n.name.starts_with("pre.");
    assert!(!ours.nodes().iter().any(clips), "{ours}");
}

/// Wide channel-first maps with a ReLU6 behind run plane by plane; `planar_depthwise` off
/// sends them through the transposes instead; both within float rounding of tract's and
/// bit-identical to each other. Narrow maps (fewer than 16 output columns, 32 at stride 2)
/// and unclipped outputs stay channel-last.
#[test]
fn wide_clipped_depthwise_maps_run_plane_by_plane() {
    let native = |planar_depthwise: bool| Rewrites {
        native_depthwise: true,
        planar_depthwise,
        ..Rewrites::NONE
    };
    let cases = [
        (6, 9, 40, 3, 1, true),
        (5, 8, 44, 5, 1, true),
        (5, 8, 72, 5, 2, true),
        (5, 8, 44, 5, 2, true),
        (16, 6, 7, 3, 1, true),
        (6, 9, 40, 3, 1, false),
    ];
    for (c, h, w, k, stride, relu6) in cases {
        let mut model = TypedModel::default();
        let x = model.add_source("x", f32::fact([1, c, h, w])).unwrap();
        let mut y = wire_depthwise_strided(&mut model, x, c, k, stride);
        if relu6 {
            y = wire_relu6(&mut model, "act", y);
        }
        model.select_output_outlets(&[y]).unwrap();
        // 16 output columns at stride 1, 32 at stride 2.
        let planar = relu6 && w / stride >= 16 * stride;
        let planes = against_stock(
            &model,
            native(true),
            |a| a.planar_depthwise,
            planar as usize,
            8.0,
            1e-5,
        );
        assert_eq!(first::<NativeDepthwise>(&planes).planar(), planar);
        let last = against_stock(&model, native(false), |a| a.planar_depthwise, 0, 8.0, 1e-5);
        assert!(!first::<NativeDepthwise>(&last).planar());
        for input in inputs(&model, 8.0) {
            let bits = |m: &TypedModel| -> Vec<u32> {
                let out = run(m, &input);
                let view = out.to_plain_array_view::<f32>().unwrap();
                view.iter().map(|v| v.to_bits()).collect()
            };
            assert_eq!(
                bits(&planes),
                bits(&last),
                "{c}×{h}×{w}, {k}×{k} stride {stride}"
            );
        }
    }
}

/// The RCA's product of channel and spatial attention weights, both broadcasting: tract's
/// bits; a product with one full operand stays tract's.
#[test]
fn native_broadcast_mul_on_an_outer_product() {
    use tract_onnx::tract_core::ops::array::Slice;
    use tract_onnx::tract_core::ops::math::mul;
    // x [1,7,20,6] → channel means [1,7,1,1] and a spatial slice [1,1,20,6], multiplied.
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, 7, 20, 6])).unwrap();
    let reduce = Reduce {
        axes: tvec![2, 3],
        reducer: Reducer::Sum,
    };
    let channel = m.wire_node("channel", reduce, &[x]).unwrap()[0];
    let spatial = m.wire_node("spatial", Slice::new(1, 0, 1), &[x]).unwrap()[0];
    let y = m.wire_node("outer", mul(), &[channel, spatial]).unwrap()[0];
    let z = m.wire_node("full", mul(), &[y, x]).unwrap()[0];
    m.select_output_outlets(&[z]).unwrap();
    let rule = only(|r| r.native_broadcast_mul = true);
    let ours = against_stock(&m, rule, |a| a.native_broadcast_mul, 1, 8.0, 0.0);
    assert_eq!(has::<NativeBroadcastMul>(&ours), 1, "{ours}");
}

#[test]
fn native_quantize_on_a_quantizer() {
    // Inputs past the i8 range: saturation both ways.
    let model = quantizer();
    let rule = only(|r| r.native_quantize = true);
    let ours = against_stock(&model, rule, |a| a.native_quantize, 1, 20.0, 0.0);
    assert_eq!(has::<NativeQuantizeI8>(&ours), 1);
    assert!(!ours.nodes().iter().any(is_element_wise::<QuantizeLinearI8>));
    rule_alone(
        &model,
        &native_quantize,
        is_element_wise::<QuantizeLinearI8>,
        20.0,
        0.0,
    );
    // The quantizer in front of a quantized conv too.
    let model = quantized_pointwise(4, 6);
    against_stock(&model, rule, |a| a.native_quantize, 1, 8.0, 0.0);
}

#[test]
fn native_lut_on_a_byte_table() {
    let model = lut();
    let rule = only(|r| r.native_lut = true);
    // i8 inputs over their whole range.
    let ours = against_stock(&model, rule, |a| a.native_lut, 1, 128.0, 0.0);
    assert_eq!(has::<NativeLut>(&ours), 1);
    assert!(!ours.nodes().iter().any(is_element_wise::<LookupTable>));
    rule_alone(
        &model,
        &native_lut,
        is_element_wise::<LookupTable>,
        128.0,
        0.0,
    );
}

#[test]
fn every_exact_rule_at_once_is_still_stock() {
    let exact = Rewrites {
        native_depthwise: false,
        ..Rewrites::ALL
    };
    for model in [
        quantized_pointwise(4, 6),
        quantized_pointwise_per_channel(4, 6),
        depthwise(16, 6, 7, 7),
        max_over(&[1, 5, 6, 8], 1),
        float_pointwise_block(7, 9),
    ] {
        let (stock, _) = optimized(&model, Rewrites::NONE);
        let (ours, applied) = optimized(&model, exact);
        assert_ne!(applied, Applied::default());
        for input in inputs(&model, 8.0) {
            assert_eq!(run(&stock, &input), run(&ours, &input), "{applied:?}");
        }
    }
}

#[test]
fn tracts_codegen_passes_are_the_expected_ones() {
    let names = pass_names(&Optimizer::codegen());
    assert_eq!(names, TRACT_CODEGEN_PASSES);
    assert_eq!(check_codegen_passes(&names), Ok(()));
}

#[test]
fn another_pass_list_is_a_typed_error() {
    let found: Vec<String> = ["PropConst", "codegen", "declutter", "fuse"]
        .map(String::from)
        .to_vec();
    let err = check_codegen_passes(&found).unwrap_err();
    assert_eq!(err.found, found);
    assert_eq!(err.expected, TRACT_CODEGEN_PASSES);
    let message = err.to_string();
    assert!(
        message.contains(r#"["PropConst", "codegen", "declutter", "fuse"]"#),
        "{message}"
    );
    assert!(
        message.contains(r#""MergeConsecutiveSameRoleAxes""#),
        "{message}"
    );
    // The same order matters, not just the same names.
    let mut swapped: Vec<String> = TRACT_CODEGEN_PASSES.map(String::from).to_vec();
    swapped.swap(2, 3);
    assert!(check_codegen_passes(&swapped).is_err());

    // Through the optimizer: a codegen list with a pass missing is refused before any
    // rewrite runs, as the typed error inside tract's; stock tract still optimizes.
    let mut short = Optimizer::codegen();
    short.passes.remove(1);
    let e = optimize_with(lut(), Rewrites::ALL, short).unwrap_err();
    let mismatch = e.downcast::<PassListMismatch>().unwrap();
    assert_eq!(mismatch.found.len(), 5);
    let mut short = Optimizer::codegen();
    short.passes.remove(1);
    assert!(optimize_with(lut(), Rewrites::NONE, short).is_ok());

    // And as the encoder reports it.
    let e = EncoderError::TractPasses(mismatch);
    assert_eq!(e.kind(), ceusp_edge::ErrorKind::Unsupported);
    assert!(e.to_string().contains("placed for"), "{e}");
}

/// The stem (3 → 32, 3×3, stride 2, ReLU6 behind) and a CBAM-style 7×7 over two maps
/// run as `NativeDirectConv` with tract's very bits (its sums in its order); more input
/// channels, or rows narrower than a block, stay tract's.
#[test]
fn native_direct_conv_on_a_stem() {
    if !crate::direct::kernel::accelerated() {
        return;
    }
    let rule = only(|r| r.native_direct_conv = true);
    for (ci, co, h, w, k, stride, relu6) in [
        (3, 32, 40, 48, 3, 2, true),
        (3, 20, 33, 37, 3, 2, false),
        (2, 1, 7, 40, 7, 1, false),
        (3, 8, 10, 17, 5, 1, true),
    ] {
        let mut model = TypedModel::default();
        let x = model.add_source("x", f32::fact([1, ci, h, w])).unwrap();
        let mut y = wire_conv(&mut model, x, (ci, co, 1), k, stride);
        if relu6 {
            y = wire_relu6(&mut model, "act", y);
        }
        model.select_output_outlets(&[y]).unwrap();
        let ours = against_stock(&model, rule, |a| a.native_direct_conv, 1, 4.0, 0.0);
        let op = first::<NativeDirectConv>(&ours);
        assert_eq!(op.conv.clip().is_some(), relu6);
        assert!(
            !ours.nodes().iter().any(|n| n.name.starts_with("act.")),
            "{ours}"
        );
    }
    for (ci, w) in [(5, 40), (3, 15)] {
        let mut model = TypedModel::default();
        let x = model.add_source("x", f32::fact([1, ci, 12, w])).unwrap();
        let y = wire_conv(&mut model, x, (ci, 8, 1), 3, 1);
        model.select_output_outlets(&[y]).unwrap();
        against_stock(&model, rule, |a| a.native_direct_conv, 0, 4.0, 0.0);
    }
}

/// An int8 depthwise `k×k` conv (ONNX `QLinearConv`, one filter per channel, per-channel
/// weight scales, symmetric weights as the quantizer writes them) behind a quantizer:
/// `f32 [1,c,h,w] → QuantizeLinear → QLinearConv → i8`.
fn quantized_depthwise(c: usize, (h, w): (usize, usize), k: usize, stride: usize) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact([1, c, h, w])).unwrap();
    let q = m
        .wire_node("quantize", quantize_linear_i8(20.0, -3), &[x])
        .unwrap()[0];
    // Weights over the whole i8 range, -128 included.
    let kernel: Vec<i8> = (0..c * k * k)
        .map(|i| ((i * 97 + 11) % 256) as u8 as i8)
        .collect();
    let kernel = m
        .add_const("k", Tensor::from_shape(&[c, 1, k, k], &kernel).unwrap())
        .unwrap();
    let bias: Vec<i32> = (0..c as i32)
        .map(|i| (i * 7919) % 20_000 - 10_000)
        .collect();
    let bias = m.add_const("b", tensor1(&bias)).unwrap();
    let mut wires = vec![q, kernel, bias];
    let k_scale: Vec<f32> = (0..c).map(|i| 0.002 + 0.0007 * i as f32).collect();
    for (name, t) in [
        ("x0", tensor0(-3i32)),
        ("x_scale", tensor0(0.05f32)),
        ("k0", tensor0(0i32)),
        ("k_scale", tensor1(&k_scale)),
        ("y0", tensor0(5i32)),
        ("y_scale", tensor0(0.07f32)),
    ] {
        wires.push(m.add_const(name, t).unwrap());
    }
    let conv = square_conv((c, c, c), k, stride, Some(i8::datum_type()));
    let y = m.wire_node("dwconv", conv, &wires).unwrap()[0];
    m.select_output_outlets(&[y]).unwrap();
    m
}

/// An int8 depthwise conv runs on the float kernels with exact integer sums and tract's
/// requantization: tract's int8 output, to the bit, at both strides, 3×3 and 5×5, channel
/// counts off the vector width, maps narrow (channel-last) and wide (plane by plane, and
/// channel-last when plane by plane is off).
#[test]
fn native_depthwise_on_an_int8_depthwise_conv_is_tracts_to_the_bit() {
    for planar in [true, false] {
        let rule = Rewrites {
            planar_depthwise: planar,
            ..only(|r| r.native_depthwise = true)
        };
        for (c, hw, k, stride, wide) in [
            (20, (9, 11), 3, 1, false),
            (33, (14, 14), 5, 1, false),
            (17, (28, 30), 5, 2, false),
            (8, (7, 7), 3, 2, false),
            (6, (12, 40), 3, 1, true),
            (5, (10, 70), 5, 2, true),
        ] {
            let model = quantized_depthwise(c, hw, k, stride);
            let ours = against_stock(&model, rule, |a| a.native_depthwise, 1, 8.0, 0.0);
            let dw = first::<NativeDepthwise>(&ours);
            assert!(dw.requantize.is_some() && dw.input_i8.is_some(), "{ours}");
            let pays = int8::suits(&dw.geometry);
            assert_eq!(dw.runs_int8_kernel(), int8::accelerated() && pays);
            assert_eq!(dw.planar(), planar && wide, "{c} {hw:?}");
            assert!(!ours.nodes().iter().any(is_conv), "{ours}");
        }
    }
}

/// `reducer` over `axes` of an f32 source of `shape`.
fn reduce_over(shape: &[usize], axes: &[usize], reducer: Reducer) -> TypedModel {
    let mut m = TypedModel::default();
    let x = m.add_source("x", f32::fact(shape)).unwrap();
    let reduce = Reduce {
        axes: axes.iter().copied().collect(),
        reducer,
    };
    let y = m.wire_node("reduce", reduce, &[x]).unwrap();
    m.select_output_outlets(&y).unwrap();
    m
}

/// Sums and means behind unit axes run over leading axes: tract's result to the bit (the
/// int8 RCA's channel pool, and a sum); the leading axes already, a reduced axis behind a
/// longer one, more rows than tract's one block and a max are left alone.
#[test]
fn leading_axis_sums_keep_the_bits() {
    let rule = only(|r| r.leading_axis_sums = true);
    for (shape, axes, reducer) in [
        (vec![1, 7, 320, 7], vec![1, 2], Reducer::Mean),
        (vec![1, 1, 9, 40, 3], vec![2, 3], Reducer::Sum),
        (vec![1, 33, 5], vec![1], Reducer::Mean),
    ] {
        let model = reduce_over(&shape, &axes, reducer);
        let ours = against_stock(&model, rule, |a| a.leading_axis_sums, 1, 100.0, 0.0);
        let reduce = first::<Reduce>(&ours);
        assert_eq!(reduce.axes[0], 0, "{ours}");
    }
    for (shape, axes, reducer) in [
        (vec![7, 320, 7], vec![0, 1], Reducer::Mean),
        (vec![1, 7, 320, 7], vec![2], Reducer::Mean),
        (vec![1, 200, 200, 3], vec![1, 2], Reducer::Mean),
        (vec![1, 7, 320, 7], vec![1, 2], Reducer::Max),
        // Over the last axes tract sums contiguous runs in another order.
        (vec![1, 7, 320], vec![1, 2], Reducer::Mean),
        (vec![1, 7, 320, 1], vec![1, 2, 3], Reducer::Sum),
    ] {
        let model = reduce_over(&shape, &axes, reducer);
        against_stock(&model, rule, |a| a.leading_axis_sums, 0, 100.0, 0.0);
    }
}
