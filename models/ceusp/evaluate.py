"""Evaluate an encoder (PyTorch checkpoint or ONNX file) on a dataset's test split.

    python -m ceusp.evaluate --data DATA --onnx ceusp_f32.onnx --out metrics.json
    python -m ceusp.evaluate --data DATA --checkpoint runs/x/model.pt

Queries and gallery are encoded from the RAM cache (the input contract of
``ceusp.data``), ranked by cosine similarity of the 2560-d descriptors (the
same order as the paper's Euclidean distance: every descriptor has norm
sqrt(5)), and scored with ``ceusp.metrics``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .data import CrossViewDataset, ImageCache, load_dataset, to_float_nchw
from .metrics import aggregate, evaluate_query
from .model import CEUSP

Encoder = Callable[[np.ndarray], np.ndarray]  # float32 NCHW in [0,1] -> (N, D)


def torch_encoder(model: CEUSP, bf16: bool = False) -> Encoder:
    """Eval-mode PyTorch encoder; bf16 autocast only where speed beats exactness (FSS)."""

    device = next(model.parameters()).device

    def encode(batch: np.ndarray) -> np.ndarray:
        model.eval()
        with torch.no_grad(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            return model(torch.from_numpy(batch).to(device)).float().cpu().numpy()

    return encode


def onnx_session(path: str | Path, threads: int = 2):
    """An onnxruntime CPU session with a fixed thread count (the machine is shared)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def onnx_encoder(path: str | Path, threads: int = 2) -> tuple[Encoder, int]:
    """Encoder over an exported ONNX file, and the square input size it expects."""
    session = onnx_session(path, threads)
    meta = session.get_inputs()[0]
    size = int(meta.shape[-1])

    def encode(batch: np.ndarray) -> np.ndarray:
        return session.run(None, {meta.name: batch})[0]

    return encode, size


def encode_array(
    encoder: Encoder, images: np.ndarray, batch_size: int = 64, desc: str = "encode", progress: bool = True
) -> np.ndarray:
    """Encode (N, S, S, 3) uint8 images in batches -> (N, D) float32."""
    out = []
    for s in tqdm(range(0, len(images), batch_size), desc=desc, unit="batch", leave=False, disable=not progress):
        out.append(encoder(to_float_nchw(images[s : s + batch_size]).numpy()))
    return np.concatenate(out).astype(np.float32)


def retrieval_metrics(
    query: np.ndarray,
    gallery: np.ndarray,
    query_ids: list[str],
    gallery_ids: list[str],
    gps: dict[str, tuple[float, float]],
) -> dict:
    """Rank the gallery for every query by cosine similarity and aggregate the metrics."""
    q = query / np.linalg.norm(query, axis=1, keepdims=True)
    g = gallery / np.linalg.norm(gallery, axis=1, keepdims=True)
    gallery_ids_arr = np.array(gallery_ids)
    has_gps = bool(gps) and all(i in gps for i in query_ids + gallery_ids)
    gallery_lonlat = np.array([gps[i] for i in gallery_ids]) if has_gps else None
    results = []
    for s in range(0, len(q), 256):
        sims = q[s : s + 256] @ g.T
        for row, qi in zip(sims, range(s, s + 256)):
            ranking = np.argsort(-row, kind="stable")
            good = np.flatnonzero(gallery_ids_arr == query_ids[qi])
            results.append(
                evaluate_query(ranking, good, (), gps[query_ids[qi]] if has_gps else None, gallery_lonlat)
            )
    return aggregate(results, len(gallery_ids))


def evaluate_dataset(
    encoder: Encoder,
    dataset: CrossViewDataset,
    size: int,
    cache_dir: Path | None = None,
    batch_size: int = 64,
    progress: bool = True,
) -> dict:
    """Encode the test split (query + gallery) and return its metrics plus timing."""
    if not dataset.query or not dataset.gallery:
        raise ValueError(f"{dataset.root}: the test split needs query and gallery images")
    start = time.perf_counter()
    q_paths, q_ids = zip(*dataset.query)
    g_paths, g_ids = zip(*dataset.gallery)
    q_cache = ImageCache(list(q_paths), size, cache_dir / f"query_{size}.npy" if cache_dir else None, progress)
    g_cache = ImageCache(list(g_paths), size, cache_dir / f"gallery_{size}.npy" if cache_dir else None, progress)
    q = encode_array(encoder, q_cache.array, batch_size, "query", progress)
    g = encode_array(encoder, g_cache.array, batch_size, "gallery", progress)
    metrics = retrieval_metrics(q, g, list(q_ids), list(g_ids), dataset.gps)
    metrics["seconds"] = round(time.perf_counter() - start, 1)
    return metrics


def headline(metrics: dict) -> dict:
    """R@1, AP and SDM@1 (fractions) of ``evaluate_dataset``'s metrics: what tables report."""
    return {"r1": metrics["recall"]["1"], "ap": metrics["ap"], "sdm1": metrics["sdm"].get("1")}


def load_checkpoint_model(path: str | Path) -> CEUSP:
    """Rebuild a CEUSP model from a ``model.pt``/``last.pt`` written by ``ceusp.train``."""
    from .model import build_model

    state = torch.load(path, map_location="cpu", weights_only=False)
    config = state["model_config"]
    head_only = state.get("head_only", False)
    if head_only:  # a *.head.pt: the frozen backbone's weights come from their recorded origin
        config = {**config, "pretrained": config["backbone_weights"]["spec"]}
    model = build_model(config)
    if head_only and model.weights_origin.sha256 != config["backbone_weights"]["sha256"]:
        raise ValueError(f"{path}: the backbone weights at {config['pretrained']} are not the ones it was trained on "
                         f"(sha256 {model.weights_origin.sha256} vs {config['backbone_weights']['sha256']})")
    missing, unexpected = model.load_state_dict(state["model"], strict=not head_only)
    if head_only:
        stray = [k for k in missing if not k.startswith("backbone.") and ".classifier." not in k]
        if stray or unexpected:
            raise ValueError(f"{path} does not fit the model: missing {stray[:5]}, unexpected {unexpected[:5]}")
    return model.eval()


def save_head_checkpoint(model: CEUSP, path: str | Path) -> Path:
    """The weights a frozen pretrained backbone does not already hold (RCA, the heads'
    bottlenecks; no classifiers): what ``ceusp.adapt`` needs to start from a bundled model."""
    if not model.freeze_backbone or model.weights_origin.source == "random":
        raise ValueError("a head checkpoint needs a frozen, pretrained backbone")
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("backbone.") and ".classifier." not in k}
    path = Path(path)
    torch.save({"model": state, "model_config": model.config(), "head_only": True}, path)
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, type=Path)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--onnx", type=Path)
    source.add_argument("--checkpoint", type=Path)
    parser.add_argument("--direction", default="drone2sat", choices=["drone2sat", "sat2drone"])
    parser.add_argument("--cache-dir", type=Path, help="keep the resized test images as .npy here")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, help="write the metrics JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    dataset = load_dataset(args.data, args.direction)
    if args.onnx:
        encoder, size = onnx_encoder(args.onnx, args.threads)
    else:
        model = load_checkpoint_model(args.checkpoint)
        encoder, size = torch_encoder(model), model.img_size
    metrics = evaluate_dataset(encoder, dataset, size, args.cache_dir)
    text = json.dumps(metrics, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return metrics


if __name__ == "__main__":
    main()
