"""The ablation study: every component switch of the paper, trained and scored the same way.

    python -m ceusp.ablation --data TRAIN --eval "same world=TEST" --eval "style shift=STYLE" \
        --out runs/ablation --md ablation/ABLATION.md

Each variant (``VARIANTS``: the paper's ablation rows, plus two of ours) is one
``ceusp.train`` run per seed (``--seeds``), on the same data with the same short
schedule; only its switches differ, and the seed-to-seed range says which differences
are noise. Each trained ``model.pt`` is scored on every ``--eval`` split
(R@1, AP, SDM@1, ``ceusp.evaluate``), beside the untrained ImageNet GAP baseline of the
backbone. The study resumes: a variant whose ``result.json`` exists is not trained again.
The Markdown report puts the paper's DenseUAV numbers beside ours and says, per
component, whether removing it moves R@1 the way the paper found.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .data import load_dataset
from .evaluate import evaluate_dataset, headline, load_checkpoint_model, torch_encoder
from .model import GapBaseline
from .train import build_parser as build_train_parser
from .train import resolve

# The paper's DenseUAV numbers (R@1, AP, SDM@1; AP and SDM@1 only for the full model).
PAPER_FULL = (89.45, 79.62, 91.01)


@dataclass(frozen=True)
class Variant:
    name: str
    label: str
    args: tuple[str, ...]
    paper_r1: float | None  # the paper's R@1 for this row, when it has one


VARIANTS: tuple[Variant, ...] = (
    Variant("ceusp", "CEUSP (paper CACI, spatial conv shared)", (), PAPER_FULL[0]),
    Variant("no_caci", "w/o CACI", ("--no-caci",), 88.42),
    Variant("no_rca", "w/o RCA", ("--no-rca",), 87.50),
    Variant("no_rca_no_caci", "w/o RCA and CACI", ("--no-rca", "--no-caci"), 74.77),
    Variant("share_none", "no weight sharing", ("--share", "none"), 86.66),
    Variant("dss_rs", "DSS: RS only", ("--dss-early", "0,0,1", "--dss-late", "0,0,1"), 85.84),
    Variant("dss_gds", "DSS: GDS only", ("--dss-early", "1,0,0", "--dss-late", "1,0,0"), 52.72),
    Variant("dss_fss", "DSS: FSS only", ("--dss-early", "0,1,0", "--dss-late", "0,1,0"), 88.37),
    Variant("caci_spatial", "CACI gate x·Ms (the bundled model's)", ("--caci", "spatial"), None),
    Variant("head0_backbone", "head 0 on the backbone's GAP", ("--head0", "backbone"), None),
)
BY_NAME = {v.name: v for v in VARIANTS}


def parse_split(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"want NAME=PATH, got {text!r}")
    return name, Path(path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="training set (DenseUAV layout, with Dense_GPS_ALL.txt)")
    p.add_argument("--eval", required=True, type=parse_split, action="append", metavar="NAME=PATH",
                   help="a split to score every variant on (repeat it)")
    p.add_argument("--out", required=True, type=Path, help="study directory (one training run per variant)")
    p.add_argument("--md", type=Path, help="write the report here (default OUT/ABLATION.md)")
    p.add_argument("--only", type=lambda s: tuple(s.split(",")), help="comma-separated variant names (default: all)")
    p.add_argument("--preset", default="edge", help="ceusp.train preset every variant starts from")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--img-size", type=int, default=160)
    p.add_argument("--batch-size", type=int, default=32, help="locations per batch")
    p.add_argument("--amp", choices=("none", "bf16", "fp16"), default="none",
                   help="autocast (default fp32: bf16 is emulated, several times slower, on CPUs without AVX-512 BF16)")
    p.add_argument("--fss-every", type=int, default=3, help="FSS refresh period, epochs")
    p.add_argument("--seeds", type=lambda s: tuple(int(v) for v in s.split(",")), default=(0,),
                   help="comma-separated training seeds; every variant is trained once per seed")
    p.add_argument("--max-steps", type=int, help="per epoch (smoke tests)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--command", help="how the study was run, for the report (default: this command line)")
    return p


def train_args(args: argparse.Namespace, variant: Variant, seed: int, run: Path) -> list[str]:
    cmd = ["--data", str(args.data), "--out", str(run), "--preset", args.preset, "--epochs", str(args.epochs),
           "--img-size", str(args.img_size), "--batch-size", str(args.batch_size), "--amp", args.amp,
           "--fss-every", str(args.fss_every), "--seed", str(seed), "--threads", str(args.threads),
           "--no-final-eval", "--no-progress", "--resume", *variant.args]
    if args.max_steps:
        cmd += ["--max-steps", str(args.max_steps)]
    return cmd


def score(encoder, img_size: int, splits: list[tuple[str, Path, object]]) -> dict:
    out = {}
    for name, root, dataset in splits:
        m = evaluate_dataset(encoder, dataset, img_size, root / ".ceusp-cache", progress=False)
        out[name] = {k: 100 * (v or 0.0) for k, v in headline(m).items()}
        out[name].update(queries=m.get("queries"), gallery=m.get("gallery"))
    return out


def run_variant(args: argparse.Namespace, variant: Variant, seed: int, splits) -> dict:
    run = args.out / f"seed{seed}" / variant.name
    result_path = run / "result.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    cmd = [sys.executable, "-m", "ceusp.train", *train_args(args, variant, seed, run)]
    print(f"[{variant.name}, seed {seed}] {' '.join(cmd[1:])}", flush=True)
    start = time.perf_counter()
    # The toolchain's root on the child's path, wherever the study was started from.
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    subprocess.run(cmd, check=True, env=env)
    seconds = time.perf_counter() - start
    model = load_checkpoint_model(run / "model.pt")
    result = {"variant": variant.name, "seed": seed, "label": variant.label, "args": list(variant.args),
              "train_seconds": round(seconds, 1), "splits": score(torch_encoder(model), model.img_size, splits)}
    result_path.write_text(json.dumps(result, indent=2) + "\n")
    return result


def baseline(args: argparse.Namespace, splits) -> dict:
    """The untrained GAP baseline (no training, so one run for every seed)."""
    path = args.out / "gap_baseline.json"
    if path.exists():
        return json.loads(path.read_text())
    backbone = resolve(build_train_parser().parse_args(["--data", "d", "--out", "o", "--preset", args.preset])).backbone
    result = {"variant": "gap", "label": f"untrained ImageNet GAP ({backbone})",
              "splits": score(torch_encoder(GapBaseline(backbone, args.img_size)), args.img_size, splits)}
    path.write_text(json.dumps(result, indent=2) + "\n")
    return result


def summarise(runs: list[dict], names: list[str]) -> list[dict]:
    """One row per variant (in study order): metrics averaged over its seeds, per-seed R@1 kept."""
    rows = []
    for variant in dict.fromkeys(r["variant"] for r in runs):
        mine = [r for r in runs if r["variant"] == variant]
        splits = {}
        for n in names:
            per = [r["splits"][n] for r in mine]
            splits[n] = {k: sum(p[k] for p in per) / len(per) for k in ("r1", "ap", "sdm1")}
            splits[n].update(r1_seeds=[p["r1"] for p in per], queries=per[0].get("queries"),
                             gallery=per[0].get("gallery"))
        rows.append({"variant": variant, "label": mine[0]["label"], "args": mine[0]["args"],
                     "seeds": [r["seed"] for r in mine], "splits": splits,
                     "train_seconds": round(sum(r["train_seconds"] for r in mine) / len(mine))})
    return rows


def spread(row: dict, name: str) -> float:
    seeds = row["splits"][name]["r1_seeds"]
    return max(seeds) - min(seeds)


def bar(delta: float, scale: float = 1.0, width: int = 12) -> str:
    """A signed text bar: one block per ``scale`` points, capped at ``width``."""
    n = min(width, round(abs(delta) / scale))
    return ("−" if delta < 0 else "+") + "█" * n if n else "·"


def report(args: argparse.Namespace, rows: list[dict], gap: dict, command: str) -> str:
    names = [n for n, _ in args.eval]
    full = next((r for r in rows if r["variant"] == "ceusp"), None)
    seeds = ", ".join(str(s) for s in args.seeds)
    lines = [
        "# Ablation study: CEUSP's components on the sim",
        "",
        "Produced by one command (the study resumes; a run with a `result.json` is not repeated):",
        "",
        "```sh",
        command,
        "```",
        "",
        f"Every row is `ceusp.train` runs of `--preset {args.preset}` (ImageNet EfficientNet-Lite0, frozen; RCA, "
        f"CACI and the heads learn): {args.epochs} epochs at {args.img_size}², batch {args.batch_size}, FSS refreshed "
        f"every {args.fss_every} epochs, precision {'fp32' if args.amp == 'none' else args.amp}, the same data, "
        f"seeds {seeds}; only the switches in the row differ. R@1 / AP / SDM@1 in %, the mean over the seeds "
        "(`ceusp.evaluate`, PyTorch f32). Δ is R@1 against the CEUSP row on the same split.",
        "",
    ]
    header = "| variant | switches | " + " | ".join(f"{n}: R@1 / AP / SDM@1 | Δ R@1" for n in names)
    header += " | R@1 per seed (" + "; ".join(names) + ") | train s |"
    lines += [header, "|" + "---|" * (4 + 2 * len(names))]
    for r in [gap, *rows]:
        cells = []
        for n in names:
            s = r["splits"][n]
            d = s["r1"] - full["splits"][n]["r1"] if full and r is not full and r is not gap else None
            cells.append(f"{s['r1']:.2f} / {s['ap']:.2f} / {s['sdm1']:.2f}")
            cells.append("–" if d is None else f"{d:+.2f} {bar(d)}")
        per_seed = "; ".join(", ".join(f"{v:.2f}" for v in r["splits"][n]["r1_seeds"]) for n in names) \
            if "seeds" in r else "–"
        switches = " ".join(f"`{a}`" for a in r.get("args", [])) or ("–" if r is gap else "defaults")
        lines.append(f"| {r['label']} | {switches} | " + " | ".join(cells)
                     + f" | {per_seed} | {r.get('train_seconds', '–')} |")
    noise = {n: max(spread(r, n) for r in rows) for n in names} if len(args.seeds) > 1 else {}
    lines += ["", "Bars: one block per R@1 point of Δ (capped at 12)."]
    if noise:
        lines += ["", "Seed-to-seed noise: the largest R@1 range of one variant over its seeds is "
                  + "; ".join(f"{noise[n]:.2f} points ({n})" for n in names)
                  + ". A Δ smaller than that is not a finding."]
    lines += ["", "## Beside the paper (DenseUAV, ConvNeXt-T trained end to end, 120 epochs)", "",
              "| variant | paper R@1 | paper Δ | " + " | ".join(f"ours Δ ({n})" for n in names) + " | same direction? |",
              "|" + "---|" * (4 + len(names))]
    for r in rows:
        v = BY_NAME[r["variant"]]
        if v.paper_r1 is None or v.name == "ceusp" or full is None:
            continue
        pd = v.paper_r1 - PAPER_FULL[0]
        ours = [r["splits"][n]["r1"] - full["splits"][n]["r1"] for n in names]
        verdict = []
        for n, o in zip(names, ours):
            if noise and abs(o) <= noise[n]:
                verdict.append(f"{n}: within noise")
            else:
                verdict.append(f"{n}: {'yes' if (o < 0) == (pd < 0) else 'no'}")
        lines.append(f"| {v.label} | {v.paper_r1:.2f} | {pd:+.2f} | " + " | ".join(f"{o:+.2f}" for o in ours)
                     + f" | {', '.join(verdict)} |")
    lines += ["", f"The paper's full model: R@1 {PAPER_FULL[0]}, AP {PAPER_FULL[1]}, SDM@1 {PAPER_FULL[2]}."]
    if rows:
        lines += ["", "Split sizes (queries × gallery tiles): " + "; ".join(
            f"{n}: {rows[0]['splits'][n]['queries']} × {rows[0]['splits'][n]['gallery']}" for n in names) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    names = args.only or tuple(v.name for v in VARIANTS)
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; known: {', '.join(BY_NAME)}")
    args.out.mkdir(parents=True, exist_ok=True)
    splits = [(n, root, load_dataset(root)) for n, root in args.eval]
    runs = [run_variant(args, BY_NAME[n], seed, splits) for seed in args.seeds for n in names]
    gap = baseline(args, splits)
    results = summarise(runs, [n for n, _ in args.eval])
    (args.out / "results.json").write_text(json.dumps({"gap": gap, "variants": results, "runs": runs},
                                                      indent=2) + "\n")
    command = args.command or "python -m ceusp.ablation " + " ".join(argv if argv is not None else sys.argv[1:])
    md = args.md or args.out / "ABLATION.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(report(args, results, gap, command))
    print(f"wrote {md}")
    return results


if __name__ == "__main__":
    main()
