"""Train CEUSP on a DenseUAV- or University-1652-layout dataset.

    python -m ceusp.train --data DATA --out runs/edge --preset cpu
    python -m ceusp.train --data DATA --out runs/edge --preset cpu --resume   # continue
    python -m ceusp.train --data DATA --out runs/paper --preset paper        # the paper's setup

Writes to ``--out``: ``last.pt`` (full state, for ``--resume``) each epoch,
``model.pt`` (weights + config) at the end, ``metrics.jsonl`` (one line per
epoch: losses, lr, throughput, DSS quotas and, every ``--eval-every`` epochs
and at the end, the test-split metrics) and ``config.json``.

An epoch is one pass over the training locations: ceil(N / batch) DSS
batches, each with one random drone and one random satellite image per
location (DenseUAV/MCCG's convention), so 2 x N images per epoch.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from . import distributed
from .data import CrossViewDataset, ImageCache, ViewAugment, augment, load_training_worlds, to_float_nchw
from .evaluate import encode_array, evaluate_dataset, save_head_checkpoint, torch_encoder
from .losses import ceusp_loss
from .model import CACI_VARIANTS, CEUSP, TrainOutput, HEAD0_INPUTS, PERMUTATIONS, SHARING, check_orders
from .sampling import DSSConfig, DynamicSampler, quotas

PAPER_EPOCHS = 120
# Epoch-valued settings are given for the paper's 120-epoch schedule and scale
# with --epochs unless set explicitly: 70/110 LR drops, DSS switch at 20, FSS every 6.
PAPER_MILESTONES = (70, 110)
PAPER_DSS_START = 20
PAPER_FSS_EVERY = 6

PRESETS: dict[str, dict] = {
    # The paper: ConvNeXt-T (ImageNet-pretrained there), 256^2, 120 epochs, fp32.
    "paper": {
        "backbone": "convnext_tiny",
        "img_size": 256,
        "epochs": 120,
        "lr_backbone": 0.003,
        "lr_rest": 0.01,
        "bf16": False,
        "channels_last": False,
        "warmup_epochs": 0,
        "eval_every": 10,
    },
    # This 2-core machine: ConvNeXt-atto at 160^2, the paper's learning rates
    # (a backbone lr of 0.01 made the CE + KL terms oscillate in short runs), a
    # one-epoch linear warm-up to steady the from-scratch start, and bf16
    # autocast: 1.25-1.6x faster than fp32 in step-by-step alternation on the
    # sim data, and no worse in accuracy on a 6-epoch fp32/bf16 pair (README).
    "cpu": {
        "backbone": "convnext_atto",
        "img_size": 160,
        "epochs": 60,
        "lr_backbone": 0.003,
        "lr_rest": 0.01,
        "bf16": "auto",
        "channels_last": False,
        "warmup_epochs": 1,
        "eval_every": 10,
    },
    # The edge model that has to work on real imagery: ImageNet EfficientNet-Lite0 (bundled
    # weights), frozen with its BatchNorm statistics, so the sim shapes only RCA and the
    # heads; strong drone-view augmentation. The paper's head learning rate.
    "edge": {
        "backbone": "efficientnet_lite0",
        "pretrained": "imagenet",
        "freeze_backbone": True,
        "img_size": 224,
        "epochs": 12,
        "lr_backbone": 0.0,
        "lr_rest": 0.01,
        "bf16": "auto",
        "channels_last": True,
        "warmup_epochs": 1,
        "eval_every": 0,
        "augment": "strong",
    },
}


def native_bf16(cpuinfo: str | None = None) -> bool:
    """Whether this CPU has bf16 dot-product instructions (AVX-512 BF16, AMX, Arm BF16).

    Without them PyTorch emulates bf16 autocast: the edge preset's step ran 8x slower
    than fp32 on an AVX2-only EPYC (7.2 vs 58 img/s), so "auto" picks fp32 there.
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    flags = " ".join(line.split(":", 1)[1] for line in cpuinfo.splitlines()
                     if line.lower().startswith(("flags", "features")) and ":" in line)
    return bool({"avx512_bf16", "amx_bf16", "bf16"} & set(flags.split()))


def scaled(paper_value: int, epochs: int) -> int:
    """An epoch count of the paper's 120-epoch schedule, scaled to ``epochs`` (at least 1)."""
    return max(1, round(paper_value * epochs / PAPER_EPOCHS))


