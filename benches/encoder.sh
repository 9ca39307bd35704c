#!/usr/bin/env bash
# Encoder speed, one series on the same inputs: tract (`ceusp bench-encoder`) and
# onnxruntime (`python -m ceusp.bench`), f32 and int8, for the bundled edge model (EfficientNet-Lite0 + RCA, 224²)
# and a ConvNeXt-T CEUSP at 256² (random weights, same export and int8 recipe), with
# 1 thread and with all cores; tract both as we run it (our graph rewrites,
# `ceusp_encoder::rewrite`) and stock (`--stock-tract`). Writes benches/ENCODER.md
# (medians and ratios, and the roofline: benches/peak.c's ceilings of one core against
# the bundled model's work per operator class, benches/roofline.py).
#
#   bash benches/encoder.sh            # ~10 min on 2 cores once tract is built
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/ceusp-edge/target}"
py="${CEUSP_VENV:-$HOME/.cache/ceusp-edge/venv}/bin/python"
RUNS="${RUNS:-60}"
out="$CARGO_TARGET_DIR/encoder-bench"
mkdir -p "$out"
bash models/setup.sh >/dev/null
cargo build --release -q -p ceusp-cli --bin ceusp
ceusp="$CARGO_TARGET_DIR/release/ceusp"
# The physical limit: one core's peak f32 / int8 compute and streaming-read bandwidth
# (benches/peak.c), measured first while the machine is idle; benches/roofline.py sets
# the bundled model's work and its node-by-node profile against them at the end.
gcc -O2 -march=native benches/peak.c -o "$out/peak"
pin=""; command -v taskset >/dev/null && pin="taskset -c 0"
$pin "$out/peak" > "$out/peak.json"
if [ ! -f "$out/ceusp_convnext_t_256_int8.onnx" ]; then
  PYTHONPATH=models "$py" -m ceusp.bench --make-convnext-t "$out"
fi
# One structured picture per input size (content does not change the work done).
"$py" - "$out" <<'PY'
import sys, numpy as np
from PIL import Image
rng = np.random.default_rng(0)
for s in (224, 256):
    y, x = np.mgrid[0:s, 0:s]
    img = np.stack([x * 255 / s, y * 255 / s, ((x + y) % 64) * 4], axis=2) + rng.normal(0, 20, (s, s, 3))
    Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(f"{sys.argv[1]}/bench_{s}.png")
PY
all=$(nproc)
results="$out/results.jsonl"
: > "$results"
for pair in "bundled 224 models/bundled/ceusp_edge_f32.onnx models/bundled/ceusp_edge_int8.onnx" \
            "convnext_t 256 $out/ceusp_convnext_t_256_f32.onnx $out/ceusp_convnext_t_256_int8.onnx"; do
  read -r name size f32 int8 <<<"$pair"
  for threads in 1 "$all"; do
    for prec in f32 int8; do
      m=$f32; [ "$prec" = int8 ] && m=$int8
      echo "== $name $prec, $threads thread(s)" >&2
      for variant in ours stock; do
        flag=""; [ "$variant" = stock ] && flag="--stock-tract"
        "$ceusp" bench-encoder --model "$m" --image "$out/bench_$size.png" --threads "$threads" --runs "$RUNS" $flag \
          | sed "s/^{/{\"net\":\"$name\",\"precision\":\"$prec\",\"variant\":\"$variant\",/" >> "$results"
      done
      PYTHONPATH=models "$py" -m ceusp.bench --onnx "$m" --image "$out/bench_$size.png" --threads "$threads" --runs "$RUNS" \
        | sed "s/^{/{\"net\":\"$name\",\"precision\":\"$prec\",/" >> "$results"
    done
  done
