"""Dynamic Sampling Strategy (DSS): which locations share a training batch.

Each batch holds ``batch_size`` distinct locations (one drone + one satellite
image each), so every other location in the batch is a negative; DSS makes
those negatives hard. A batch is filled from three sources:

* **RS** random: locations not yet used this epoch, in a shuffled order.
  They come first and act as the *seeds* of the batch.
* **GDS** geographic: the nearest locations (haversine) to locations already
  in the batch.
* **FSS** feature similarity: for a location, the locations whose satellite
  descriptor is most similar to its drone descriptor (cross-view hard
  negatives, as in Sample4Geo). Recomputed every ``fss_every`` epochs from the
  current model (epoch 0 included, with the initial model).

The paper's split is 50/25/25 GDS/FSS/RS before ``start_epoch`` (20) and
50/25/25 FSS/GDS/RS from it on; ratios and epochs are options. Choices where
the paper is silent: neighbours are taken round-robin over the batch so each
seed gets its own small cluster of hard negatives; the larger quota is filled
first; neighbours not yet used this epoch are preferred, then any not in the
batch. An epoch has ceil(num_locations / batch_size) full batches; seeds are
drawn from locations not used yet, so nearly every location appears once per
epoch (a location whose whole neighbourhood was used early can be missed). A source that
cannot be used (no GPS, e.g. University-1652; FSS before features exist) hands
its quota to RS.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .metrics import haversine_m

SOURCES = ("gds", "fss", "rs")


@dataclass
class DSSConfig:
    """DSS options; ratios are (GDS, FSS, RS) shares of a batch."""

    batch_size: int = 32
    early: tuple[float, float, float] = (0.5, 0.25, 0.25)
    late: tuple[float, float, float] = (0.25, 0.5, 0.25)
    start_epoch: int = 20
    fss_every: int = 6
    neighbours: int = 64


@dataclass
class Batch:
    """Location indices of one batch and, per slot, the source that picked it."""

    classes: list[int]
    sources: list[str] = field(default_factory=list)


def quotas(ratios: tuple[float, float, float], batch_size: int) -> dict[str, int]:
    """Integer slots per source; rounding leftovers go to RS."""
    gds, fss = round(ratios[0] * batch_size), round(ratios[1] * batch_size)
    return {"gds": gds, "fss": fss, "rs": batch_size - gds - fss}


def nearest(distance_rows: np.ndarray, k: int, start: int) -> np.ndarray:
    """Indices of the k smallest entries per row, nearest first, excluding each row's own index."""
    rows = np.arange(len(distance_rows)) + start
    d = distance_rows.copy()
    d[np.arange(len(d)), rows] = np.inf
    k = min(k, d.shape[1] - 1)
    part = np.argpartition(d, k, axis=1)[:, :k]
    order = np.take_along_axis(d, part, axis=1).argsort(axis=1, kind="stable")
    return np.take_along_axis(part, order, axis=1)


def geographic_neighbours(lonlat: np.ndarray, k: int, chunk: int = 512) -> np.ndarray:
    """(N, k) nearest locations by haversine distance, computed in row chunks to bound memory."""
    out = []
    for s in range(0, len(lonlat), chunk):
        d = haversine_m(lonlat[s : s + chunk, None, :], lonlat[None, :, :])
        out.append(nearest(d, k, s))
    return np.concatenate(out)


def feature_neighbours(drone: np.ndarray, satellite: np.ndarray, k: int, chunk: int = 512) -> np.ndarray:
    """(N, k) locations whose satellite descriptor is closest (cosine) to each drone descriptor."""
    drone = drone / np.linalg.norm(drone, axis=1, keepdims=True)
    satellite = satellite / np.linalg.norm(satellite, axis=1, keepdims=True)
    out = []
    for s in range(0, len(drone), chunk):
        out.append(nearest(-(drone[s : s + chunk] @ satellite.T), k, s))
    return np.concatenate(out)