def parse_ratios(text: str) -> tuple[float, float, float]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != 3 or abs(sum(values) - 1.0) > 1e-6 or min(values) < 0:
        raise argparse.ArgumentTypeError(f"want three shares GDS,FSS,RS summing to 1, got {text!r}")
    return values  # type: ignore[return-value]


def parse_permutations(text: str) -> tuple[str, ...]:
    orders = tuple(o.strip().upper() for o in text.split(",") if o.strip())
    try:
        check_orders(orders)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return orders


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, action="append",
                   help="dataset root (DenseUAV or University-1652 layout); repeat it to train on several worlds "
                        "(e.g. sim worlds in different styles) as one set")
    p.add_argument("--out", required=True, type=Path, help="run directory")
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--backbone", help="timm name (efficientnet_lite0, convnext_tiny, convnext_atto, resnet50, ...)")
    p.add_argument("--pretrained", "--checkpoint", dest="pretrained",
                   help="backbone weights: 'imagenet' (bundled, efficientnet_lite0) or a timm checkpoint path")
    p.add_argument("--freeze-backbone", action=argparse.BooleanOptionalAction,
                   help="no backbone gradients and frozen BatchNorm statistics (keeps the pretrained look)")
    p.add_argument("--augment", choices=("basic", "strong"),
                   help="basic: pad-crop + flip; strong: rotation/scale/colour/haze/blur/noise/JPEG/erasing on drone views")
    p.add_argument("--rotate-deg", type=float, default=15.0, help="strong augment: drone rotation range (180: any heading)")
    arch = p.add_argument_group("architecture: the paper's model by default, the rest are ablations (models/README.md)")
    arch.add_argument("--caci", choices=CACI_VARIANTS, default="paper",
                      help="paper: gate x*Mc*Ms; spatial: the pre-switch gate x*Ms; none: bare CBAM spatial gate")
    arch.add_argument("--no-caci", dest="caci", action="store_const", const="none",
                      help="= --caci none: RCA's rotations with the bare spatial gate, no channel attention or 1x1 path")
    arch.add_argument("--no-rca", dest="rca", action="store_false",
                      help="no rotations: one CACI on the map in its own CHW order (with --no-caci: no attention)")
    arch.add_argument("--share", choices=SHARING, default="spatial",
                      help="CACI layers shared across branches (1x1 and MLP only where d0 has the same size)")
    arch.add_argument("--head0", choices=HEAD0_INPUTS, default="fused",
                      help="head 0's input: GAP of the fused RCA output (paper) or of the backbone map")
    arch.add_argument("--permutations", type=parse_permutations, default=tuple(PERMUTATIONS),
                      help="RCA branches, a non-empty subset of CHW,HWC,WCH,CWH; heads = 1 + their number")
    p.add_argument("--dropout", type=float, default=0.5, help="heads' dropout before the class layer")
    p.add_argument("--img-size", type=int)
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int, default=32, help="locations per batch (2x images)")
    p.add_argument("--lr-backbone", type=float)
    p.add_argument("--lr-rest", type=float)
    p.add_argument("--momentum", type=float, default=0.9)
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--milestones", type=lambda s: tuple(int(v) for v in s.split(",")), help="default: 70,110 scaled")
    p.add_argument("--gamma", type=float, default=0.1)
    p.add_argument("--warmup-epochs", type=float)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, help="bf16 autocast for training")
    p.add_argument("--amp", choices=("none", "bf16", "fp16"),
                   help="autocast dtype (default: bf16 with --bf16, else none); fp16 uses a gradient scaler")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="under torchrun: one process per device, gloo on cpu, nccl on cuda")
    p.add_argument("--channels-last", action=argparse.BooleanOptionalAction, help="NHWC memory format for training")
    p.add_argument("--pad", type=int, help="pad-and-crop pixels (default 10 at 256 px, scaled)")
    p.add_argument("--margin", type=float, default=0.3, help="triplet margin")
    p.add_argument("--dss-early", type=parse_ratios, default=(0.5, 0.25, 0.25), help="GDS,FSS,RS before start")
    p.add_argument("--dss-late", type=parse_ratios, default=(0.25, 0.5, 0.25), help="GDS,FSS,RS from start on")
    p.add_argument("--dss-start", type=int, help="epoch of the DSS switch (default 20 scaled)")
    p.add_argument("--fss-every", type=int, help="FSS refresh period in epochs (default 6 scaled)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if it exists")
    p.add_argument("--eval-every", type=int, help="test-split evaluation period in epochs (0: only at the end)")
    p.add_argument("--final-eval", action=argparse.BooleanOptionalAction, default=True,
                   help="evaluate after the last epoch (--no-final-eval for benchmarks)")
    p.add_argument("--keep-epochs", action="store_true",
                   help="frozen pretrained backbone: keep every epoch's head checkpoint in OUT/epochs/")
    p.add_argument("--max-steps", type=int, help="stop each epoch after this many steps (smoke tests, benchmarks)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch threads (the build machine has 2 cores)")
    p.add_argument("--no-progress", action="store_true")
    return p


