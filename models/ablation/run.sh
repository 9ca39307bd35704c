#!/usr/bin/env bash
# The ablation study behind models/ablation/ABLATION.md, end to end:
#
#   bash models/ablation/run.sh [DATA_DIR]     # default DATA_DIR: ./data
#
# Renders the two sim sets it needs (if absent), then trains every variant of
# `python -m ceusp.ablation` (models/ceusp/ablation.py) and writes ABLATION.md.
# Re-running resumes: finished variants are not trained again (their results sit in
# models/runs/ablation/). About 75 min on 2 CPU cores (fp32: 20 runs of ~3.5 min). Environment: CEUSP_VENV (default
# ~/.cache/ceusp-edge/venv), CEUSP_BIN (a built `ceusp`; default cargo run --release).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
D="$(mkdir -p "${1:-$root/data}" && cd "${1:-$root/data}" && pwd)"
venv="${CEUSP_VENV:-$HOME/.cache/ceusp-edge/venv}"
if [[ -n "${CEUSP_BIN:-}" ]]; then C=("$CEUSP_BIN"); else C=(cargo run --release -q -p ceusp-cli --); fi

bash "$root/models/setup.sh"
cd "$root"
# The training world (style 0, seed 1: the bundled model's, 500 of its locations) and
# the held-out-style choosing split of models/README.md.
[[ -e "$D/abl_train" ]] || "${C[@]}" sim --out "$D/abl_train" --seed 1 --train 500 --test 100
[[ -e "$D/style3_select" ]] || "${C[@]}" sim --out "$D/style3_select" --style 3 --seed 12 --train 50 --test 150

cd "$root/models"
export PYTHONPATH="$root/models${PYTHONPATH:+:$PYTHONPATH}"
export MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=68719476736 MALLOC_TOP_PAD_=1073741824
"$venv/bin/python" -m ceusp.ablation --data "$D/abl_train" \
    --eval "same world=$D/abl_train" --eval "style shift=$D/style3_select" \
    --out runs/ablation --md ablation/ABLATION.md --epochs 15 --img-size 160 --seeds 0,1 \
    --command "bash models/ablation/run.sh"
