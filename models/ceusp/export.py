"""Export the eval-mode CEUSP encoder to one self-contained ONNX file.

    python -m ceusp.export --checkpoint runs/edge/model.pt --out ceusp_edge_f32.onnx
    python -m ceusp.export --gap-baseline efficientnet_lite0 --img-size 224 --out gap_f32.onnx

Graph contract (also written into the model card by ``ceusp.card``):

* input ``image``: float32, NCHW, (N, 3, S, S) with a symbolic batch N and the
  training size S; RGB in [0, 1] (8-bit value / 255) after resizing the whole
  image to S x S with an antialiased triangle filter (see ``ceusp.data``);
* ImageNet mean/std normalisation is *inside* the graph;
* output ``descriptor``: float32 (N, 2560), five L2-normalised 512-d parts (the
  untrained ImageNet baseline, ``--gap-baseline``: (N, C), the backbone's L2-normalised
  global average pool).

The legacy TorchScript exporter at opset 16 is used on purpose: it is what
tract-onnx loads and what the int8 recipe in ``ceusp.quantize`` was measured
on (opset 16 has no LayerNormalization op, so ConvNeXt's LayerNorm is
decomposed into elementwise ops, which tract and the quantizer both handle).
Weights are stored inline (no external data file).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import onnx
import torch

from .evaluate import load_checkpoint_model
from .model import CEUSP, GapBaseline

OPSET = 16
INPUT_NAME = "image"
OUTPUT_NAME = "descriptor"


def export_onnx(model: CEUSP | GapBaseline, out: str | Path, opset: int = OPSET) -> Path:
    """Write ``model`` (eval mode) to ``out`` and check the file with the ONNX checker."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval()
    dummy = torch.rand(1, 3, model.img_size, model.img_size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(
            model,
            (dummy,),
            str(out),
            dynamo=False,
            opset_version=opset,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "N"}, OUTPUT_NAME: {0: "N"}},
            do_constant_folding=True,
        )
    proto = onnx.load(str(out))
    onnx.checker.check_model(proto, full_check=True)
    if any(init.data_location == onnx.TensorProto.EXTERNAL for init in proto.graph.initializer):
        raise RuntimeError(f"{out} uses external data; the Rust side needs one self-contained file")
    return out


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="model.pt, *.head.pt or last.pt from ceusp.train / ceusp.adapt")
    source.add_argument("--gap-baseline", metavar="BACKBONE", help="the untrained ImageNet GAP baseline of BACKBONE")
    parser.add_argument("--img-size", type=int, default=224, help="input side of --gap-baseline")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--opset", type=int, default=OPSET)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    if args.gap_baseline:
        model = GapBaseline(args.gap_baseline, args.img_size)
    else:
        model = load_checkpoint_model(args.checkpoint)
    path = export_onnx(model, args.out, args.opset)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return path


if __name__ == "__main__":
    main()
