"""int8 post-training static quantization of an exported encoder, in a form tract runs fast.

    python -m ceusp.quantize --onnx ceusp_edge_f32.onnx --data DATA --out ceusp_edge_int8.onnx

The recipe measured for tract-onnx (models issue): opset-16 legacy export ->
``quant_pre_process`` -> ``quantize_static`` in **QOperator** format
(QLinearConv / QLinearMatMul, standard ONNX ops), QInt8 activations and
weights, and only the pointwise 1x1 convs and MatMuls quantized. Per backbone
family (``RECIPES``): ConvNeXt uses symmetric activations and ``per_channel=False``
(tract fuses a uniform requantization scale fastest); EfficientNet-Lite needs
per-channel weights, asymmetric activations, its first three pointwise convs in float
and the depthwise convs after them int8 (``depthwise``: no float island between two int8
convs). ConvNeXt's depthwise 7x7 convs, the stem, the RCA spatial conv
and the heads' Gemms stay float: QDQ around LayerNorm breaks tract's
declutter, and a quantized Gemm becomes com.microsoft.QGemm, which tract lacks.

Calibration uses training images (drone and satellite, evenly spread over
locations) preprocessed exactly per the input contract. The report compares
f32 and int8 descriptors on held-out test images by *centred* cosine:
``cos(f - mu, q - mu)`` with ``mu`` the mean f32 descriptor, because raw
cosines of these non-negative-mean descriptors are inflated by the shared
mean direction.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import onnx

from .data import ImageCache, load_dataset, load_training_worlds, to_float_nchw
from .evaluate import encode_array, onnx_encoder

STANDARD_DOMAINS = {"", "ai.onnx"}

# Recipes as data, per backbone family (picked from the graph's node names unless given).
# convnext: the recipe measured for the ConvNeXt models. efficientnet_lite: MobileNet-style
# pointwise convs after folded BatchNorm have very different ranges per output channel,
# and ReLU6 activations are never negative, so per-channel weights and asymmetric
# activations; the first six pointwise convs (few channels at 112²/56²) stay float.
# Measured on the bundled model, centred cosine to f32 over 96 held-out-style images:
# the convnext recipe 0.950 (min 0.901), per-channel 0.975, per-channel + asymmetric
# 0.981, and with the first six float 0.994 (min 0.989). Activation ranges: min/max of
# the calibration images moved int8 R@1 by -2.2 to +1.3 points with the draw of those
# images (seeds 0-2, choosing splits style3_select / style3_obl_select), the 99.999th
# percentile by -0.2 to +0.7 (models/README.md, "int8"); entropy wrote the very file
# min/max did. ConvNeXt keeps min/max (not re-measured).
RECIPES: dict[str, dict] = {
    "convnext": {"per_channel": False, "activation_symmetric": True, "float_first": 0, "calibrate": "minmax",
                 "depthwise": False},
    "efficientnet_lite": {"per_channel": True, "activation_symmetric": False, "float_first": 3, "calibrate": "percentile",
                          "depthwise": True},
}

# How activation ranges are read off the calibration images (onnxruntime's calibrators).
CALIBRATORS = ("minmax", "percentile", "entropy")


def recipe_for(model: onnx.ModelProto) -> str:
    """The recipe family of a graph, from its node names (timm's module paths)."""
    return "efficientnet_lite" if any("/conv_pwl/" in n.name for n in model.graph.node) else "convnext"


def pointwise_nodes(model: onnx.ModelProto) -> list[str]:
    """Names of the nodes the recipe quantizes: 1x1 non-grouped Convs and MatMuls with constant weights."""
    return [node.name for node in model.graph.node if _conv_kind(node, _initializers(model)) == "pointwise"]


def _initializers(model: onnx.ModelProto) -> dict:
    return {i.name: i for i in model.graph.initializer}


def _conv_kind(node: onnx.NodeProto, inits: dict) -> str | None:
    """"pointwise" (1x1 Conv, MatMul by a constant), "depthwise" (one filter per channel) or None."""
    if node.op_type == "MatMul" and len(node.input) > 1 and node.input[1] in inits:
        return "pointwise"
    if node.op_type != "Conv" or node.input[1] not in inits:
        return None
    weight = inits[node.input[1]]
    group = next((a.i for a in node.attribute if a.name == "group"), 1)
    if list(weight.dims[2:]) == [1, 1] and group == 1:
        return "pointwise"
    if group > 1 and group == weight.dims[0] and weight.dims[1] == 1:
        return "depthwise"
    return None


def int8_nodes(model: onnx.ModelProto, float_first: int, depthwise: bool) -> list[str]:
    """The nodes to quantize: the pointwise convs after the first ``float_first``, and with
    ``depthwise`` also every depthwise conv fed by a quantized pointwise one, with the
    ReLU6 (``Clip``) behind each quantized conv, which the asymmetric activation range
    then absorbs (no float island between two int8 convs)."""
    inits = _initializers(model)
    names, pointwise_seen = [], 0
    for node in model.graph.node:
        kind = _conv_kind(node, inits)
        if kind == "pointwise":
            pointwise_seen += 1
            if pointwise_seen > float_first:
                names.append(node.name)
        elif kind == "depthwise" and depthwise and pointwise_seen > float_first:
            names.append(node.name)
    if depthwise:
        chosen = set(names)
        producer = {out: n.name for n in model.graph.node for out in n.output}
        names += [n.name for n in model.graph.node
                  if n.op_type in ("Clip", "Relu") and producer.get(n.input[0]) in chosen]
    return names


class ImageReader:
    """onnxruntime CalibrationDataReader over uint8 images, one image per call."""

    def __init__(self, images: np.ndarray, input_name: str) -> None:
        self.images = images
        self.input_name = input_name
        self.position = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.position >= len(self.images):
            return None
        batch = to_float_nchw(self.images[self.position : self.position + 1]).numpy()
        self.position += 1
        return {self.input_name: batch}

    def rewind(self) -> None:
        self.position = 0


def quantize(
    f32_path: str | Path,
    out: str | Path,
    calibration: np.ndarray,
    recipe: str | None = None,
    calibrate: str | None = None,
    float_first: int | None = None,
    depthwise: bool | None = None,
) -> Path:
    """Quantize ``f32_path`` with uint8 (N, S, S, 3) calibration images; return ``out``.

    ``calibrate`` overrides the recipe's calibrator (one of ``CALIBRATORS``), ``float_first``
    its count of leading pointwise convs kept float, ``depthwise`` whether depthwise convs
    are quantized too."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(f32_path), str(prepared), skip_symbolic_shape=False)
        model = onnx.load(str(prepared))
        settings = RECIPES[recipe or recipe_for(model)]
        method = calibrate or settings["calibrate"]
        if method not in CALIBRATORS:
            raise ValueError(f"unknown calibrator {method!r}: expected one of {CALIBRATORS}")
        first = settings["float_first"] if float_first is None else float_first
        if first < 0:
            raise ValueError(f"float_first must be >= 0, got {first}")
        dw = settings["depthwise"] if depthwise is None else depthwise
        if dw and settings["activation_symmetric"]:
            raise ValueError("int8 depthwise absorbs the ReLU6 into the activation range: needs asymmetric activations")
        nodes = int8_nodes(model, first, dw)
        quantize_static(
            str(prepared),
            str(out),
            ImageReader(calibration, model.graph.input[0].name),
            quant_format=QuantFormat.QOperator,
            activation_type=QuantType.QInt8,
            weight_type=QuantType.QInt8,
            per_channel=settings["per_channel"],
            op_types_to_quantize=["Conv", "MatMul"] + (["Clip", "Relu"] if dw else []),
            nodes_to_quantize=nodes,
            calibrate_method={
                "minmax": CalibrationMethod.MinMax,
                "percentile": CalibrationMethod.Percentile,
                "entropy": CalibrationMethod.Entropy,
            }[method],
            extra_options={"ActivationSymmetric": settings["activation_symmetric"], "WeightSymmetric": True},
        )
    foreign = sorted({n.domain + "." + n.op_type for n in onnx.load(str(out)).graph.node if n.domain not in STANDARD_DOMAINS})
    if foreign:
        raise RuntimeError(f"{out} has non-standard ops tract cannot load: {foreign}")
    return out


def quantized_node_count(path: str | Path) -> dict[str, int]:
    """How many of each quantized op the file holds (for the card and sanity checks)."""
    counts: dict[str, int] = {}
    for node in onnx.load(str(path)).graph.node:
        if node.op_type.startswith("QLinear"):
            counts[node.op_type] = counts.get(node.op_type, 0) + 1
    return counts


def centred_cosine(reference: np.ndarray, other: np.ndarray) -> dict[str, float]:
    """Mean and minimum of cos(ref_i - mu, other_i - mu), mu = mean reference descriptor."""
    mu = reference.mean(axis=0, keepdims=True)
    a, b = reference - mu, other - mu
    cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
    return {"mean": float(cos.mean()), "min": float(cos.min())}


def calibration_images(data: Path | list[Path], size: int, count: int, seed: int = 0) -> np.ndarray:
    """``count`` training images (alternating drone/satellite) spread over the locations
    (of every world, when ``data`` lists several: the set the model was trained on)."""
    dataset = load_training_worlds(data if isinstance(data, list) else [data])
    rng = np.random.default_rng(seed)
    picks = []
    for i, loc in enumerate(rng.permutation(len(dataset.train))[:count]):
        views = dataset.train[loc].drone if i % 2 == 0 else dataset.train[loc].satellite
        picks.append(views[rng.integers(len(views))])
    while len(picks) < count:  # fewer locations than images wanted: reuse locations
        loc = dataset.train[rng.integers(len(dataset.train))]
        picks.append(loc.drone[rng.integers(len(loc.drone))])
    return ImageCache(picks, size, progress=False).array


def compare(f32_path: Path, int8_path: Path, images: np.ndarray) -> dict:
    """Centred cosine between f32 and int8 descriptors (onnxruntime) for ``images``."""
    f32, _ = onnx_encoder(f32_path)
    int8, _ = onnx_encoder(int8_path)
    return centred_cosine(encode_array(f32, images, 16), encode_array(int8, images, 16))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--onnx", required=True, type=Path, help="f32 model from ceusp.export")
    parser.add_argument("--data", required=True, type=Path, action="append",
                        help="dataset whose training images calibrate (repeat it for a model trained on several worlds; "
                             "the f32/int8 comparison uses the first one's test split)")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--calibration", type=int, default=256, help="number of calibration images")
    parser.add_argument("--compare", type=int, default=256, help="test images for the f32/int8 comparison")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", type=Path, help="write the comparison JSON here")
    parser.add_argument("--recipe", choices=sorted(RECIPES), help="default: from the graph (recipe_for)")
    parser.add_argument("--calibrate", choices=CALIBRATORS, help="activation-range calibrator (default: the recipe's)")
    parser.add_argument("--float-first", type=int, help="leading pointwise convs kept float (default: the recipe's)")
    parser.add_argument("--int8-depthwise", action=argparse.BooleanOptionalAction, default=None,
                        help="quantize the depthwise convs after the float ones too (QLinearConv with group = channels; "
                             "default: the recipe's)")
    args = parser.parse_args(argv)
    proto = onnx.load(str(args.onnx))
    size = int(proto.graph.input[0].type.tensor_type.shape.dim[-1].dim_value)
    recipe = args.recipe or recipe_for(proto)
    quantize(args.onnx, args.out, calibration_images(args.data, size, args.calibration, args.seed), recipe,
             args.calibrate, args.float_first, args.int8_depthwise)
    dataset = load_dataset(args.data[0])
    rng = np.random.default_rng(args.seed + 1)
    pool = [p for p, _ in dataset.query] + [p for p, _ in dataset.gallery]  # held out from calibration
    held_out = [pool[i] for i in rng.permutation(len(pool))[: args.compare]]
    report = {
        "recipe": {"name": recipe, **RECIPES[recipe], **({"calibrate": args.calibrate} if args.calibrate else {}),
                   **({"float_first": args.float_first} if args.float_first is not None else {}),
                   **({"depthwise": args.int8_depthwise} if args.int8_depthwise is not None else {})},
        "quantized_ops": quantized_node_count(args.out),
        "calibration_images": args.calibration,
        "centred_cosine": compare(args.onnx, args.out, ImageCache(held_out, size, progress=False).array),
        "bytes": {"f32": args.onnx.stat().st_size, "int8": args.out.stat().st_size},
    }
    text = json.dumps(report, indent=2)
    if args.report:
        args.report.write_text(text + "\n")
    print(text)
    return report


if __name__ == "__main__":
    main()
