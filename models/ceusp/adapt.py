"""Adapt a trained encoder to the user's area from its own satellite tiles, self-supervised.

    python -m ceusp.adapt --checkpoint models/bundled/ceusp_edge.head.pt --dataset DATA --out runs/adapt
    python -m ceusp.adapt --checkpoint ... --tiles tiles/ --coords tiles.csv --out runs/adapt

A user who builds a table has the tiles of the area, and needs no drone frames and no
labels for this. Each step takes a batch of tiles; each tile becomes a *pseudo drone
view* (perspective, rotation, scale/crop, colour/season, haze, blur, noise, JPEG), and
an InfoNCE loss pulls its descriptor towards the clean tile's (or, in a DenseUAV gallery,
another tile of the same location: another vintage or scale) and away from the other
tiles of the batch.

The backbone stays frozen, and the whole model stays in eval mode (BatchNorm statistics
and dropout fixed): letting BatchNorm see tile-only batches is what hurt the real-imagery
probe. RCA and the heads' bottlenecks learn. The clean tiles' backbone features are
computed once, so a step costs one backbone pass over the pseudo views.

Longer is not better, and on the sim's held-out style no step count helped (the
measurements and the stopping rule: models/README.md): ``--eval-data`` logs R@1 on a
labelled split every ``--eval-every`` steps, so choose there and keep the unadapted
model if R@1 does not rise. Writes to ``--out``: ``model.pt``,
``state.pt`` (for ``--resume``), ``log.jsonl``, ``config.json``, and with ``--export``
the f32 and int8 ONNX files.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from .backbones import sha256_file
from .data import ImageCache, ViewAugment, list_images, load_dataset, to_float_nchw
from .evaluate import evaluate_dataset, load_checkpoint_model, torch_encoder
from .model import CEUSP

DEFAULT_STEPS = 100


def read_tiles(args: argparse.Namespace) -> tuple[list[Path], list[int]]:
    """The tiles and their group (tiles of one group show the same place: positives)."""
    if args.dataset is not None:
        gallery = load_dataset(args.dataset).gallery
        if not gallery:
            raise ValueError(f"{args.dataset}: empty test/gallery_satellite")
        groups: dict[str, int] = {}
        return [p for p, _ in gallery], [groups.setdefault(g, len(groups)) for _, g in gallery]
    if args.tiles is None:
        raise ValueError("give --dataset or --tiles (with --coords)")
    if args.coords is not None:
        with open(args.coords, newline="", encoding="utf-8-sig") as f:
            rows = [r for r in csv.reader(f) if r and r[0].strip()]
        if rows and rows[0][0].strip().lower() == "file":
            rows = rows[1:]
        paths = [args.tiles / r[0].strip() for r in rows]
        missing = [p for p in paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"{len(missing)} tiles in {args.coords} are not files, e.g. {missing[0]}")
    else:
        paths = list_images(args.tiles)
    if not paths:
        raise ValueError(f"no tiles in {args.tiles}")
    return paths, list(range(len(paths)))


def scale_of(path: Path) -> str:
    """A DenseUAV tile's crop name without its vintage (``H80_old.tif`` -> ``H80``)."""
    return path.stem.removesuffix("_old")


def tiles_sha256(paths: list[Path]) -> str:
    """One digest over the tiles' names and bytes, in order (the card's record of the area)."""
    digest = hashlib.sha256()
    for p in paths:
        digest.update(p.name.encode() + b"\0" + hashlib.sha256(p.read_bytes()).digest())
    return digest.hexdigest()


def perspective(images: torch.Tensor, strength: float, generator: torch.Generator) -> torch.Tensor:
    """A random projective warp per image: corners moved by up to ``strength`` of the side
    (what a residual gimbal tilt and flat-ground rectification leave)."""
    n = len(images)
    if strength <= 0:
        return images
    corners = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    moved = corners + (torch.rand(n, 4, 2, generator=generator) * 2 - 1) * 2 * strength
    grids = []
    for i in range(n):
        h = _homography(corners, moved[i])
        s = images.shape[-1]
        lin = (torch.arange(s, dtype=torch.float32) + 0.5) / s * 2 - 1
        yy, xx = torch.meshgrid(lin, lin, indexing="ij")
        pts = torch.stack([xx, yy, torch.ones_like(xx)], -1) @ h.T
        grids.append(pts[..., :2] / pts[..., 2:].clamp(min=1e-6))
    return F.grid_sample(images, torch.stack(grids), mode="bilinear", padding_mode="zeros", align_corners=False)