done
# The issue's target on a noisy shared VM: the bundled model at 1 thread, the six tract
# configurations interleaved over ROUNDS rounds (one series drifts by ±20 % here): ours,
# ours without the native kernels (`--no-native-kernels`), stock.
ROUNDS="${ROUNDS:-7}"
: > "$out/rounds.jsonl"
for round in $(seq "$ROUNDS"); do
  for prec in f32 int8; do
    for variant in ours layout stock; do
      flag=""; [ "$variant" = stock ] && flag="--stock-tract"; [ "$variant" = layout ] && flag="--no-native-kernels"
      "$ceusp" bench-encoder --model "models/bundled/ceusp_edge_$prec.onnx" --image "$out/bench_224.png" \
        --runs "$RUNS" $flag | sed "s/^{/{\"round\":$round,\"precision\":\"$prec\",\"variant\":\"$variant\",/" >> "$out/rounds.jsonl"
    done
  done
done
# Where the time goes: per operator type, one image at a time, the bundled model.
: > "$out/profile.jsonl"
for prec in f32 int8; do
  for variant in ours stock; do
    flag=""; [ "$variant" = stock ] && flag="--stock-tract"
    "$ceusp" bench-encoder --model "models/bundled/ceusp_edge_$prec.onnx" --image "$out/bench_224.png" \
      --runs 10 --profile --profile-nodes 100000 $flag | sed "s/^{/{\"precision\":\"$prec\",\"variant\":\"$variant\",/" >> "$out/profile.jsonl"
  done
done
"$py" - "$results" "$all" "$(lscpu | sed -n 's/^Model name: *//p')" "$out/profile.jsonl" "$out/rounds.jsonl" > benches/ENCODER.md <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
cores, cpu = int(sys.argv[2]), sys.argv[3]
def get(net, prec, rt, threads, variant="ours"):
    for r in rows:
        if r["net"] == net and r["precision"] == prec and r["runtime"].startswith(rt) and r["threads"] == threads \
                and (rt != "tract" or r["variant"] == variant):
            # all cores: tract runs one image per thread (throughput), onnxruntime splits one image
            return 1000.0 / r["images_per_s"] if "images_per_s" in r and threads > 1 else r["median_ms"]
tract_rt = next(r["runtime"] for r in rows if r["runtime"].startswith("tract"))
ort_rt = next(r["runtime"] for r in rows if r["runtime"].startswith("onnxruntime"))
print("# Encoder speed: tract vs onnxruntime, f32 vs int8\n")
print(f"Written by `bash benches/encoder.sh` on {cpu} ({cores} cores). Runtimes: {tract_rt}; {ort_rt}.")
print("Milliseconds per image. *1 thread*: median latency of one image at a time. "
      f"*{cores} cores*: tract encodes one image per thread, {cores} in flight (1000 / throughput); "
      f"onnxruntime splits each image over {cores} intra-op threads (median latency). "
      "*tract*: as `ceusp_encoder` runs it, with our graph rewrites "
      "(`crates/ceusp-encoder/src/rewrite.rs`) and native kernels (1×1 convs, quantized with their "
      "requantization and float with their bias and ReLU6; depthwise convs with their int8 ends or ReLU6s; "
      "the stem's direct conv; broadcast products; quantizer; lookup table: `crates/ceusp-encoder/src/pointwise.rs`, "
      "`depthwise.rs`, `direct.rs`, `broadcast.rs`, `quantize.rs`, `lut.rs`); *stock*: tract's own `into_optimized` "
      "(`--stock-tract`).\n")
print(f"| model | precision | tract, 1 thread | stock tract, 1 thread | onnxruntime, 1 thread "
      f"| tract, {cores} cores | stock tract, {cores} cores | onnxruntime, {cores} cores |")
print("|---|---|---|---|---|---|---|---|")
nets = [("bundled", "bundled edge model (EfficientNet-Lite0 + RCA, 224²)"), ("convnext_t", "ConvNeXt-T CEUSP, 256² (random weights)")]
for net, label in nets:
    for prec in ("f32", "int8"):
        v = [get(net, prec, rt, t, var) for t in (1, cores)
             for rt, var in (("tract", "ours"), ("tract", "stock"), ("onnxruntime", None))]
        print(f"| {label} | {prec} | " + " | ".join(f"{x:.1f}" for x in v) + " |")
