"""Losses, a few optimisation steps, and the train CLI end to end (with resume)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ceusp.data import ImageCache, augment, load_dataset
from ceusp.losses import ceusp_loss, hard_triplet_loss, symmetric_kl
from ceusp.model import CEUSP
from ceusp.train import batch_images, lr_factor, main, train_step


def test_triplet_loss_hard_mining() -> None:
    labels = torch.tensor([0, 1, 0, 1])
    good = torch.tensor([[1.0, 0], [0, 1.0], [1.0, 0.05], [0.05, 1.0]])
    assert hard_triplet_loss(good, labels, margin=0.3) == 0
    bad = torch.tensor([[1.0, 0], [0, 1.0], [0, 1.0], [1.0, 0]])  # positives orthogonal, negatives identical
    assert hard_triplet_loss(bad, labels, margin=0.3).item() == pytest.approx(1.0 + 0.3, abs=1e-6)


def test_symmetric_kl() -> None:
    a = torch.randn(3, 5)
    assert symmetric_kl(a, a).item() == pytest.approx(0.0, abs=1e-6)
    b = torch.randn(3, 5)
    pa, pb = a.softmax(1), b.softmax(1)
    want = ((pa * (pa / pb).log()).sum(1) + (pb * (pb / pa).log()).sum(1)).mean()
    assert symmetric_kl(a, b).item() == pytest.approx(want.item(), abs=1e-5)


def test_lr_schedule() -> None:
    f = lambda s: lr_factor(s, steps_per_epoch=10, warmup_epochs=1, milestones=(3, 5), gamma=0.1)  # noqa: E731
    assert f(0) == 0.1 and f(9) == 1.0 and f(29) == 1.0
    assert abs(f(30) - 0.1) < 1e-12 and abs(f(50) - 0.01) < 1e-12


def test_few_steps_reduce_loss(tiny_dataset) -> None:
    torch.manual_seed(0)
    dataset = load_dataset(tiny_dataset)
    paths = sorted({p for loc in dataset.train for p in loc.drone + loc.satellite})
    cache = ImageCache(paths, 64, progress=False)
    model = CEUSP(len(dataset.train), "convnext_atto", 64)
    opt = torch.optim.SGD(model.parameter_groups(0.003, 0.01), momentum=0.9, weight_decay=5e-4)
    classes = list(range(len(dataset.train)))
    images = batch_images(dataset, cache, classes, np.random.default_rng(0))
    labels = torch.tensor(classes)
    out = model.train().forward_train(images)
    parts = ceusp_loss(out, labels)
    assert all(torch.isfinite(v) for v in parts.values())
    losses = [train_step(model, opt, images, labels, bf16=False)["loss"] for _ in range(12)]
    assert np.mean(losses[-3:]) < 0.5 * losses[0], losses


def test_augment_keeps_shape_and_content() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.rand(6, 3, 32, 32)
    y = augment(x.clone(), pad=3, generator=g)
    assert y.shape == x.shape
    assert not torch.equal(x, y)
    flipped = augment(x.clone(), pad=0, generator=torch.Generator().manual_seed(1))
    for a, b in zip(flipped, x):  # no padding: each sample is itself or its mirror image
        assert torch.equal(a, b) or torch.equal(a, b.flip(-1))


def test_train_cli_with_resume(tiny_dataset, tmp_path) -> None:
    args = ["--data", str(tiny_dataset), "--out", str(tmp_path), "--img-size", "64", "--batch-size", "4",
            "--eval-every", "1", "--no-progress", "--bf16"]
    main([*args, "--epochs", "2"])
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2]
    assert {"loss", "ce", "triplet", "kl", "lr", "train_img_per_s", "eval"} <= set(log[0])
    assert set(log[1]["eval"]["sdm"]) == {"1", "3", "5"} and log[1]["eval"]["queries"] == 12
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["backbone"] == "convnext_atto" and config["milestones"] == [1, 2]
    main([*args, "--epochs", "3", "--resume"])
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2, 3]
    assert (tmp_path / "model.pt").is_file()


def test_presets_use_bf16_only_where_the_cpu_has_it(monkeypatch) -> None:
    from ceusp import train

    zen4 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 fma\n"
    avx2 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n"
    arm = "processor\t: 0\nFeatures\t: fp asimd asimddp bf16 i8mm\n"
    assert train.native_bf16(zen4) and train.native_bf16(arm) and not train.native_bf16(avx2)
    for has, amp in ((True, "bf16"), (False, "none")):
        monkeypatch.setattr(train, "native_bf16", lambda has=has: has)
        for preset in ("cpu", "edge"):
            a = train.resolve(train.build_parser().parse_args(["--data", "d", "--out", "o", "--preset", preset]))
            assert (a.bf16, a.amp) == (has, amp)
        forced = train.resolve(train.build_parser().parse_args(["--data", "d", "--out", "o", "--preset", "edge", "--bf16"]))
        assert forced.amp == "bf16"
