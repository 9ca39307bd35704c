"""Data-parallel training (torchrun, gloo): 2 processes compute what 1 does on the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ceusp.train import main as train_main

MODELS = Path(__file__).resolve().parents[1]
# Float reduction order differs (BN statistics from all-reduced sums, gathered triplet
# features, averaged gradients), nothing else. Dropout is off: each rank draws the masks
# of its own slice, which cannot match the single-process masks one for one. Measured:
# loss parts within 3.1e-7 (relative), weights within 2.4e-7 (absolute).
TOLERANCE = 1e-5


def _args(data: Path, out: Path, epochs: int) -> list[str]:
    # Every epoch-valued setting explicit, so a 1-epoch run and its 2-epoch resume share a schedule.
    return ["--data", str(data), "--out", str(out), "--img-size", "64", "--batch-size", "4", "--epochs", str(epochs),
            "--milestones", "5", "--dss-start", "1", "--fss-every", "1", "--max-steps", "2", "--no-bf16", "--dropout", "0",
            "--eval-every", "0", "--no-final-eval", "--no-progress", "--threads", "1"]


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch without distributed support")
def test_two_gloo_processes_match_one_and_resume_on_another_world_size(tiny_dataset, tmp_path) -> None:
    single, split = tmp_path / "single", tmp_path / "split"
    train_main(_args(tiny_dataset, single, 2))
    env = {**os.environ, "PYTHONPATH": str(MODELS), "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                          "-m", "ceusp.train", *_args(tiny_dataset, split, 1)], cwd=MODELS, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((split / "config.json").read_text())["world_size"] == 2
    train_main([*_args(tiny_dataset, split, 2), "--resume"])  # epoch 2 on one process
    a, b = _log(single), _log(split)
    assert [r["epoch"] for r in b] == [1, 2]
    for ra, rb in zip(a, b):  # epoch 1: two processes; epoch 2: one, resumed from their checkpoint
        for key in ("loss", "ce", "triplet", "kl"):
            assert rb[key] == pytest.approx(ra[key], rel=TOLERANCE, abs=TOLERANCE), (ra["epoch"], key)
    wa = torch.load(single / "model.pt", weights_only=False)["model"]
    wb = torch.load(split / "model.pt", weights_only=False)["model"]
    assert wa.keys() == wb.keys()
    for k in wa:
        if wa[k].is_floating_point():
            torch.testing.assert_close(wb[k], wa[k], rtol=TOLERANCE, atol=TOLERANCE, msg=k)
        else:
            assert torch.equal(wb[k], wa[k]), k