print("\n## Ratios\n")
print("| model | threads | tract int8 / tract f32 (target ≤ 0.67) | stock tract int8 / f32 | tract int8 / onnxruntime int8 | onnxruntime int8 / f32 |")
print("|---|---|---|---|---|---|")
for net, label in nets:
    for t in (1, cores):
        tf, ti = get(net, "f32", "tract", t), get(net, "int8", "tract", t)
        sf, si = get(net, "f32", "tract", t, "stock"), get(net, "int8", "tract", t, "stock")
        of, oi = get(net, "f32", "onnxruntime", t), get(net, "int8", "onnxruntime", t)
        print(f"| {label} | {t} | {ti / tf:.2f} | {si / sf:.2f} | {ti / oi:.2f} | {oi / of:.2f} |")
rounds = [json.loads(l) for l in open(sys.argv[5])]
def med(v):
    v = sorted(v)
    return v[len(v) // 2] if len(v) % 2 else (v[len(v) // 2 - 1] + v[len(v) // 2]) / 2
print("\n## The target, interleaved (bundled model, 1 thread)\n")
n_rounds = max(r["round"] for r in rounds)
print(f"The six tract configurations in turn, {n_rounds} rounds of {rounds[0]['runs']} images each; "
      "median over rounds of each round's median latency (min–max of the round medians), and the "
      "int8/f32 ratio of each round.\n")
print("| tract | f32 ms | int8 ms | int8 / f32 (target ≤ 0.67), median (min–max) |")
print("|---|---|---|---|")
for variant, label in (("ours", "with our rewrites and native kernels"),
                       ("layout", "our rewrites, tract's own kernels (`--no-native-kernels`)"),
                       ("stock", "stock")):
    f = {r["round"]: r["median_ms"] for r in rounds if r["precision"] == "f32" and r["variant"] == variant}
    q = {r["round"]: r["median_ms"] for r in rounds if r["precision"] == "int8" and r["variant"] == variant}
    ratio = [q[k] / f[k] for k in f]
    print(f"| {label} | {med(f.values()):.1f} ({min(f.values()):.1f}–{max(f.values()):.1f}) "
          f"| {med(q.values()):.1f} ({min(q.values()):.1f}–{max(q.values()):.1f}) "
          f"| {med(ratio):.2f} ({min(ratio):.2f}–{max(ratio):.2f}) |")
prof = [json.loads(l) for l in open(sys.argv[4])]
print("\n## Where the time goes (tract, bundled model, 1 thread)\n")
print("Per operator type of the optimised plan: nodes and mean ms per image over 10 runs, timed "
      "node by node (`ceusp bench-encoder --profile`; the sum exceeds the plain latency by the "
      "timing overhead).\n")
for p in prof:
    ops = p["ops"]
    total = sum(o[2] for o in ops)
    name = ("" if p["variant"] == "ours" else "stock tract, ") + p["precision"]
    print(f"**{name}** ({total:.1f} ms in all; rewrites: {p['rewrites']}): "
          + "; ".join(f"{o[0]} ×{o[1]} {o[2]:.1f} ms" for o in ops[:8]) + "\n")
    kern = ", ".join(f"`{k}` ×{n}" for k, n in p["matmul_kernels"])
    print(f"matmul kernels: {kern}\n")
PY
"$py" benches/roofline.py "$out/peak.json" "$out/profile.jsonl" \
  models/bundled/ceusp_edge_f32.onnx models/bundled/ceusp_edge_int8.onnx >> benches/ENCODER.md
echo 'Raw results (one JSON object per run series): `$CARGO_TARGET_DIR/encoder-bench/results.jsonl`, `profile.jsonl`; the ceilings: `peak.json`.' >> benches/ENCODER.md
cat benches/ENCODER.md
