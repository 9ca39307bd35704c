"""Area adaptation: pseudo drone views, InfoNCE, resume, export; and the strong augmentation."""

from __future__ import annotations

import json

import pytest
import torch

from ceusp.adapt import info_nce, main as adapt_main, perspective
from ceusp.data import ViewAugment
from ceusp.evaluate import load_checkpoint_model
from ceusp.train import main as train_main


@pytest.fixture(scope="module")
def edge_run(tiny_dataset, tmp_path_factory):
    """A frozen-ImageNet EfficientNet-Lite0 CEUSP trained for one short epoch at 64 px."""
    out = tmp_path_factory.mktemp("edge")
    train_main(["--data", str(tiny_dataset), "--out", str(out), "--preset", "edge", "--img-size", "64",
                "--epochs", "1", "--batch-size", "4", "--no-progress", "--no-final-eval"])
    return out


def test_edge_preset_trains_only_the_head(edge_run) -> None:
    config = json.loads((edge_run / "config.json").read_text())
    assert config["model"]["backbone"] == "efficientnet_lite0" and config["model"]["freeze_backbone"]
    assert config["model"]["backbone_weights"]["spec"] == "imagenet" and config["augment"] == "strong"
    assert (edge_run / "model.head.pt").stat().st_size < (edge_run / "model.pt").stat().st_size / 2


def test_strong_augment_is_seeded_and_bounded() -> None:
    x = torch.rand(6, 3, 48, 48)
    views = ViewAugment(rotate_deg=180)
    a = views.drone(x.clone(), torch.Generator().manual_seed(3))
    b = views.drone(x.clone(), torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.shape == x.shape and a.min() >= 0 and a.max() <= 1
    assert not torch.equal(a, x)
    s = views.satellite(x.clone(), torch.Generator().manual_seed(3))
    assert s.shape == x.shape and (s - x).abs().mean() < 0.2  # colour only: the layout stays
    # Identity perspective warp (strength 0) leaves the image alone.
    assert torch.equal(perspective(x, 0.0, torch.Generator()), x)


def test_info_nce_prefers_matched_pairs() -> None:
    a = torch.eye(4)
    assert info_nce(a, a, 0.1) < info_nce(a, a.roll(1, 0), 0.1)


def test_adapt_resumes_to_the_same_weights_and_exports(edge_run, tiny_dataset, tmp_path) -> None:
    base = ["--checkpoint", str(edge_run / "model.head.pt"), "--dataset", str(tiny_dataset), "--batch-size", "4",
            "--no-progress", "--save-every", "1", "--eval-every", "0"]
    adapt_main([*base, "--out", str(tmp_path / "straight"), "--steps", "4"])
    adapt_main([*base, "--out", str(tmp_path / "resumed"), "--steps", "2"])
    adapt_main([*base, "--out", str(tmp_path / "resumed"), "--steps", "4", "--resume", "--eval-data", str(tiny_dataset),
                "--export"])
    a = load_checkpoint_model(tmp_path / "straight" / "model.pt").state_dict()
    b = load_checkpoint_model(tmp_path / "resumed" / "model.pt").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    start = load_checkpoint_model(edge_run / "model.head.pt").state_dict()
    assert not torch.equal(a["heads.0.fc.weight"], start["heads.0.fc.weight"])
    assert all(torch.equal(a[k], start[k]) for k in a if k.startswith("backbone."))
    config = json.loads((tmp_path / "resumed" / "config.json").read_text())
    assert config["places"] == 12 and len(config["tiles_sha256"]) == 64
    assert (tmp_path / "resumed" / "ceusp_adapted_int8.onnx").is_file()
    steps = [json.loads(line)["step"] for line in (tmp_path / "resumed" / "log.jsonl").read_text().splitlines()]
    assert steps[:2] == [1, 2] and steps[-1] == 4


def test_adapt_refuses_bad_arguments(edge_run, tmp_path) -> None:
    with pytest.raises(SystemExit):
        adapt_main(["--checkpoint", str(edge_run / "model.head.pt"), "--tiles", str(tmp_path), "--out",
                    str(tmp_path / "o"), "--lr", "nan"])
    with pytest.raises(ValueError, match="no tiles"):
        adapt_main(["--checkpoint", str(edge_run / "model.head.pt"), "--tiles", str(tmp_path), "--out",
                    str(tmp_path / "o"), "--no-progress"])


def _tile_descriptors(checkpoint, tiny_dataset) -> torch.Tensor:
    from ceusp.data import ImageCache, load_dataset, to_float_nchw

    model = load_checkpoint_model(checkpoint).eval()
    paths = [p for p, _ in load_dataset(tiny_dataset).gallery][:16]
    images = to_float_nchw(ImageCache(paths, model.img_size, progress=False).array)
    with torch.no_grad():
        return model(images)


def test_adapt_anchor_holds_the_tile_descriptors(edge_run, tiny_dataset, tmp_path) -> None:
    base = ["--checkpoint", str(edge_run / "model.head.pt"), "--dataset", str(tiny_dataset), "--batch-size", "4",
            "--no-progress", "--eval-every", "0", "--steps", "6", "--lr", "0.05"]
    adapt_main([*base, "--out", str(tmp_path / "free")])
    adapt_main([*base, "--out", str(tmp_path / "anchored"), "--anchor", "50"])
    start = _tile_descriptors(edge_run / "model.head.pt", tiny_dataset)
    drift = {name: 1 - (_tile_descriptors(tmp_path / name / "model.pt", tiny_dataset) * start).sum(1).mean() / 5
             for name in ("free", "anchored")}
    assert drift["free"] > 0  # the adaptation moved the descriptors at all
    assert drift["anchored"] < drift["free"] / 2, drift
    assert json.loads((tmp_path / "anchored" / "config.json").read_text())["anchor"] == 50


def test_select_chooses_on_the_mean_of_several_splits(edge_run, tiny_dataset, tmp_path) -> None:
    import shutil

    from ceusp.select import main as select_main
    from conftest import write_denseuav

    other = write_denseuav(tmp_path / "other", seed=5)
    shutil.copy(edge_run / "model.head.pt", tmp_path / "epoch_001.head.pt")
    result = select_main(["--data", str(tiny_dataset), "--data", str(other), "--checkpoints", str(tmp_path),
                          "--out", str(tmp_path / "select.json")])
    row = result["rows"][1]
    per = [v["r1"] for v in row["splits"].values()]
    assert len(per) == 2 and row["r1"] == pytest.approx(sum(per) / 2)
    assert result["best"] == "epoch_001.head.pt" and " + " in result["data"]
    assert json.loads((tmp_path / "select.json").read_text())["best"] == "epoch_001.head.pt"
