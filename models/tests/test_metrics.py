"""Metrics: hand-checked cases and the fixture shared with the Rust core."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ceusp.metrics import aggregate, average_precision, evaluate_query, haversine_m, sdm_at_k

FIXTURE = Path(__file__).resolve().parents[2] / "host-tests" / "fixtures" / "metrics.json"


def test_average_precision_by_hand() -> None:
    # good items at ranks 1 and 3: (0 + 1/2)/2 * 1/2 + (1/3 + 2/4)/2 * 1/2
    ap, first = average_precision([3, 0, 1, 2], good=[0, 2])
    assert first == 1
    assert ap == pytest.approx(0.125 + (1 / 3 + 0.5) / 4)
    ap, first = average_precision([3, 0, 1, 2], good=[0, 2], junk=[3])
    assert first == 0 and ap == pytest.approx(0.5 + (0.5 + 2 / 3) / 4)
    assert average_precision([0, 1], good=[]) == (0.0, None)


def test_sdm_and_distance() -> None:
    q = [120.0, 30.0]
    assert sdm_at_k(q, np.array([q, [121.0, 31.0]]), 1) == 1.0
    d = 0.0001
    got = sdm_at_k(q, np.array([[120.0, 30.0 + d], q, q]), 3)
    assert got == pytest.approx((3 * math.exp(-5000 * d) + 2 + 1) / 6)
    assert float(haversine_m(np.array([0.0, 0.0]), np.array([0.0, 1.0]))) == pytest.approx(6371008.8 * math.pi / 180)


def test_fixture_shared_with_rust() -> None:
    if not FIXTURE.is_file():
        pytest.skip(f"shared fixture {FIXTURE} is not in this checkout yet")
    fixture = json.loads(FIXTURE.read_text())
    results = []
    for case in fixture["cases"]:
        gallery = np.array(case["gallery"], dtype=np.float64)
        r = evaluate_query(case["ranking"], case["good"], case["junk"], case["query"], gallery)
        exp = case["expected"]
        assert r.ap == pytest.approx(exp["ap"], abs=1e-9), case["name"]
        assert r.first_good_rank == exp["first_good_rank"], case["name"]
        for k, v in exp["sdm"].items():
            assert r.sdm[int(k)] == pytest.approx(v, abs=1e-9), (case["name"], k)
        assert r.top1_error_m == pytest.approx(exp["top1_error_m"], rel=1e-9, abs=1e-6), case["name"]
        results.append(r)
    agg = aggregate(results, gallery_size=len(fixture["cases"][0]["gallery"]))
    want = fixture["aggregate"]
    assert agg["queries"] == want["queries"]
    for k, v in want["recall"].items():
        assert agg["recall"][k] == pytest.approx(v, abs=1e-9), k
    assert agg["ap"] == pytest.approx(want["ap"], abs=1e-9)
    for k, v in want["sdm"].items():
        assert agg["sdm"][k] == pytest.approx(v, abs=1e-9), k


@pytest.mark.parametrize("gallery,last_counted", [(1206, 12), (1250, 12), (1350, 14), (40, 0)])
def test_recall_top1pct_is_denseuav_cmc_index(gallery: int, last_counted: int) -> None:
    """CMC[round(0.01 * gallery)] (0-based): the same cases as the Rust core's test."""
    from ceusp.metrics import QueryResult

    results = [QueryResult(1.0, rank, {}, None) for rank in (last_counted, last_counted + 1)]
    assert aggregate(results, gallery)["recall_top1pct"] == 0.5
