"""The table-scan peer: FAISS exact inner-product search over the same-sized galleries
as ``cargo bench --bench table_scan`` (≈ 48 MiB of codes, one query, top-10, one thread).

    python benches/faiss_peer.py            # needs `pip install faiss-cpu` in the venv

Prints one line per configuration: ``IndexFlatIP`` (f32, 4 bytes per dimension) and
``IndexScalarQuantizer`` with ``QT_8bit`` (1 byte per dimension, the same code size as our
int8 table), entries/s and GiB/s of codes scanned, median of 30 searches after a warm-up.
"""

from __future__ import annotations

import time

import numpy as np

TABLE_BYTES = 48 << 20


def timed(index, q, runs: int = 30) -> float:
    index.search(q, 10)
    t = []
    for _ in range(runs):
        s = time.perf_counter()
        index.search(q, 10)
        t.append(time.perf_counter() - s)
    return float(np.median(t))


def main() -> None:
    import faiss

    faiss.omp_set_num_threads(1)
    rng = np.random.default_rng(0)
    print(f"faiss {faiss.__version__}, 1 thread, top-10 of one query")
    for dim in (2560, 512, 128, 64, 32):
        # As many entries as our int8 table holds in 48 MiB (code + 16-byte record header).
        n = TABLE_BYTES // (dim + 16)
        x = rng.uniform(-0.5, 0.5, (n, dim)).astype(np.float32)
        q = rng.uniform(-0.5, 0.5, (1, dim)).astype(np.float32)
        flat = faiss.IndexFlatIP(dim)
        flat.add(x)
        sq = faiss.IndexScalarQuantizer(dim, faiss.ScalarQuantizer.QT_8bit, faiss.METRIC_INNER_PRODUCT)
        sq.train(x)
        sq.add(x)
        for name, index, code in (("IndexFlatIP f32", flat, 4 * dim), ("IndexScalarQuantizer QT_8bit", sq, dim)):
            s = timed(index, q)
            print(f"d{dim} n{n} {name}: {n / s / 1e6:.2f} M entries/s, {n * code / s / 2**30:.2f} GiB/s of codes, {s * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