class DynamicSampler:
    """Builds each epoch's list of DSS batches; state is the FSS neighbour table."""

    def __init__(self, num_classes: int, lonlat: np.ndarray | None, config: DSSConfig, seed: int = 0) -> None:
        if config.batch_size > num_classes:
            raise ValueError(f"batch_size {config.batch_size} > number of locations {num_classes}")
        self.num_classes = num_classes
        self.config = config
        self.seed = seed
        self.gds = geographic_neighbours(lonlat, config.neighbours) if lonlat is not None else None
        self.fss: np.ndarray | None = None

    def ratios(self, epoch: int) -> tuple[float, float, float]:
        return self.config.early if epoch < self.config.start_epoch else self.config.late

    def needs_features(self, epoch: int) -> bool:
        """True when FSS is used this epoch and its neighbour table is due for a refresh."""
        return self.ratios(epoch)[1] > 0 and (self.fss is None or epoch % self.config.fss_every == 0)

    def set_features(self, drone: np.ndarray, satellite: np.ndarray) -> None:
        """Recompute FSS neighbours from per-location drone and satellite descriptors."""
        self.fss = feature_neighbours(drone, satellite, self.config.neighbours)

    def epoch_batches(self, epoch: int) -> list[Batch]:
        """The epoch's batches; deterministic in (seed, epoch, FSS table), so a resumed run repeats them."""
        rng = np.random.default_rng((self.seed, epoch))
        q = quotas(self.ratios(epoch), self.config.batch_size)
        tables = {"gds": self.gds, "fss": self.fss}
        for source, table in tables.items():
            if table is None:
                q["rs"] += q[source]
                q[source] = 0
        unused = list(rng.permutation(self.num_classes))
        used = np.zeros(self.num_classes, dtype=bool)
        batches = []
        for _ in range(math.ceil(self.num_classes / self.config.batch_size)):
            batch = Batch([], [])
            in_batch: set[int] = set()

            def add(c: int, source: str) -> None:
                batch.classes.append(int(c))
                batch.sources.append(source)
                in_batch.add(int(c))
                used[c] = True

            # Seeds: at least one, taken from RS's quota when it has one.
            seed_source = "rs" if q["rs"] > 0 else max(("gds", "fss"), key=lambda s: q[s])
            for _ in range(max(q["rs"], 1)):
                add(self._draw(unused, used, in_batch, rng), seed_source)
            remaining = dict(q)
            remaining[seed_source] -= max(q["rs"], 1)
            for source in sorted(("gds", "fss"), key=lambda s: -remaining[s]):
                self._fill_neighbours(batch, tables[source], remaining[source], source, used, in_batch, add, rng)
            batches.append(batch)
        return batches

    @staticmethod
    def _draw(unused: list[int], used: np.ndarray, in_batch: set[int], rng: np.random.Generator) -> int:
        """Next location not used this epoch; once all are used, a random one not in the batch."""
        while unused:
            c = unused.pop()
            if not used[c] and c not in in_batch:
                return c
        while True:
            c = int(rng.integers(len(used)))
            if c not in in_batch:
                return c

    def _fill_neighbours(
        self,
        batch: Batch,
        table: np.ndarray | None,
        count: int,
        source: str,
        used: np.ndarray,
        in_batch: set[int],
        add: Callable[[int, str], None],
        rng: np.random.Generator,
    ) -> None:
        """Add ``count`` neighbours of the batch's locations, round-robin over them."""
        cursor = 0
        while count > 0:
            anchors = list(batch.classes)
            anchor = anchors[cursor % len(anchors)]
            cursor += 1
            candidates = [int(c) for c in table[anchor] if int(c) not in in_batch]
            fresh = [c for c in candidates if not used[c]]
            if fresh or candidates:
                add((fresh or candidates)[0], source)
            else:  # the whole neighbour list is in the batch already
                add(self._draw([], used, in_batch, rng), source)
            count -= 1