def resolve(args: argparse.Namespace) -> argparse.Namespace:
    """Fill unset options from the preset, then scale the epoch-valued ones."""
    for key, value in PRESETS[args.preset].items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    if args.milestones is None:
        args.milestones = tuple(scaled(m, args.epochs) for m in PAPER_MILESTONES)
    if args.dss_start is None:
        args.dss_start = scaled(PAPER_DSS_START, args.epochs)
    if args.fss_every is None:
        args.fss_every = scaled(PAPER_FSS_EVERY, args.epochs)
    if args.pad is None:
        args.pad = round(10 * args.img_size / 256)
    if args.bf16 == "auto":  # a preset's choice: bf16 where the hardware has it
        args.bf16 = args.device == "cuda" or native_bf16()
    if args.amp is None:
        args.amp = "bf16" if args.bf16 else "none"
    for key, default in (("pretrained", None), ("freeze_backbone", False), ("augment", "basic")):
        if getattr(args, key, None) is None:
            setattr(args, key, default)
    return args


def model_from_args(args: argparse.Namespace, num_classes: int) -> CEUSP:
    """The model the (resolved) options describe, ablation switches included."""
    return CEUSP(num_classes, args.backbone, args.img_size, args.pretrained, freeze_backbone=args.freeze_backbone,
                 dropout=args.dropout, caci=args.caci, share=args.share, permutations=args.permutations, rca=args.rca, head0=args.head0)


def lr_factor(step: int, steps_per_epoch: int, warmup_epochs: float, milestones: tuple[int, ...], gamma: float) -> float:
    """Linear warm-up over the first steps, then x gamma at each milestone epoch."""
    warmup_steps = warmup_epochs * steps_per_epoch
    warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    epoch = step // steps_per_epoch
    return warm * gamma ** sum(epoch >= m for m in milestones)