def _homography(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """3x3 H with H·src_i ~ dst_i for four point pairs (DLT, h33 = 1)."""
    rows, rhs = [], []
    for (x, y), (u, v) in zip(src.tolist(), dst.tolist()):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        rhs += [u, v]
    h = torch.linalg.solve(torch.tensor(rows, dtype=torch.float64), torch.tensor(rhs, dtype=torch.float64))
    return torch.cat([h, torch.ones(1, dtype=torch.float64)]).view(3, 3).float()


def info_nce(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """Symmetric InfoNCE between matched rows of ``a`` and ``b`` (cosine / temperature)."""
    logits = F.normalize(a, dim=1) @ F.normalize(b, dim=1).T / temperature
    target = torch.arange(len(a))
    return (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target)) / 2


def _heads(descriptors: torch.Tensor, heads: int) -> torch.Tensor:
    """(N, heads·D) -> (N, heads, D), each head L2-normalised."""
    return F.normalize(descriptors.view(len(descriptors), heads, -1), dim=-1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, type=Path, help="model.pt / *.head.pt of a trained encoder")
    src = p.add_argument_group("tiles (one of)")
    src.add_argument("--dataset", type=Path, help="a DenseUAV-layout root: its test/gallery_satellite")
    src.add_argument("--tiles", type=Path, help="a folder of tiles (with --coords: the table's file,lat,lon CSV)")
    src.add_argument("--coords", type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    p.add_argument("--batch-size", type=int, default=32, help="tiles per step")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--temperature", type=float, default=0.1)
    p.add_argument("--anchor", type=float, default=0.0,
                   help="weight of a distillation term that keeps the clean tiles' descriptors where the "
                        "starting model put them (1 - cosine, per head); 0 turns it off")
    p.add_argument("--positives", choices=("any", "same-scale"), default="any",
                   help="DenseUAV galleries: a positive is any tile of the place, or only its other vintage")
    p.add_argument("--rotate-deg", type=float, default=15.0, help="pseudo-view rotation (180: any heading)")
    p.add_argument("--perspective", type=float, default=0.08, help="corner displacement, share of the side")
    p.add_argument("--strength", type=float, default=1.0, help="scales colour, haze, blur, noise, JPEG and erasing")
    p.add_argument("--eval-data", type=Path, help="a labelled DenseUAV-layout split: log its R@1 while adapting")
    p.add_argument("--eval-every", type=int, default=50)
    p.add_argument("--save-every", type=int, default=25, help="resume-state period, steps")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--export", action="store_true", help="write f32 + int8 ONNX and cards into --out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-progress", action="store_true")
    return p


def _augment(args: argparse.Namespace) -> ViewAugment:
    s = args.strength
    return ViewAugment(rotate_deg=args.rotate_deg, colour=0.3 * s, haze=0.25 * s, blur_p=min(1, 0.3 * s),
                       noise=0.03 * s, jpeg_p=min(1, 0.2 * s), erase_p=min(1, 0.2 * s))


def adapt(args: argparse.Namespace) -> Path:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    model = load_checkpoint_model(args.checkpoint)
    if not model.freeze_backbone:
        log("note: the checkpoint's backbone was not frozen in training; it is frozen here")
    for p in model.backbone.parameters():
        p.requires_grad_(False)
    paths, groups = read_tiles(args)
    by_group: dict[int, list[int]] = {}
    for i, g in enumerate(groups):
        by_group.setdefault(g, []).append(i)
    group_ids = sorted(by_group)
    if len(group_ids) < 2:
        raise ValueError("need tiles of at least two places")
    batch = min(args.batch_size, len(group_ids))
    cache = ImageCache(paths, model.img_size, args.out / "cache" / f"tiles_{model.img_size}.npy", not args.no_progress)
    model.eval()
    with torch.no_grad():
        clean = torch.cat([model.features(to_float_nchw(cache.array[s : s + 64])) for s in range(0, len(paths), 64)])
        # The starting model's per-head descriptors of the clean tiles: the anchor target.
        start_heads = _heads(model.embed(clean), len(model.heads)) if args.anchor > 0 else None
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(trainable, lr=args.lr, momentum=0.9, weight_decay=5e-4)
    views = _augment(args)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config.update(tiles=len(paths), places=len(group_ids), tiles_sha256=tiles_sha256(paths),
                  checkpoint_sha256=sha256_file(args.checkpoint),
                  stopping_rule=f"fixed step count ({args.steps}); choose it with --eval-data on a labelled split",
                  trainable_parameters=sum(p.numel() for p in trainable))
    state_path, start = args.out / "state.pt", 0
    if args.resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start = state["step"]
        log(f"resumed from {state_path} at step {start}")
    (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    rng = np.random.default_rng(args.seed)
    eval_set = load_dataset(args.eval_data) if args.eval_data else None

    def evaluate(step: int) -> None:
        if eval_set is None:
            return
        m = evaluate_dataset(torch_encoder(model), eval_set, model.img_size, args.out / "cache" / "eval", progress=False)
        record = {"step": step, "eval": m}
        with open(args.out / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        log(f"step {step}: eval R@1 {100 * m['recall']['1']:.2f}, AP {100 * m['ap']:.2f}")

    if start == 0:
        evaluate(0)
    bar = tqdm(range(start, args.steps), desc="adapt", unit="step", disable=args.no_progress, initial=start, total=args.steps)
    for step in bar:
        # Reproducible per step (so a resumed run draws what an uninterrupted one would).
        rng = np.random.default_rng((args.seed, step))
        generator = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
        places = rng.choice(len(group_ids), size=batch, replace=False)
        anchor_idx, positive_idx = [], []
        for place in places:
            members = by_group[group_ids[place]]
            anchor = members[rng.integers(len(members))]
            if args.positives == "same-scale":  # the other vintage of the same crop, or itself
                members = [m for m in members if scale_of(paths[m]) == scale_of(paths[anchor])]
            anchor_idx.append(anchor)
            positive_idx.append(members[rng.integers(len(members))])
        images = to_float_nchw(cache.array[anchor_idx])
        images = views.drone(perspective(images, args.perspective, generator), generator)
        model.eval()  # BatchNorm statistics and dropout stay fixed
        with torch.no_grad():
            anchor_features = model.features(images)
        positive = model.embed(clean[positive_idx])
        loss = info_nce(model.embed(anchor_features), positive, args.temperature)
        if start_heads is not None:
            kept = (_heads(positive, len(model.heads)) * start_heads[positive_idx]).sum(-1)  # cosine per head
            loss = loss + args.anchor * (1 - kept).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        value = float(loss.detach())
        bar.set_postfix(loss=f"{value:.3f}")
        done = step + 1
        with open(args.out / "log.jsonl", "a") as f:
            f.write(json.dumps({"step": done, "loss": round(value, 5)}) + "\n")
        if done % args.save_every == 0 or done == args.steps:
            torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": done},
                       state_path.with_suffix(".tmp"))
            os.replace(state_path.with_suffix(".tmp"), state_path)
        if args.eval_every and done % args.eval_every == 0:
            evaluate(done)
    out = args.out / "model.pt"
    source = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    torch.save({"model": model.state_dict(), "model_config": model.config(),
                "train_config": source.get("train_config"), "adaptation": config}, out.with_suffix(".tmp"))
    os.replace(out.with_suffix(".tmp"), out)
    if args.export:
        export_adapted(model, args, paths)
    return out


def export_adapted(model: CEUSP, args: argparse.Namespace, paths: list[Path]) -> None:
    """f32 and int8 ONNX of the adapted model; int8 calibrated on the tiles and their pseudo views."""
    from .export import export_onnx
    from .quantize import quantize

    f32 = export_onnx(model, args.out / "ceusp_adapted_f32.onnx")
    rng = np.random.default_rng(args.seed + 7)
    pick = rng.permutation(len(paths))[:128]
    cache = ImageCache([paths[i] for i in pick], model.img_size, progress=False)
    generator = torch.Generator().manual_seed(args.seed + 7)
    clean = to_float_nchw(cache.array)
    pseudo = _augment(args).drone(perspective(clean.clone(), args.perspective, generator), generator)
    calibration = (torch.cat([clean, pseudo]).clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
    quantize(f32, args.out / "ceusp_adapted_int8.onnx", calibration)


def main(argv: list[str] | None = None) -> Path:
    args = build_parser().parse_args(argv)
    if args.steps < 1 or args.batch_size < 2 or not math.isfinite(args.lr) or args.lr <= 0:
        raise SystemExit("--steps >= 1, --batch-size >= 2 and a finite --lr > 0 are required")
    start = time.perf_counter()
    out = adapt(args)
    print(f"wrote {out} in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
