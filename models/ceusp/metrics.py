"""Retrieval metrics with exactly DenseUAV's (and the Rust core's) definitions.

Per query, given the gallery ranking (best first), the good and junk gallery
indices and coordinates [lon, lat] in degrees:

* **first good rank**: 0-based rank of the first good item after junk items
  are removed from the ranking (None when the query has no good item).
  R@K = share of queries whose first good rank < K; queries without a good
  item are left out of all means (see :func:`aggregate`).
* **AP**: DenseUAV/University-1652's trapezoid ``compute_mAP``.
* **SDM@K**: ``sum_j w_j exp(-5000 d_j) / sum_j w_j`` over the top K of the
  raw ranking (junk not removed), ``w_j = (K - j) / K`` for 0-based j, and
  ``d_j`` the Euclidean distance in *degrees* between the [lon, lat] pairs.
* **top-1 error / MA@m**: haversine distance (R = 6371008.8 m) from the query
  to the raw top-1 gallery item; MA@m = share of queries within m metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6371008.8
SDM_SCALE = 5000.0


def haversine_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Great-circle distance in metres between [lon, lat] degree arrays (broadcasting)."""
    a, b = np.radians(np.asarray(a, dtype=np.float64)), np.radians(np.asarray(b, dtype=np.float64))
    dlon, dlat = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    h = np.sin(dlat / 2) ** 2 + np.cos(a[..., 1]) * np.cos(b[..., 1]) * np.sin(dlon / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def average_precision(
    ranking: Sequence[int], good: Sequence[int], junk: Sequence[int] = ()
) -> tuple[float, int | None]:
    """DenseUAV's AP and the 0-based first good rank after junk removal.

    Good items that are junk too, or absent from ``ranking``, do not count
    (``ngood`` is the number of good items found), as in the shared fixture.
    """
    junk_set, good_set = set(junk), set(good)
    kept = [g for g in ranking if g not in junk_set]
    rows_good = [r for r, g in enumerate(kept) if g in good_set]
    if not rows_good:
        return 0.0, None
    ngood = len(rows_good)
    ap = 0.0
    for i, r in enumerate(rows_good):
        precision = (i + 1) / (r + 1)
        old_precision = i / r if r != 0 else 1.0
        ap += (1.0 / ngood) * (old_precision + precision) / 2
    return ap, rows_good[0]


def sdm_at_k(query_lonlat: Sequence[float], ranked_lonlat: np.ndarray, k: int) -> float:
    """SDM@K of one query; ``ranked_lonlat`` holds the gallery [lon, lat] in rank order."""
    top = np.asarray(ranked_lonlat, dtype=np.float64)[:k]
    d = np.sqrt(((top - np.asarray(query_lonlat, dtype=np.float64)) ** 2).sum(axis=1))
    w = (k - np.arange(len(top))) / k
    return float((w * np.exp(-SDM_SCALE * d)).sum() / w.sum())


@dataclass
class QueryResult:
    """Everything the aggregate metrics need from one query."""

    ap: float
    first_good_rank: int | None
    sdm: dict[int, float]
    top1_error_m: float | None


def evaluate_query(
    ranking: Sequence[int],
    good: Sequence[int],
    junk: Sequence[int],
    query_lonlat: Sequence[float] | None,
    gallery_lonlat: np.ndarray | None,
    sdm_ks: Sequence[int] = (1, 3, 5),
) -> QueryResult:
    """Metrics of one query; the geographic ones are skipped without coordinates."""
    ap, first = average_precision(ranking, good, junk)
    if query_lonlat is None or gallery_lonlat is None:
        return QueryResult(ap, first, {}, None)
    ranked = np.asarray(gallery_lonlat)[np.asarray(ranking[: max(sdm_ks)])]
    sdm = {k: sdm_at_k(query_lonlat, ranked, k) for k in sdm_ks}
    top1 = float(haversine_m(np.asarray(query_lonlat), ranked[0]))
    return QueryResult(ap, first, sdm, top1)


def aggregate(
    results: Sequence[QueryResult],
    gallery_size: int,
    recall_ks: Sequence[int] = (1, 5, 10),
    ma_m: Sequence[float] = (5.0, 10.0, 20.0),
) -> dict:
    """Mean metrics over queries, as fractions in [0, 1].

    Queries without a good item are left out of every mean (University-1652's
    ``if CMC_tmp[0] == -1: continue``; the shared fixture does the same), and
    ``queries`` counts the ones kept. R@top1% follows DenseUAV:
    ``CMC[round(0.01 * gallery_size)]``, i.e. the first good rank is at most
    round(1 % of the gallery).
    """
    results = [r for r in results if r.first_good_rank is not None]
    n = len(results)
    firsts = [r.first_good_rank for r in results]

    def recall_le(rank: int) -> float:
        return sum(f <= rank for f in firsts) / n

    out: dict = {
        "queries": n,
        "gallery": gallery_size,
        "recall": {str(k): recall_le(k - 1) for k in recall_ks},
        "recall_top1pct": recall_le(round(0.01 * gallery_size)),
        "ap": sum(r.ap for r in results) / n,
    }
    if results and results[0].sdm:
        out["sdm"] = {str(k): sum(r.sdm[k] for r in results) / n for k in results[0].sdm}
        errors = np.array([r.top1_error_m for r in results])
        out["ma"] = {f"{m:g}": float((errors <= m).mean()) for m in ma_m}
        out["top1_error_m"] = {"mean": float(errors.mean()), "median": float(np.median(errors))}
    return out
