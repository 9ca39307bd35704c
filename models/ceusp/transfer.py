"""How the encoders transfer off the training world: one table over proxy splits.

    python -m ceusp.transfer --ceusp target/release/ceusp --out models/bundled/report/transfer \
        --split "sim test=DATA_SIM_TEST" --split "style shift=DATA_STYLE3" \
        --split "oblique 45° rectified=DATA_OBLIQUE:DATA_OBLIQUE/pose.csv" --split "nadir=DATA_NADIR" \
        --encoder "untrained ImageNet GAP=gap_f32.onnx" \
        --encoder "previous bundled=OLD_f32.onnx,OLD_int8.onnx" --encoder "new bundled=F32,INT8" \
        --adapted "style shift=ADAPT_F32,ADAPT_INT8"

Every number comes from the shipped path: ``ceusp eval --json`` (tract, the Rust core's
metrics), f32 model with exact ranking and the int8 model with the int8 table. A split
``NAME=DIR:POSE_CSV`` rectifies its queries from their gimbal poses first. Writes
``OUT.md`` and ``OUT.json``; each (split, encoder) run is cached in ``OUT.runs/``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from .backbones import sha256_file


def parse_pair(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"want NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


def run_eval(ceusp: Path, data: Path, pose: Path | None, f32: Path, int8: Path, cache: Path) -> dict:
    if cache.is_file():
        # Reused only for the very same model files (the run records their SHA-256).
        cached = json.loads(cache.read_text())
        if [m.get("sha256") for m in cached.get("models", [])] == [sha256_file(f32), sha256_file(int8)]:
            return cached
    cmd = [str(ceusp), "eval", "--dataset", str(data), "--model", str(f32), "--model-int8", str(int8),
           "--codec", "int8", "--json"]
    if pose is not None:
        cmd += ["--pose", str(pose)]
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    result = json.loads(out)
    result["command"] = " ".join(cmd)
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(result) + "\n")
    return result


def pick(run: dict, name: str) -> dict:
    config = next(c for c in run["configs"] if c["name"] == name)
    recall = dict((int(k), v) for k, v in config["recall"])
    sdm = dict((int(k), v) for k, v in config["sdm"])
    return {"r1": recall[1], "r5": recall[5], "ap": config["ap"], "sdm1": sdm[1], "queries": config["queries"],
            "gallery": config["gallery"]}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ceusp", required=True, type=Path, help="the ceusp binary")
    p.add_argument("--out", required=True, type=Path, help="output stem (OUT.md, OUT.json)")
    p.add_argument("--split", action="append", type=parse_pair, required=True, help="NAME=DIR[:POSE_CSV]")
    p.add_argument("--encoder", action="append", type=parse_pair, required=True,
                   help="NAME=F32[,INT8] (f32 only: no int8 row)")
    p.add_argument("--previous", type=Path,
                   help="an earlier OUT.json: its rows for --keep encoders are copied, marked, not rerun "
                        "(for models that did not change, on splits rendered by the same commands)")
    p.add_argument("--keep", action="append", default=[], type=lambda t: tuple(t.split("=", 1)) if "=" in t else (t, t),
                   help="OLD[=NEW]: an encoder whose rows come from --previous (shown as NEW)")
    p.add_argument("--adapted", action="append", type=parse_pair, default=[],
                   help="SPLIT=F32,INT8: the new model after ceusp.adapt on that split's own tiles")
    args = p.parse_args(argv)
    runs_dir = args.out.with_suffix(".runs")
    rows = []
    previous = json.loads(args.previous.read_text())["rows"] if args.previous else []
    for split, spec in args.split:
        for old, new in args.keep:
            rows += [{**r, "encoder": new, "from": args.previous.name} for r in previous
                     if r["split"] == split and r["encoder"] == old]
        data, _, pose = spec.partition(":")
        encoders = list(args.encoder) + [(f"new, adapted to this split's tiles", v) for s, v in args.adapted if s == split]
        for encoder, files in encoders:
            f32, _, int8 = files.partition(",")
            key = f"{split}__{encoder}".replace(" ", "_").replace("/", "_").replace(",", "").replace("'", "")
            run = run_eval(args.ceusp, Path(data), Path(pose) if pose else None, Path(f32), Path(int8 or f32),
                           runs_dir / f"{key}.json")
            row = {"split": split, "encoder": encoder, "f32": pick(run, "f32 model · f32 descriptors")}
            if int8:
                row["int8_table"] = pick(run, "int8 model · int8 table")
            rows.append(row)
            print(f"{split} · {encoder}: R@1 {100 * row['f32']['r1']:.2f}", file=sys.stderr, flush=True)
    lines = [
        "# Transfer off the training world",
        "",
        "R@1 / AP / SDM@1 (%) through the Rust pipeline (`ceusp eval`: tract, the core's metrics). "
        "*f32*: f32 model, exact ranking; *int8*: int8 model with the int8 table. "
        "Produced by `python -m ceusp.transfer` (command in models/README.md).",
        "",
        "| split | encoder | f32 R@1 | f32 AP | f32 SDM@1 | int8 R@1 | int8 SDM@1 | Δ R@1 | Δ SDM@1 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f, q = r["f32"], r.get("int8_table")
        name = r["encoder"] + (" †" if "from" in r else "")
        cells = [r["split"], name, f"{100 * f['r1']:.2f}", f"{100 * f['ap']:.2f}", f"{100 * f['sdm1']:.2f}"]
        if q:
            cells += [f"{100 * q['r1']:.2f}", f"{100 * q['sdm1']:.2f}", f"{100 * (q['r1'] - f['r1']):+.2f}",
                      f"{100 * (q['sdm1'] - f['sdm1']):+.2f}"]
        else:
            cells += ["–"] * 4
        lines.append("| " + " | ".join(cells) + " |")
    sizes = {r["split"]: (r["f32"]["queries"], r["f32"]["gallery"]) for r in rows}
    lines += ["", "Split sizes (queries × gallery tiles): "
              + "; ".join(f"{s}: {q} × {g}" for s, (q, g) in sizes.items()) + "."]
    if any("from" in r for r in rows):
        lines += ["", "† copied from an earlier run of this table (`--previous`): the same model files on splits "
                  "rendered by the same commands (the sim is deterministic), not rerun."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    result = {"rows": rows, "splits": dict(args.split)}
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()
