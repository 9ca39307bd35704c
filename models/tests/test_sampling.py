"""DSS: batch composition follows the schedule; neighbour tables are right."""

from __future__ import annotations

import numpy as np
import pytest

from ceusp.metrics import haversine_m
from ceusp.sampling import DSSConfig, DynamicSampler, geographic_neighbours

N = 200


@pytest.fixture()
def sampler() -> DynamicSampler:
    rng = np.random.default_rng(1)
    lonlat = np.stack([120.0 + rng.random(N) * 0.02, 30.0 + rng.random(N) * 0.02], axis=1)
    s = DynamicSampler(N, lonlat, DSSConfig(batch_size=32, start_epoch=20, fss_every=6, neighbours=16), seed=3)
    s.set_features(rng.normal(size=(N, 24)), rng.normal(size=(N, 24)))
    return s


@pytest.mark.parametrize("epoch,expected", [(0, {"gds": 16, "fss": 8, "rs": 8}), (19, {"gds": 16, "fss": 8, "rs": 8}),
                                            (20, {"gds": 8, "fss": 16, "rs": 8}), (57, {"gds": 8, "fss": 16, "rs": 8})])
def test_batch_composition_follows_schedule(sampler: DynamicSampler, epoch: int, expected: dict) -> None:
    batches = sampler.epoch_batches(epoch)
    assert len(batches) == -(-N // 32)
    seen = set()
    for batch in batches:
        assert len(batch.classes) == 32 == len(set(batch.classes))
        assert {s: batch.sources.count(s) for s in ("gds", "fss", "rs")} == expected
        for i, (c, source) in enumerate(zip(batch.classes, batch.sources)):
            if source != "rs":  # a neighbour of something already in the batch, in that source's table
                table = sampler.gds if source == "gds" else sampler.fss
                assert any(c in table[a] for a in batch.classes[:i])
        seen.update(batch.classes)
    assert len(seen) >= 0.95 * N  # unused neighbours are preferred, so nearly all locations appear


def test_epochs_differ_and_repeat(sampler: DynamicSampler) -> None:
    assert sampler.epoch_batches(1)[0].classes != sampler.epoch_batches(2)[0].classes
    assert sampler.epoch_batches(1)[0].classes == sampler.epoch_batches(1)[0].classes


def test_fss_refresh_period() -> None:
    s = DynamicSampler(40, None, DSSConfig(batch_size=8, fss_every=6), seed=0)
    assert s.needs_features(0)
    s.set_features(np.eye(40), np.eye(40))
    assert [e for e in range(1, 20) if s.needs_features(e)] == [6, 12, 18]


def test_missing_sources_fall_back_to_random() -> None:
    s = DynamicSampler(40, None, DSSConfig(batch_size=8), seed=0)  # no GPS, no features yet
    for batch in s.epoch_batches(0):
        assert batch.sources == ["rs"] * 8


def test_geographic_neighbours_are_nearest_first() -> None:
    rng = np.random.default_rng(0)
    lonlat = np.stack([120 + rng.random(50) * 0.01, 30 + rng.random(50) * 0.01], axis=1)
    table = geographic_neighbours(lonlat, 5, chunk=7)
    for i in (0, 13, 49):
        d = haversine_m(lonlat[i], lonlat)
        d[i] = np.inf
        assert list(table[i]) == list(np.argsort(d)[:5])
