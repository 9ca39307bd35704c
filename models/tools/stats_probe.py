"""Statistics-only area adaptation, measured: R@1 of a head checkpoint on a labelled split
with the heads' BatchNorm statistics re-estimated, or the bottlenecks centred, on the
area's tiles (and their pseudo views), with each side centred on its own mean, and (with
``--reference``, the training world) with the area's features moved onto the training
tiles' statistics: every variant that needs no drone frames.

    cd models && python tools/stats_probe.py --data DATA/style3_select --cache /tmp/probe [--reference DATA/train_s0]

The backbone and RCA stay as trained; their outputs (the heads' inputs) are computed once
and cached, so every variant costs only the heads. The numbers are in models/README.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ceusp.adapt import perspective  # noqa: E402
from ceusp.data import ImageCache, ViewAugment, load_dataset, to_float_nchw  # noqa: E402
from ceusp.evaluate import load_checkpoint_model, retrieval_metrics  # noqa: E402


def per_batch(images, fn, cache: Path) -> torch.Tensor:
    """``fn`` over ``images`` (uint8 arrays or float tensors) in batches of 32, concatenated,
    and cached in ``cache``."""
    if cache.is_file():
        return torch.load(cache)
    with torch.no_grad():
        t = torch.cat([fn(x if isinstance(x, torch.Tensor) else to_float_nchw(x))
                       for x in (images[s : s + 32] for s in range(0, len(images), 32))])
    torch.save(t, cache)
    return t


def head_inputs(model, images, cache: Path) -> torch.Tensor:
    """(N, heads, C): the pooled inputs of every head."""
    return per_batch(images, lambda x: torch.stack(model._pooled_features(model.features(x))[1], 1), cache)


def maps(model, images, cache: Path) -> torch.Tensor:
    """(N, C, H, W): the backbone's last feature map."""
    return per_batch(images, model.features, cache)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--checkpoint", type=Path, default=Path(__file__).resolve().parents[1] / "bundled/ceusp_edge.head.pt")
    p.add_argument("--cache", required=True, type=Path)
    p.add_argument("--reference", type=Path,
                   help="the training world (DenseUAV layout): adds rows where the area's features are moved onto "
                        "the statistics of the training tiles (both sides, one affine from tiles only)")
    p.add_argument("--reference-tiles", type=int, default=600)
    args = p.parse_args()
    torch.set_num_threads(2)
    args.cache.mkdir(parents=True, exist_ok=True)
    model = load_checkpoint_model(args.checkpoint).eval()
    ds = load_dataset(args.data)
    (q_paths, q_ids), (g_paths, g_ids) = zip(*ds.query), zip(*ds.gallery)
    size = model.img_size
    qa = ImageCache(list(q_paths), size, args.cache / "q.npy", False).array
    ga = ImageCache(list(g_paths), size, args.cache / "g.npy", False).array

    def pseudo() -> torch.Tensor:  # the tiles as ceusp.adapt's pseudo drone views
        gen, views = torch.Generator().manual_seed(0), ViewAugment(rotate_deg=15.0, erase_p=0.2)
        return torch.cat([views.drone(perspective(to_float_nchw(ga[s : s + 32]), 0.08, gen), gen).clamp(0, 1)
                          for s in range(0, len(ga), 32)])

    Q, G = head_inputs(model, qa, args.cache / "q.pt"), head_inputs(model, ga, args.cache / "g.pt")
    P = head_inputs(model, pseudo() if not (args.cache / "p.pt").is_file() else [], args.cache / "p.pt")

    def bottlenecks(X, stats=None):
        out = []
        for h, head in enumerate(model.heads):
            z, bn = head.fc(X[:, h]), head.bn
            mu, var = (bn.running_mean, bn.running_var) if stats is None else stats[h]
            out.append((z - mu) / torch.sqrt(var + bn.eps) * bn.weight + bn.bias)
        return out

    def stats(X):
        return [(head.fc(X[:, h]).mean(0), head.fc(X[:, h]).var(0, unbiased=False)) for h, head in enumerate(model.heads)]

    def descriptor(parts, centre=None):
        return torch.cat([F.normalize(x - (0 if centre is None else centre[h]), dim=1) for h, x in enumerate(parts)], 1).numpy()

    def r1(q, g) -> float:
        return 100 * retrieval_metrics(q, g, list(q_ids), list(g_ids), ds.gps)["recall"]["1"]

    rows = {}
    with torch.no_grad():
        bq, bg = bottlenecks(Q), bottlenecks(G)
        rows["unadapted"] = r1(descriptor(bq), descriptor(bg))
        for name, X in (("tiles", G), ("tiles + pseudo views", torch.cat([G, P]))):
            s = stats(X)
            rows[f"BN statistics from {name}"] = r1(descriptor(bottlenecks(Q, s)), descriptor(bottlenecks(G, s)))
            blend = [(0.75 * h.bn.running_mean + 0.25 * m, 0.75 * h.bn.running_var + 0.25 * v)
                     for (m, v), h in zip(s, model.heads)]
            rows[f"BN statistics 25 % towards {name}"] = r1(descriptor(bottlenecks(Q, blend)), descriptor(bottlenecks(G, blend)))
            centre = [x.mean(0) for x in bottlenecks(X)]
            rows[f"both sides centred on the mean of {name}"] = r1(descriptor(bq, centre), descriptor(bg, centre))
        mq, mg = [x.mean(0) for x in bq], [x.mean(0) for x in bg]
        mp = [x.mean(0) for x in bottlenecks(P)]
        rows["tiles on the tiles' mean, frames on the pseudo views' mean"] = r1(descriptor(bq, mp), descriptor(bg, mg))
        for a in (1.0, 0.5, 0.25):
            rows[f"each side centred on its own mean (x{a})"] = r1(
                descriptor(bq, [a * m for m in mq]), descriptor(bg, [a * m for m in mg]))
    if args.reference is not None:
        ref = load_dataset(args.reference)
        pick = torch.Generator().manual_seed(0)
        order = torch.randperm(len(ref.train), generator=pick)[: args.reference_tiles].tolist()
        ra = ImageCache([ref.train[i].satellite[0] for i in order], size, args.cache / "r.npy", False).array
        R = head_inputs(model, ra, args.cache / "r.pt")
        Fq, Fg, Fr = (maps(model, a, args.cache / f"{n}_maps.pt") for a, n in ((qa, "q"), (ga, "g"), (ra, "r")))
        with torch.no_grad():
            for level, (xq, xg, xr) in (("backbone map", (Fq, Fg, Fr)), ("head inputs", (Q, G, R))):
                dims = (0, 2, 3) if xq.dim() == 4 else (0,)
                mg, sg, mr, sr = xg.mean(dims, keepdim=True), xg.std(dims, keepdim=True), xr.mean(dims, keepdim=True), xr.std(dims, keepdim=True)
                for name, f in (("mean", lambda x: x - mg + mr), ("mean and std", lambda x: (x - mg) / (sg + 1e-6) * sr + mr)):
                    if xq.dim() == 4:
                        hq, hg = (torch.cat([torch.stack(model._pooled_features(f(x[s : s + 64]))[1], 1)
                                             for s in range(0, len(x), 64)]) for x in (xq, xg))
                    else:
                        hq, hg = f(xq), f(xg)
                    rows[f"{level} aligned to the training tiles ({name})"] = r1(descriptor(bottlenecks(hq)),
                                                                                 descriptor(bottlenecks(hg)))
    for k, v in rows.items():
        print(f"{k:52s} R@1 {v:6.2f}")


if __name__ == "__main__":
    main()
