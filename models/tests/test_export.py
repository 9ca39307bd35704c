"""ONNX export matches PyTorch; the int8 model loads and runs; cards and evaluation work on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from ceusp import card, evaluate
from ceusp.data import ImageCache, load_dataset, to_float_nchw
from ceusp.export import export_onnx
from ceusp.quantize import (STANDARD_DOMAINS, calibration_images, compare, int8_nodes, quantize,
                            quantized_node_count)
from ceusp.train import main as train_main


@pytest.fixture(scope="module")
def run(tiny_dataset, tmp_path_factory) -> Path:
    """A briefly trained tiny model (BN statistics no longer at their defaults)."""
    out = tmp_path_factory.mktemp("run")
    train_main(["--data", str(tiny_dataset), "--out", str(out), "--img-size", "64", "--batch-size", "4",
                "--epochs", "1", "--eval-every", "0", "--no-final-eval", "--no-progress"])
    return out


@pytest.fixture(scope="module")
def f32(run) -> Path:
    return export_onnx(evaluate.load_checkpoint_model(run / "model.pt"), run / "ceusp_f32.onnx")


@pytest.fixture(scope="module")
def images(tiny_dataset) -> np.ndarray:
    dataset = load_dataset(tiny_dataset)
    return ImageCache([p for p, _ in dataset.query[:5]], 64, progress=False).array


def test_onnx_matches_pytorch(run, f32, images) -> None:
    model = evaluate.load_checkpoint_model(run / "model.pt")
    with torch.no_grad():
        want = model(to_float_nchw(images)).numpy()
    encoder, size = evaluate.onnx_encoder(f32)
    got = encoder(to_float_nchw(images).numpy())  # batch of 5: the batch axis is dynamic
    assert size == 64 and got.shape == (5, 2560)
    assert np.abs(got - want).max() < 1e-4
    proto = onnx.load(str(f32))
    assert proto.opset_import[0].version == 16
    assert not any(i.data_location == onnx.TensorProto.EXTERNAL for i in proto.graph.initializer)


def test_int8_loads_and_runs(tiny_dataset, run, f32, images) -> None:
    int8 = quantize(f32, run / "ceusp_int8.onnx", calibration_images(tiny_dataset, 64, 16))
    ops = quantized_node_count(int8)
    assert ops.get("QLinearConv", 0) >= 20  # every pointwise conv of ConvNeXt-atto + RCA
    assert {n.domain for n in onnx.load(str(int8)).graph.node} <= STANDARD_DOMAINS
    encoder, _ = evaluate.onnx_encoder(int8)
    out = encoder(to_float_nchw(images).numpy())
    assert out.shape == (5, 2560) and np.isfinite(out).all()
    cos = compare(f32, int8, images)
    assert cos["mean"] > 0.95, cos
    assert int8.stat().st_size < 0.6 * f32.stat().st_size


def test_percentile_calibration_narrows_the_ranges(tiny_dataset, run, f32) -> None:
    from onnx import numpy_helper

    images = calibration_images(tiny_dataset, 64, 16)

    def activation_scales(path):
        model = onnx.load(str(path))
        inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
        return {n.input[1]: float(inits[n.input[1]]) for n in model.graph.node if n.op_type == "QuantizeLinear"}

    wide = activation_scales(quantize(f32, run / "minmax.onnx", images, calibrate="minmax"))
    narrow = activation_scales(quantize(f32, run / "percentile.onnx", images, calibrate="percentile"))
    assert wide.keys() == narrow.keys() and wide
    # The 99.999th percentile lies inside [min, max]: no scale grows, and some shrink.
    assert all(narrow[k] <= wide[k] * (1 + 1e-6) for k in wide)
    assert any(narrow[k] < wide[k] * 0.999 for k in wide)
    with pytest.raises(ValueError, match="calibrator"):
        quantize(f32, run / "bad.onnx", images, calibrate="median")


def test_float_first_keeps_the_leading_pointwise_convs_float(tiny_dataset, run, f32) -> None:
    images = calibration_images(tiny_dataset, 64, 16)
    every = sum(quantized_node_count(quantize(f32, run / "ff0.onnx", images, float_first=0)).values())
    fewer = sum(quantized_node_count(quantize(f32, run / "ff3.onnx", images, float_first=3)).values())
    assert fewer == every - 3
    with pytest.raises(ValueError, match="float_first"):
        quantize(f32, run / "bad.onnx", images, float_first=-1)


def test_int8_depthwise_quantizes_the_depthwise_convs_fed_by_int8_ones(tiny_dataset, run, f32) -> None:
    images = calibration_images(tiny_dataset, 64, 16)
    model = onnx.load(str(f32))
    chosen = set(int8_nodes(model, 0, True))
    depthwise = [n.name for n in model.graph.node if n.op_type == "Conv" and n.name in chosen
                 and next(a.i for a in n.attribute if a.name == "group") > 1]
    # ConvNeXt's stem feeds the first depthwise conv: it stays float; the later ones are fed
    # by a quantized 1x1 conv (through the residual sum's quantizer).
    assert depthwise and len(depthwise) < sum(n.op_type == "Conv" and "conv_dw" in n.name for n in model.graph.node)
    assert set(int8_nodes(model, 0, False)) < chosen
    base = quantize(f32, run / "pw.onnx", images, recipe="efficientnet_lite", float_first=0, depthwise=False)
    # The EfficientNet-Lite recipe quantizes them by default.
    dw = quantize(f32, run / "dw.onnx", images, recipe="efficientnet_lite", float_first=0)
    added = quantized_node_count(dw)["QLinearConv"] - quantized_node_count(base)["QLinearConv"]
    assert added == len(depthwise)
    assert compare(f32, dw, images[:5])["mean"] > 0.9
    # Absorbing the ReLU6 into the activation range needs asymmetric activations.
    with pytest.raises(ValueError, match="asymmetric"):
        quantize(f32, run / "bad.onnx", images, recipe="convnext", depthwise=True)


def test_evaluate_cli_and_card(tiny_dataset, run, f32, tmp_path) -> None:
    metrics = evaluate.main(["--data", str(tiny_dataset), "--onnx", str(f32), "--out", str(tmp_path / "m.json")])
    assert metrics["queries"] == 12 and metrics["gallery"] == 72
    assert 0 <= metrics["recall"]["1"] <= metrics["recall"]["5"] <= metrics["recall"]["10"] <= 1
    out = card.main(["--model", str(f32), "--run", str(run), "--metrics", str(tmp_path / "m.json"),
                     "--command", "python -m ceusp.export ...", "--out", str(tmp_path / "f32.card.json")])
    c = json.loads(out.read_text())
    assert c["sha256"] == card.sha256(f32)
    assert c["input"]["shape"] == ["N", 3, 64, 64] and c["input"]["normalisation"]["in_graph"]
    assert c["training"]["seed"] == 0 and c["training"]["epochs_done"] == 1
    assert c["architecture"]["caci"] == "paper" and c["architecture"]["caci_sharing"] == "spatial"
    md = (tmp_path / "f32.md").read_text()
    assert "R@1" in md and "CACI variant: `paper`." in md


def test_card_takes_metrics_from_the_rust_eval() -> None:
    from ceusp.card import from_rust_eval

    run = {
        "dataset": "d",
        "configs": [
            {"name": "f32 model · f32 descriptors", "queries": 3, "gallery": 9,
             "recall": [[1, 0.5], [5, 0.75], [10, 1.0]], "recall_top1pct": 0.5, "ap": 0.4,
             "sdm": [[1, 0.6], [3, 0.5], [5, 0.4], [10, 0.3]], "ma": [[5.0, 0.5], [10.0, 0.5]],
             "mean_error_m": 10.0, "median_error_m": 0.0, "p95_error_m": 30.0, "per_height": []},
        ],
    }
    m = from_rust_eval(run, "f32 model · f32 descriptors")
    assert m["recall"] == {"1": 0.5, "5": 0.75, "10": 1.0}
    assert m["sdm"]["3"] == 0.5 and m["ma"]["10"] == 0.5 and m["ap"] == 0.4
    import pytest

    with pytest.raises(SystemExit):
        from_rust_eval(run, "no such configuration")