AMP_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def train_step(
    model: CEUSP, optimizer: torch.optim.Optimizer, images: torch.Tensor, labels: torch.Tensor, bf16: bool,
    margin: float = 0.3, *, amp: str | None = None, scaler: torch.amp.GradScaler | None = None,
    forward: torch.nn.Module | None = None, gather=None,
) -> dict[str, float]:
    """One SGD step on [drone..., satellite...] images; returns the loss parts.

    ``amp`` overrides ``bf16`` ("none", "bf16", "fp16"; fp16 with ``scaler``). In a
    data-parallel run ``forward`` is the DDP-wrapped :class:`distributed.TrainForward`
    and ``gather`` collects the triplet features of every rank.
    """
    model.train()
    dtype = AMP_DTYPES.get(amp if amp is not None else ("bf16" if bf16 else "none"))
    with torch.autocast(images.device.type, dtype=dtype or torch.bfloat16, enabled=dtype is not None):
        if forward is None:
            out = model.forward_train(images)
        else:
            logits, bottlenecks, metric = forward(images)
            out = TrainOutput(list(logits), list(bottlenecks), metric)
    losses = ceusp_loss(out, labels, margin, gather)
    optimizer.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(losses["loss"]).backward()
        scaler.step(optimizer)
        scaler.update()
    else:
        losses["loss"].backward()
        optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def location_features(
    model: CEUSP, dataset: CrossViewDataset, cache: ImageCache, bf16: bool, progress: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Per-location drone and satellite descriptors for FSS (middle drone image, first satellite image).

    Runs in the training precision: the result only orders neighbours.
    """
    encoder = torch_encoder(model, bf16=bf16)
    drone = cache.get([loc.drone[len(loc.drone) // 2] for loc in dataset.train])
    satellite = cache.get([loc.satellite[0] for loc in dataset.train])
    return (
        encode_array(encoder, drone, desc="fss drone", progress=progress),
        encode_array(encoder, satellite, desc="fss sat", progress=progress),
    )


def batch_images(
    dataset: CrossViewDataset, cache: ImageCache, classes: list[int], rng: np.random.Generator
) -> torch.Tensor:
    """Uint8 cache -> float [drone_0..drone_B-1, sat_0..sat_B-1], one random image per view."""
    locs = [dataset.train[c] for c in classes]
    drone = cache.get([loc.drone[rng.integers(len(loc.drone))] for loc in locs])
    satellite = cache.get([loc.satellite[rng.integers(len(loc.satellite))] for loc in locs])
    return to_float_nchw(np.concatenate([drone, satellite]))


def main(argv: list[str] | None = None) -> Path:
    args = resolve(build_parser().parse_args(argv))
    torch.set_num_threads(args.threads)
    ctx = distributed.init(args.device)
    if args.batch_size % ctx.world:
        raise SystemExit(f"--batch-size {args.batch_size} does not split over {ctx.world} processes")
    torch.manual_seed(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    log = (lambda msg: print(msg, file=sys.stderr, flush=True)) if ctx.main else (lambda msg: None)  # noqa: E731
    progress = not args.no_progress and ctx.main

    dataset = load_training_worlds(args.data)
    paths = sorted({p for loc in dataset.train for p in loc.drone + loc.satellite})
    cache_file = args.out / "cache" / f"train_{args.img_size}.npy"
    if not ctx.main:  # rank 0 writes the cache file, the others read it
        distributed.broadcast(None, ctx)
    cache = ImageCache(paths, args.img_size, cache_file, progress)
    if ctx.main:
        distributed.broadcast(None, ctx)
    model = model_from_args(args, len(dataset.train))
    if ctx.rank:  # same initial weights everywhere, but each rank its own dropout masks
        torch.manual_seed(args.seed + 1_000_003 * ctx.rank)
    if model.weights_origin.missing or model.weights_origin.unexpected:
        log(f"backbone weights {model.weights_origin.source}: missing {model.weights_origin.missing}, "
            f"unexpected {model.weights_origin.unexpected}")
    views = ViewAugment(rotate_deg=args.rotate_deg)
    memory_format = torch.channels_last if args.channels_last else torch.contiguous_format
    model = model.to(ctx.device, memory_format=memory_format)
    forward = gather = None
    if ctx.distributed:
        from torch.nn.parallel import DistributedDataParallel

        distributed.convert_batchnorm(model)
        forward = DistributedDataParallel(distributed.TrainForward(model),
                                          device_ids=[ctx.device] if ctx.device.type == "cuda" else None)
        gather = lambda x: distributed.gather(x, ctx)  # noqa: E731
    scaler = torch.amp.GradScaler(ctx.device.type) if args.amp == "fp16" else None
    optimizer = torch.optim.SGD(
        model.parameter_groups(args.lr_backbone, args.lr_rest), momentum=args.momentum, weight_decay=args.weight_decay
    )
    dss = DSSConfig(args.batch_size, args.dss_early, args.dss_late, args.dss_start, args.fss_every)
    sampler = DynamicSampler(len(dataset.train), dataset.train_lonlat(), dss, args.seed)
    steps_per_epoch = math.ceil(len(dataset.train) / args.batch_size)
    if args.max_steps:
        steps_per_epoch = min(steps_per_epoch, args.max_steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, steps_per_epoch, args.warmup_epochs, args.milestones, args.gamma)
    )
    start_epoch = 0
    last = args.out / "last.pt"
    if args.resume and last.is_file():
        state = torch.load(last, map_location=ctx.device, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        sampler.fss = state["fss"]
        if scaler is not None and "scaler" in state:
            scaler.load_state_dict(state["scaler"])
        start_epoch = state["epoch"]
        log(f"resumed from {last} at epoch {start_epoch}")
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config["data"] = " + ".join(str(d) for d in args.data)
    config.update(
        model=model.config(),
        dataset_layout=dataset.layout,
        train_locations=len(dataset.train),
        train_images=len(paths),
        steps_per_epoch=steps_per_epoch,
        world_size=ctx.world,
        command=" ".join([sys.executable, "-m", "ceusp.train", *(argv if argv is not None else sys.argv[1:])]),
    )
    if ctx.main:
        (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    log(f"{len(dataset.train)} locations, {len(paths)} images, {steps_per_epoch} steps/epoch, milestones {args.milestones}, "
        f"DSS switch {args.dss_start}, FSS every {args.fss_every}")

    for epoch in range(start_epoch, args.epochs):
        epoch_start = time.perf_counter()
        if sampler.needs_features(epoch):  # computed once, on rank 0, and broadcast
            if ctx.main:
                sampler.set_features(*location_features(model, dataset, cache, args.amp == "bf16", progress))
            sampler.fss = distributed.broadcast(sampler.fss, ctx)
        batches = sampler.epoch_batches(epoch)[:steps_per_epoch]
        rng = np.random.default_rng((args.seed, epoch))
        generator = torch.Generator().manual_seed(args.seed * 100_003 + epoch)
        sums: dict[str, float] = {}
        train_time, images_seen = 0.0, 0
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{args.epochs}", unit="step", disable=not progress)
        for batch in bar:
            images = batch_images(dataset, cache, batch.classes, rng)
            if args.augment == "strong":
                half = len(images) // 2
                images = torch.cat([views.drone(images[:half], generator), views.satellite(images[half:], generator)])
            else:
                images = augment(images, args.pad, generator)
            labels = torch.tensor(batch.classes)
            if ctx.distributed:  # this rank's locations of the global batch, both views
                mine = torch.tensor(distributed.shard(list(range(len(labels))), ctx))
                images, labels = torch.cat([images[mine], images[len(labels) + mine]]), labels[mine]
            images = images.to(ctx.device).contiguous(memory_format=memory_format)
            t = time.perf_counter()
            parts = train_step(model, optimizer, images, labels.to(ctx.device), args.bf16, args.margin,
                               amp=args.amp, scaler=scaler, forward=forward, gather=gather)
            parts = distributed.mean_over_ranks(parts, ctx)
            train_time += time.perf_counter() - t
            images_seen += len(images) * ctx.world
            scheduler.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix(loss=f"{parts['loss']:.3f}", ips=f"{images_seen / train_time:.0f}")
        record = {
            "epoch": epoch + 1,
            **{k: v / len(batches) for k, v in sums.items()},
            "lr": [g["lr"] for g in optimizer.param_groups],
            "train_img_per_s": round(images_seen / train_time, 1),
            "dss_quotas": quotas(sampler.ratios(epoch), args.batch_size),
        }
        if not ctx.main:  # rank 0 evaluates, logs and writes the checkpoints
            continue
        final = epoch + 1 == args.epochs and args.final_eval
        if final or (args.eval_every and (epoch + 1) % args.eval_every == 0):
            record["eval"] = evaluate_dataset(
                torch_encoder(model), dataset, args.img_size, args.out / "cache", progress=progress
            )
        record["seconds"] = round(time.perf_counter() - epoch_start, 1)
        # The bare model's state: no DDP prefix, no world size, so any world size resumes it.
        state = {"model": model.state_dict(), "model_config": model.config(), "optimizer": optimizer.state_dict(),
                 "scheduler": scheduler.state_dict(), "fss": sampler.fss, "epoch": epoch + 1}
        if scaler is not None:
            state["scaler"] = scaler.state_dict()
        torch.save(state, last.with_suffix(".tmp"))
        os.replace(last.with_suffix(".tmp"), last)
        if args.keep_epochs and model.freeze_backbone and model.weights_origin.source != "random":
            # Small per-epoch snapshots, so the stopping epoch can be picked on a proxy split.
            (args.out / "epochs").mkdir(exist_ok=True)
            save_head_checkpoint(model, args.out / "epochs" / f"epoch_{epoch + 1:03d}.head.pt")
        with open(args.out / "metrics.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        log(json.dumps(record))
    if ctx.main:
        torch.save({"model": model.state_dict(), "model_config": model.config(), "train_config": config},
                   args.out / "model.pt")
        if model.freeze_backbone and model.weights_origin.source != "random":
            save_head_checkpoint(model, args.out / "model.head.pt")
    if ctx.distributed:
        distributed.broadcast(None, ctx)  # the others wait for rank 0's files
        torch.distributed.destroy_process_group()
    return args.out / "model.pt"


if __name__ == "__main__":
    main()
