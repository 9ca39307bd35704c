#!/usr/bin/env bash
# The bundled model under the runtimes a user would pick instead of ours (onnxruntime,
# OpenVINO, LiteRT/XNNPACK, ncnn) beside tract as `ceusp` runs it: latency (interleaved
# rounds, 1 thread and all cores) and accuracy (centred cosine vs onnxruntime f32, R@1 on a
# sim split) in one table. Writes benches/PEERS.md.
#
#   bash benches/peers.sh        # ~15 min on 2 cores once tract is built; first run installs ~1.5 GB
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/ceusp-edge/target}"
venv="${CEUSP_PEERS_VENV:-$HOME/.cache/ceusp-edge/peers-venv}"
# Converted models are cached per f32 model (by its SHA-256): a new bundled model gets fresh ones.
work="$CARGO_TARGET_DIR/peers-bench/$(sha256sum models/bundled/ceusp_edge_f32.onnx | cut -c1-16)"
split="${PEERS_SPLIT:-$CARGO_TARGET_DIR/peers-bench/split}"
mkdir -p "$work"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q --upgrade pip
fi
"$venv/bin/pip" install -q -r benches/peers-requirements.txt
"$venv/bin/pip" install -q --no-deps pnnx==20261020
cargo build --release -q -p ceusp-cli --bin ceusp
ceusp="$CARGO_TARGET_DIR/release/ceusp"
# An unseen sim world (seed 22): 60 test locations, 180 queries × 372 tiles.
[ -d "$split/test" ] || "$ceusp" sim --out "$split" --seed 22 --train 2 --test 60
"$venv/bin/python" benches/peers.py --f32 models/bundled/ceusp_edge_f32.onnx \
  --int8 models/bundled/ceusp_edge_int8.onnx --split "$split" --ceusp "$ceusp" \
  --work "$work" --out benches/PEERS.md --rounds "${ROUNDS:-5}" --runs "${RUNS:-20}"
