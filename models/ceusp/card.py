"""Write a model card (JSON + short markdown) for one ONNX artifact.

    python -m ceusp.card --model ceusp_edge_f32.onnx --run runs/edge \
        --metrics ceusp_edge_f32.metrics.json --command "..." --command "..."

The card is what the Rust side and a reader rely on: the input contract the
preprocessing must reproduce, what the model was trained on (dataset, seed,
epochs, full config), its test-split metrics, file hashes and the exact
commands that produced it.
"""

from __future__ import annotations

import argparse
import json
import platform
from importlib.metadata import version
from pathlib import Path

import onnx

from . import IMAGENET_MEAN, IMAGENET_STD
from .backbones import sha256_file as sha256
from .data import RESIZE_FILTER_NAME
from .export import INPUT_NAME, OUTPUT_NAME
from .model import BOTTLENECK, LEGACY_CACI, PERMUTATIONS


def input_contract(size: int) -> dict:
    return {
        "name": INPUT_NAME,
        "dtype": "float32",
        "layout": "NCHW",
        "shape": ["N", 3, size, size],
        "color": "8-bit RGB: 16-bit grayscale scaled by 1/257 with rounding, other modes via PIL convert(\"RGB\"), alpha dropped",
        "value_range": [0.0, 1.0],
        "scaling": "8-bit value / 255",
        "resize": {
            "to": [size, size],
            "mode": "whole image stretched to a square; no crop, aspect ratio not kept",
            "filter": RESIZE_FILTER_NAME,
            "note": "PIL's resize is antialiased: the triangle support scales with the downscale factor, "
            "ported bit for bit on the Rust side (ceusp_encoder::preprocess::resize_bilinear_pil)",
        },
        "normalisation": {"in_graph": True, "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)},
    }


def architecture(model: dict) -> dict:
    """The card's architecture block from a model config (``CEUSP.config``).

    A config from before the ablation switches has none of their keys: legacy CACI,
    the four permutations, RCA on, head 0 on the fused map.
    """
    permutations = list(model.get("permutations", PERMUTATIONS))
    heads = 1 + len(permutations)
    return {
        "method": "CEUSP (backbone + Rubik's Cube Attention with CACI, DSS, CE + hard triplet + symmetric KL)",
        "backbone": model["backbone"],
        "backbone_weights": model.get("backbone_weights", {"source": "random"}),
        "backbone_frozen": model.get("freeze_backbone", False),
        "img_size": model["img_size"],
        "rca": model.get("rca", True),
        "rca_permutations": permutations,
        "caci": model.get("caci", LEGACY_CACI),
        "caci_sharing": model.get("share", "spatial" if model.get("share_spatial", True) else "none"),
        "caci_spatial_conv_shared": model.get("share_spatial", True),
        "head0_input": model.get("head0", "fused"),
        "heads": heads,
        "bottleneck": BOTTLENECK,
        "descriptor_dim": heads * BOTTLENECK,
        "train_classes": model["num_classes"],
    }


def build_card(model_path: Path, run: Path, metrics: dict | None, quant: dict | None, commands: list[str],
               selection: dict | None = None) -> dict:
    proto = onnx.load(str(model_path))
    size = proto.graph.input[0].type.tensor_type.shape.dim[-1].dim_value
    config = json.loads((run / "config.json").read_text())
    log_lines = (run / "metrics.jsonl").read_text().splitlines() if (run / "metrics.jsonl").is_file() else []
    last = json.loads(log_lines[-1]) if log_lines else {}
    precision = "int8" if quant else "float32"
    arch = architecture(config["model"])
    heads = arch["heads"]
    return {
        "name": model_path.stem,
        "file": model_path.name,
        "sha256": sha256(model_path),
        "bytes": model_path.stat().st_size,
        "format": {"onnx_opset": max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")),
                   "precision": precision, "exporter": "torch.onnx legacy (TorchScript), dynamo=False"},
        "architecture": arch,
        "input": input_contract(size),
        "output": {"name": OUTPUT_NAME, "dtype": "float32", "shape": ["N", heads * BOTTLENECK],
                   "meaning": f"{heads} bottlenecks of {BOTTLENECK}, each L2-normalised, concatenated; "
                   "compare by cosine (or Euclidean) distance"},
        "training": {
            "data": config["data"],
            "dataset_layout": config["dataset_layout"],
            "train_locations": config["train_locations"],
            "train_images": config["train_images"],
            "seed": config["seed"],
            "epochs": config["epochs"],
            "epochs_done": last.get("epoch"),
            "preset": config["preset"],
            "config": config,
            "last_epoch_log": last,
            "epoch_selection": selection,
        },
        "quantization": quant,
        "metrics_test_split": metrics,
        "commands": commands,
        "software": {p: version(p) for p in ("torch", "timm", "onnx", "onnxruntime", "numpy", "pillow")}
        | {"python": platform.python_version()},
    }


def markdown(card: dict) -> str:
    m = card.get("metrics_test_split") or {}
    arch, inp, tr = card["architecture"], card["input"], card["training"]
    lines = [
        f"# {card['name']}",
        "",
        f"CEUSP encoder, {arch['backbone']} ({'frozen, ' if arch.get('backbone_frozen') else ''}"
        f"weights: {arch.get('backbone_weights', {}).get('source', 'random')}) at {arch['img_size']}x{arch['img_size']}, "
        f"{card['format']['precision']}, "
        f"ONNX opset {card['format']['onnx_opset']}, {card['bytes'] / 1e6:.1f} MB, sha256 `{card['sha256']}`.",
        "",
        f"CACI variant: `{arch.get('caci', LEGACY_CACI)}`.",
        "",
        "## Input contract",
        f"- `{inp['name']}`: float32 NCHW {inp['shape']}, RGB in [0, 1] (8-bit / 255).",
        f"- Resize the whole image to {inp['resize']['to'][0]}x{inp['resize']['to'][1]} with {inp['resize']['filter']}.",
        f"- Mean {inp['normalisation']['mean']} / std {inp['normalisation']['std']} are applied inside the graph.",
        f"- Output `{card['output']['name']}`: {card['output']['shape']}, {card['output']['meaning']}.",
        "",
        "## Training",
        f"- Data: `{tr['data']}` ({tr['dataset_layout']}, {tr['train_locations']} locations, {tr['train_images']} images).",
        f"- Preset `{tr['preset']}`, seed {tr['seed']}, {tr['epochs_done']}/{tr['epochs']} epochs.",
    ]
    if tr.get("epoch_selection"):
        sel = tr["epoch_selection"]
        lines.append(f"- Epoch chosen on `{sel['data']}` (not reported on): {sel['best']} "
                     f"(untrained GAP floor R@1 {100 * sel['floor_r1']:.2f}).")
    if m:
        lines += ["", "## Test split", "| R@1 | R@5 | R@10 | AP | SDM@1 | SDM@3 | SDM@5 |", "|---|---|---|---|---|---|---|"]
        sdm = m.get("sdm", {})
        row = [m["recall"]["1"], m["recall"]["5"], m["recall"]["10"], m["ap"], sdm.get("1"), sdm.get("3"), sdm.get("5")]
        lines.append("| " + " | ".join("-" if v is None else f"{100 * v:.2f}" for v in row) + " |")
    if card.get("quantization"):
        q = card["quantization"]
        lines += ["", f"int8: {q.get('quantized_ops')}, centred cosine vs f32 {q['centred_cosine']['mean']:.6f} "
                  f"(min {q['centred_cosine']['min']:.6f})."]
    lines += ["", "## Commands", "```", *card["commands"], "```", ""]
    return "\n".join(lines)


def from_rust_eval(run: dict, config: str) -> dict:
    """The metrics of one configuration of `ceusp eval --json` (the Rust pipeline: tract
    encoder, the core's metrics), in the card's layout."""
    for c in run["configs"]:
        if c["name"] == config:
            pairs = lambda rows: {str(k if isinstance(k, int) else int(k)): v for k, v in rows}  # noqa: E731
            return {
                "source": f"ceusp eval --json, configuration '{config}' (tract)",
                "dataset": run["dataset"],
                "queries": c["queries"],
                "gallery": c["gallery"],
                "recall": pairs(c["recall"]),
                "recall_top1pct": c["recall_top1pct"],
                "ap": c["ap"],
                "sdm": pairs(c["sdm"]),
                "ma": pairs(c["ma"]),
                "top1_error_m": {"mean": c["mean_error_m"], "median": c["median_error_m"], "p95": c["p95_error_m"]},
                "per_height": c["per_height"],
            }
    raise SystemExit(f"no configuration {config!r} in the eval JSON (have: {[c['name'] for c in run['configs']]})")


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, type=Path)
    parser.add_argument("--run", required=True, type=Path, help="training run directory (config.json, metrics.jsonl)")
    parser.add_argument("--metrics", type=Path, help="ceusp.evaluate JSON for this file")
    parser.add_argument("--rust-eval", type=Path, help="`ceusp eval --json` output; with --config, the metrics come from it")
    parser.add_argument("--config", help="configuration name in --rust-eval, e.g. 'int8 model · f32 descriptors'")
    parser.add_argument("--quant-report", type=Path, help="ceusp.quantize report (int8 artifacts)")
    parser.add_argument("--command", action="append", default=[], help="a command that produced it (repeatable)")
    parser.add_argument("--selection", type=Path, help="ceusp.select JSON: how the epoch was chosen")
    parser.add_argument("--out", type=Path, help="default: MODEL with .card.json")
    args = parser.parse_args(argv)
    load = lambda p: json.loads(p.read_text()) if p else None  # noqa: E731
    metrics = load(args.metrics)
    if args.rust_eval:
        if not args.config:
            parser.error("--rust-eval needs --config")
        metrics = from_rust_eval(load(args.rust_eval), args.config)
    card = build_card(args.model, args.run, metrics, load(args.quant_report), args.command, load(args.selection))
    out = args.out or args.model.with_suffix(".card.json")
    out.write_text(json.dumps(card, indent=2) + "\n")
    out.with_suffix("").with_suffix(".md").write_text(markdown(card))
    print(f"wrote {out} and {out.with_suffix('').with_suffix('.md')}")
    return out


if __name__ == "__main__":
    main()
