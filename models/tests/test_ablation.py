"""Ablation switches: what each builds, how configs record them, and that old models still load as they were."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ceusp.card import architecture
from ceusp.evaluate import load_checkpoint_model
from ceusp.model import CACI, CEUSP, RubiksCubeAttention, SpatialGate, build_model
from ceusp.train import build_parser, model_from_args, resolve

BUNDLED = Path(__file__).resolve().parents[1] / "bundled"


def _model(**kwargs) -> CEUSP:
    torch.manual_seed(0)
    return CEUSP(4, "convnext_atto", 64, **kwargs).eval()


def _head_inputs(model: CEUSP, x: torch.Tensor) -> list[torch.Tensor]:
    seen = []
    hooks = [h.fc.register_forward_hook(lambda _m, args, _out: seen.append(args[0])) for h in model.heads]
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    return seen


@pytest.mark.parametrize("orders", [("CHW",), ("HWC", "CWH"), ("CHW", "HWC", "WCH", "CWH")])
def test_permutations_set_the_heads_and_the_descriptor(orders) -> None:
    model = _model(permutations=orders)
    assert model.rca.orders == orders and model.num_heads == 1 + len(orders) == len(model.heads)
    with torch.no_grad():
        d = model(torch.rand(2, 3, 64, 64))
    assert d.shape == (2, 512 * (1 + len(orders))) == (2, model.descriptor_dim)
    with pytest.raises(ValueError, match="permutations"):
        _model(permutations=("CHW", "CHW"))
    with pytest.raises(ValueError, match="permutations"):
        _model(permutations=())


def test_no_caci_keeps_rotations_with_the_bare_spatial_gate() -> None:
    model = _model(caci="none")
    assert all(isinstance(b, SpatialGate) for b in model.rca.branches) and len(model.rca.branches) == 4
    assert not any("channel_mlp" in k or "cross_channel" in k for k in model.state_dict())
    x = torch.randn(2, 6, 3, 5)
    gate = model.rca.branches[1]
    with torch.no_grad():
        pooled = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        torch.testing.assert_close(gate(x), torch.sigmoid(gate.spatial_bn(gate.spatial.conv(pooled))))


def test_no_rca_is_one_caci_in_the_maps_own_order() -> None:
    model = _model(rca=False)
    assert model.rca.orders == ("CHW",) and isinstance(model.rca.branches[0], CACI)
    x = torch.rand(2, 3, 64, 64)
    inputs = _head_inputs(model, x)
    with torch.no_grad():
        f = model.features(x)
        fused = model.rca.branches[0](f) * f
    assert len(inputs) == 5
    for seen in inputs:  # no branches: every head sees GAP(f'), f' = S * f
        torch.testing.assert_close(seen, fused.mean(dim=(2, 3)))
    bare = _model(rca=False, caci="none")  # neither module: no attention at all
    assert bare.rca is None
    with torch.no_grad():
        f = bare.features(x)
    for seen in _head_inputs(bare, x):
        torch.testing.assert_close(seen, f.mean(dim=(2, 3)))


def test_head0_can_see_the_backbone() -> None:
    model = _model(head0="backbone")
    x = torch.rand(2, 3, 64, 64)
    inputs = _head_inputs(model, x)
    with torch.no_grad():
        f = model.features(x)
        _, branches = model.rca(f)
        metric = model.forward_train(x).metric_feature  # eval mode: same BN statistics as above
    torch.testing.assert_close(inputs[0], f.mean(dim=(2, 3)))
    torch.testing.assert_close(inputs[1], branches[0].mean(dim=(2, 3)))
    torch.testing.assert_close(metric, sum(branches).mean(dim=(2, 3)))  # the triplet feature stays GAP(f')


@pytest.mark.parametrize("share,square,counts", [
    ("none", True, (4, 4, 4)),
    ("spatial", True, (1, 4, 4)),
    ("spatial+1x1", True, (1, 2, 4)),  # CHW/CWH share d0 = C; HWC/WCH d0 = H = W
    ("all", True, (1, 2, 2)),
    ("all", False, (1, 3, 3)),  # H != W: HWC and WCH keep their own
])
def test_sharing_switch(share: str, square: bool, counts: tuple[int, int, int]) -> None:
    rca = RubiksCubeAttention(8, 4, 4 if square else 3, share=share)
    distinct = lambda get: len({id(get(b)) for b in rca.branches})  # noqa: E731
    got = (distinct(lambda b: b.spatial), distinct(lambda b: b.cross_channel[0]), distinct(lambda b: b.channel_mlp))
    assert got == counts
    assert distinct(lambda b: b.spatial_bn) == 4 and distinct(lambda b: b.cross_channel[1]) == 4  # BN per branch
    if counts[1] < 4:  # a shared layer is one parameter: a step on it moves every branch that uses it
        assert rca.branches[0].cross_channel[0].weight is rca.branches[3].cross_channel[0].weight


def test_defaults_are_the_papers_model() -> None:
    model = _model()
    assert (model.caci, model.share, model.use_rca, model.head0) == ("paper", "spatial", True, "fused")
    assert model.permutations == ("CHW", "HWC", "WCH", "CWH") and model.descriptor_dim == 2560
    a = resolve(build_parser().parse_args(["--data", "d", "--out", "o"]))
    assert (a.caci, a.share, a.rca, a.head0, a.permutations) == ("paper", "spatial", True, "fused", model.permutations)


def test_cli_switches_parse() -> None:
    parse = lambda *extra: build_parser().parse_args(["--data", "d", "--out", "o", *extra])  # noqa: E731
    a = parse("--no-caci", "--no-rca", "--share", "all", "--head0", "backbone", "--permutations", "hwc,CWH")
    assert (a.caci, a.rca, a.share, a.head0, a.permutations) == ("none", False, "all", "backbone", ("HWC", "CWH"))
    assert parse("--caci", "spatial").caci == "spatial"
    for bad in (["--permutations", "CHW,XYZ"], ["--permutations", ","], ["--share", "some"]):
        with pytest.raises(SystemExit):
            parse(*bad)


def test_config_round_trip_and_legacy_configs() -> None:
    model = _model(caci="spatial", share="all", permutations=("WCH", "CHW"), head0="backbone")
    config = model.config()
    assert build_model(config).config() == config
    legacy = {"num_classes": 4, "backbone": "convnext_atto", "img_size": 64, "share_spatial": True}
    old = build_model(legacy)
    assert (old.caci, old.share, old.permutations, old.use_rca, old.head0) == (
        "spatial", "spatial", ("CHW", "HWC", "WCH", "CWH"), True, "fused")
    assert build_model({**legacy, "share_spatial": False}).share == "none"
    card = architecture(legacy)
    assert card["caci"] == "spatial" and card["caci_sharing"] == "spatial" and card["descriptor_dim"] == 2560
    card = architecture(config)
    assert card["caci"] == "spatial" and card["caci_sharing"] == "all" and card["heads"] == 3


def test_bundled_head_builds_its_recorded_variant_and_matches_its_onnx() -> None:
    """The bundled head loads the way ceusp.adapt / ceusp.export load it, as the CACI variant
    its config records (a config without the key is the legacy gate, tested above), and
    computes what its shipped ONNX file computes."""
    head = BUNDLED / "ceusp_edge.head.pt"
    if not head.is_file():
        pytest.skip(f"{head} is not in this checkout")
    recorded = torch.load(head, map_location="cpu", weights_only=False)["model_config"].get("caci", "spatial")
    model = load_checkpoint_model(head)
    assert (model.caci, model.descriptor_dim) == (recorded, 2560)
    for name in ("ceusp_edge_f32", "ceusp_edge_int8"):
        card = json.loads((BUNDLED / f"{name}.card.json").read_text())
        assert card["architecture"]["caci"] == model.caci
        assert f"CACI variant: `{model.caci}`." in (BUNDLED / f"{name}.md").read_text()
    from ceusp.evaluate import onnx_encoder

    x = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        want = model(x).numpy()
    encoder, size = onnx_encoder(BUNDLED / "ceusp_edge_f32.onnx")
    assert size == 224
    assert np.abs(encoder(x.numpy()) - want).max() < 1e-4


def test_any_timm_backbone_family() -> None:
    """--backbone takes timm names beyond ConvNeXt and EfficientNet-Lite: a random ResNet-18."""
    torch.manual_seed(0)
    model = CEUSP(3, "resnet18", 64).eval()
    assert model.feature_shape == (512, 2, 2)
    with torch.no_grad():
        assert model(torch.rand(2, 3, 64, 64)).shape == (2, 2560)


def test_train_options_build_and_record_the_switches() -> None:
    """What ``python -m ceusp.train`` builds from the switches, and what its config.json records."""
    args = resolve(build_parser().parse_args(
        ["--data", "d", "--out", "o", "--img-size", "64", "--backbone", "convnext_atto", "--caci", "spatial",
         "--share", "none", "--permutations", "CHW,WCH", "--head0", "backbone", "--no-rca"]))
    torch.manual_seed(0)
    model = model_from_args(args, 4)
    want = {"caci": "spatial", "share": "none", "permutations": ["CHW", "WCH"], "rca": False, "head0": "backbone"}
    assert {k: model.config()[k] for k in want} == want and model.descriptor_dim == 1536
    recorded = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()}  # as config.json
    assert {k: recorded[k] for k in want} == want


def test_ablation_study_trains_each_variant_once_and_reports_it_beside_the_paper(tiny_dataset, tmp_path) -> None:
    from ceusp import ablation

    argv = ["--data", str(tiny_dataset), "--eval", f"tiny={tiny_dataset}", "--out", str(tmp_path / "study"),
            "--only", "ceusp,no_caci", "--seeds", "0,1", "--epochs", "1", "--max-steps", "1", "--img-size", "64", "--batch-size", "4"]
    results = ablation.main(argv)
    assert [(r["variant"], r["seeds"]) for r in results] == [("ceusp", [0, 1]), ("no_caci", [0, 1])]
    runs = [(n, s) for s in (0, 1) for n in ("ceusp", "no_caci")]
    configs = [json.loads((tmp_path / "study" / f"seed{s}" / n / "config.json").read_text()) for n, s in runs]
    assert [(c["caci"], c["seed"]) for c in configs] == [("paper", 0), ("none", 0), ("paper", 1), ("none", 1)]
    assert all(c["epochs"] == 1 and c["img_size"] == 64 for c in configs)
    r1 = results[0]["splits"]["tiny"]
    assert r1["r1"] == pytest.approx(sum(r1["r1_seeds"]) / 2)
    md = (tmp_path / "study" / "ABLATION.md").read_text()
    assert "| w/o CACI | 88.42 | -1.03 |" in md
    assert "untrained ImageNet GAP" in md and "python -m ceusp.ablation --data" in md
    assert "Seed-to-seed noise" in md
    # Resuming: a variant with a result is scored from it, not trained again.
    stamp = (tmp_path / "study" / "seed0" / "ceusp" / "model.pt").stat().st_mtime_ns
    again = ablation.main(argv)
    assert again == results
    assert (tmp_path / "study" / "seed0" / "ceusp" / "model.pt").stat().st_mtime_ns == stamp
    with pytest.raises(SystemExit, match="unknown variants"):
        ablation.main([*argv[:-10], "--only", "no_such"])
