#!/usr/bin/env bash
# The bundled edge model, end to end: train (edge preset: ImageNet EfficientNet-Lite0,
# frozen) -> pick the epoch on a proxy split -> export f32 ONNX -> int8 PTQ -> the
# quantization report with the Rust pipeline (ceusp report) -> model cards.
#
#   bash models/train_bundled.sh DATA[:DATA...] SELECT[:SELECT...] [EPOCHS]
#
# DATA is a dataset root in DenseUAV layout (the sim's output, or the real
# DenseUAV); several, `:`-separated, train one model on all of them (sim worlds
# in different styles). SELECT is the split the epoch is chosen on (several, `:`-separated: the
# mean R@1): not the training world and not a split you report. EPOCHS defaults to 10.
# The bundled model's DATA, SELECTs and command: models/README.md ("The bundled model").
# Re-running resumes the training run from its last.pt. Environment:
#   CEUSP_RUN     training run dir       (default models/runs/edge_lite0)
#   CEUSP_BUNDLE  where artifacts go     (default models/bundled)
#   CEUSP_REPORT  the split `ceusp report` runs on (default DATA)
#   CEUSP_VENV    the venv of setup.sh   (default ~/.cache/ceusp-edge/venv)
#   CEUSP_SEED    training seed          (default 0)
set -euo pipefail

if [[ $# -lt 2 ]]; then
    sed -n '2,17p' "$0"
    exit 2
fi
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
data_args=()
IFS=: read -r -a datas <<< "$1"
for d in "${datas[@]}"; do data_args+=(--data "$(realpath "$d")"); done
data="$(realpath "${datas[0]}")"
select_args=()
IFS=: read -r -a selects <<< "$2"
for s in "${selects[@]}"; do select_args+=(--data "$(realpath "$s")"); done
epochs="${3:-10}"
run="${CEUSP_RUN:-$here/runs/edge_lite0}"
dest="${CEUSP_BUNDLE:-$here/bundled}"
report_data="$(realpath "${CEUSP_REPORT:-$data}")"
seed="${CEUSP_SEED:-0}"
venv="${CEUSP_VENV:-$HOME/.cache/ceusp-edge/venv}"
py="$venv/bin/python"
name="ceusp_edge"

bash "$here/setup.sh"
export PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}"
# glibc allocator settings measured to cut page-fault overhead (+16..44 % img/s).
export MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=68719476736 MALLOC_TOP_PAD_=1073741824
mkdir -p "$dest"

commands=()
step() {
    echo "+ $*" >&2
    commands+=("$*")
    "$@"
}

step "$py" -m ceusp.train "${data_args[@]}" --out "$run" --preset edge --epochs "$epochs" --fss-every 3 --keep-epochs \
    --no-final-eval --seed "$seed" --resume
step "$py" -m ceusp.select "${select_args[@]}" --checkpoints "$run/epochs" --out "$run/select.json"
best="$run/epochs/$("$py" -c 'import json,sys; print(json.load(open(sys.argv[1]))["best"])' "$run/select.json")"
cp "$best" "$dest/${name}.head.pt"   # what ceusp.adapt starts from (RCA + heads; the backbone is the pip package's)
step "$py" -m ceusp.export --checkpoint "$best" --out "$dest/${name}_f32.onnx"
step "$py" -m ceusp.quantize --onnx "$dest/${name}_f32.onnx" "${data_args[@]}" --out "$dest/${name}_int8.onnx" \
    --report "$dest/${name}_int8.quant.json"
# Test-split metrics through the shipped path: the Rust pipeline (tract, the core's
# metrics), both models, exact and table codecs, in one run. (onnxruntime's int8 CPU
# kernels make a Python evaluation of the int8 model take ~30 min here.)
root="$(cd "$here/.." && pwd)"
step cargo run --release --manifest-path "$root/Cargo.toml" -p ceusp-cli --bin ceusp -- report \
    --dataset "$report_data" --model "$dest/${name}_f32.onnx" --model-int8 "$dest/${name}_int8.onnx" \
    --codec int8 --codec pca64 --codec pcaw32 --codec pcaw64 --codec pcaw128 --shift-every 12 --out "$dest/report"

card_args=()
for c in "${commands[@]}"; do card_args+=(--command "$c"); done
"$py" -m ceusp.card --model "$dest/${name}_f32.onnx" --run "$run" \
    --rust-eval "$dest/report/eval.json" --config "f32 model · f32 descriptors" --selection "$run/select.json" \
    "${card_args[@]}"
"$py" -m ceusp.card --model "$dest/${name}_int8.onnx" --run "$run" \
    --rust-eval "$dest/report/eval.json" --config "int8 model · f32 descriptors" \
    --quant-report "$dest/${name}_int8.quant.json" --selection "$run/select.json" "${card_args[@]}"
echo "artifacts in $dest" >&2
