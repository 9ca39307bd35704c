"""Pick a training epoch on a proxy split, not on the training world.

    python -m ceusp.select --data STYLE_SHIFT_SPLIT --checkpoints runs/edge/epochs --out select.json

Sim accuracy on the training world rewards learning the sim's own look, which is what
does not transfer to real imagery. So the epoch is chosen on a split the training never
saw in style or place (a held-out appearance style, another seed), and the untrained
ImageNet GAP baseline of the same backbone is evaluated beside it: it is the floor a
trained encoder must not fall below. The split used for choosing must not be the one
reported.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from .data import load_dataset
from .evaluate import evaluate_dataset, headline, load_checkpoint_model, torch_encoder
from .model import GapBaseline


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, action="append",
                   help="a proxy split (DenseUAV layout); repeat it to choose on the mean R@1 of several "
                        "(e.g. a held-out-style nadir split and a rectified-oblique one)")
    p.add_argument("--checkpoints", required=True, type=Path, help="a folder of *.pt (e.g. OUT/epochs of --keep-epochs)")
    p.add_argument("--out", type=Path, help="write the table as JSON")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    splits = [(d, load_dataset(d)) for d in args.data]
    paths = sorted(args.checkpoints.glob("*.pt"))
    if not paths:
        raise SystemExit(f"no *.pt in {args.checkpoints}")
    first = load_checkpoint_model(paths[0])

    def score(encoder, img_size: int) -> dict:
        per = {}
        for root, dataset in splits:
            m = evaluate_dataset(encoder, dataset, img_size, root / ".ceusp-cache", progress=False)
            per[str(root)] = headline(m)
        mean = lambda k: sum(v[k] for v in per.values() if v[k] is not None) / len(per)  # noqa: E731
        row = {"r1": mean("r1"), "ap": mean("ap"), "sdm1": mean("sdm1")}
        if len(per) > 1:
            row["splits"] = per
        return row

    rows = [{"checkpoint": f"untrained ImageNet GAP ({first.backbone_name})",
             **score(torch_encoder(GapBaseline(first.backbone_name, first.img_size)), first.img_size)}]
    for path in paths:
        model = load_checkpoint_model(path)
        row = {"checkpoint": path.name, **score(torch_encoder(model), model.img_size)}
        rows.append(row)
        print(f"{path.name}: R@1 {100 * row['r1']:.2f}  AP {100 * row['ap']:.2f}", flush=True)
    best = max(rows[1:], key=lambda r: r["r1"])
    data = str(args.data[0]) if len(args.data) == 1 else " + ".join(str(d) for d in args.data)
    result = {"data": data, "rows": rows, "best": best["checkpoint"], "floor_r1": rows[0]["r1"]}
    print(f"floor (untrained GAP) R@1 {100 * rows[0]['r1']:.2f}; best {best['checkpoint']} R@1 {100 * best['r1']:.2f}"
          + (" (mean over the splits)" if len(args.data) > 1 else ""))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
