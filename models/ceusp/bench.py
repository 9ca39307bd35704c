"""Encoder latency under onnxruntime, the peer of ``ceusp bench-encoder`` (tract).

    python -m ceusp.bench --onnx M.onnx --image bench.png --threads 1 --runs 30
    python -m ceusp.bench --make-convnext-t DIR      # a ConvNeXt-T CEUSP at 256², f32 + int8

Both sides time the same thing on the same input: one preprocessed image (``--image``,
already S x S, so no resize) through the graph, ``--runs`` timed runs after 3 warm-ups,
one JSON line with the median and the 10th/90th percentiles in milliseconds.
``benches/encoder.sh`` runs the whole series and writes ``benches/ENCODER.md``.

``--make-convnext-t`` writes the paper's backbone (random weights: speed does not depend
on them) exported like the bundled model, and its int8 version by the same recipe
(``ceusp.quantize``), calibrated on 32 images of structured noise.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def make_convnext_t(out: Path, size: int = 256, seed: int = 0) -> tuple[Path, Path]:
    import torch

    from .export import export_onnx
    from .model import CEUSP
    from .quantize import quantize

    torch.manual_seed(seed)
    model = CEUSP(num_classes=16, backbone="convnext_tiny", img_size=size).eval()
    f32 = export_onnx(model, out / f"ceusp_convnext_t_{size}_f32.onnx")
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size]
    calib = []
    for _ in range(32):
        base = np.stack([x * rng.uniform(0.5, 1.5), y * rng.uniform(0.5, 1.5), (x + y) % 97], axis=2)
        calib.append(np.clip(base + rng.normal(0, 30, base.shape), 0, 255).astype(np.uint8))
    int8 = quantize(f32, out / f"ceusp_convnext_t_{size}_int8.onnx", np.stack(calib))
    return f32, int8


def bench(onnx_path: Path, image: Path, threads: int, runs: int) -> dict:
    import onnxruntime as ort
    from PIL import Image

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    size = int(inp.shape[2])
    with Image.open(image) as img:
        rgb = np.asarray(img.convert("RGB"))
    if rgb.shape[:2] != (size, size):
        raise SystemExit(f"{image}: {rgb.shape[1]}x{rgb.shape[0]}, the model wants {size}x{size}")
    tensor = (rgb.transpose(2, 0, 1)[None].astype(np.float32) / 255.0).copy()
    for _ in range(3):
        session.run(None, {inp.name: tensor})
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        session.run(None, {inp.name: tensor})
        times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    pick = lambda q: times[min(len(times) - 1, round(q * (len(times) - 1)))]  # noqa: E731
    return {
        "runtime": "onnxruntime " + ort.__version__,
        "model": str(onnx_path),
        "threads": threads,
        "runs": runs,
        "median_ms": pick(0.5),
        "p10_ms": pick(0.1),
        "p90_ms": pick(0.9),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--onnx", type=Path)
    parser.add_argument("--image", type=Path, help="an S x S image (the model's input size)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--make-convnext-t", type=Path, metavar="DIR")
    args = parser.parse_args(argv)
    if args.make_convnext_t:
        f32, int8 = make_convnext_t(args.make_convnext_t)
        print(f"wrote {f32} and {int8}")
    if args.onnx:
        if not args.image:
            parser.error("--onnx needs --image")
        print(json.dumps(bench(args.onnx, args.image, args.threads, args.runs)))


if __name__ == "__main__":
    main()
