"""The encoder fixture the Rust side is checked against (host-tests/tests/encoder_onnx.rs).

    python -m ceusp.fixture --out DIR

Writes into DIR:

* ``encoder.onnx``: a CEUSP (convnext_atto, 64², seed 0, untrained, with the bundled
  model's CACI variant) exported exactly as the bundled models are (``ceusp.export``),
  so the Rust encoder meets the same graph;
* ``images/*``: small test images in the formats the input contract covers — RGB JPEG,
  grayscale PNG, RGBA PNG, 16-bit grayscale PNG and TIFF, a non-square image;
* ``expected.json``: per image, the uint8 pixels after this toolchain's preprocessing
  (``ceusp.data.load_image``) and the onnxruntime descriptor of those pixels.

Deterministic for a given environment (pinned requirements).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from PIL import Image

from .data import load_image
from .export import INPUT_NAME, export_onnx
from .model import CEUSP, LEGACY_CACI

SIZE = 64


def _images(rng: np.random.Generator) -> dict[str, Image.Image]:
    """Structured test pictures (gradients, blocks, noise), not pure noise, so the
    resize filter's behaviour matters."""
    y, x = np.mgrid[0:150, 0:200]
    base = np.stack([(x * 255 / 199), (y * 255 / 149), ((x + y) % 64) * 4], axis=2)
    base[40:90, 60:140] = [220, 40, 30]
    base = np.clip(base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)
    gray16 = (base.astype(np.uint32).sum(axis=2) * 65535 // 765).astype(np.uint16)
    rgba = np.dstack([base, (x * 255 // 199).astype(np.uint8)])
    return {
        "rgb.jpg": Image.fromarray(base),
        "gray.jpg": Image.fromarray(np.ascontiguousarray(base[..., 0])),
        "rgb444-progressive.jpg": Image.fromarray(base),
        "gray.png": Image.fromarray(np.ascontiguousarray(base[..., 1])),
        "rgba.png": Image.fromarray(rgba),
        "gray16.png": Image.fromarray(gray16),
        "gray16.tif": Image.fromarray(gray16),
        "square.png": Image.fromarray(np.ascontiguousarray(base[:128, :128])),
    }


# JPEG variants: 4:2:0 baseline (PIL's default), greyscale, 4:4:4 progressive.
_SAVE_OPTIONS = {
    "rgb.jpg": {"quality": 90},
    "gray.jpg": {"quality": 90},
    "rgb444-progressive.jpg": {"quality": 85, "subsampling": 0, "progressive": True},
}


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    torch.manual_seed(0)
    out = args.out
    (out / "images").mkdir(parents=True, exist_ok=True)
    # The bundled model's CACI variant, so the Rust encoder meets the graph it ships with.
    model = CEUSP(num_classes=4, backbone="convnext_atto", img_size=SIZE, caci=LEGACY_CACI).eval()
    onnx_path = export_onnx(model, out / "encoder.onnx")
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    cases = []
    for name, img in _images(np.random.default_rng(0)).items():
        path = out / "images" / name
        img.save(path, **_SAVE_OPTIONS.get(name, {}))
        pixels = load_image(path, SIZE)
        tensor = pixels.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        (descriptor,) = session.run(None, {INPUT_NAME: tensor})
        cases.append({"file": f"images/{name}", "pixels": pixels.reshape(-1).tolist(),
                      "descriptor": descriptor[0].tolist()})
    doc = {"size": SIZE, "descriptor_dim": int(model.descriptor_dim), "model": "encoder.onnx", "cases": cases}
    (out / "expected.json").write_text(json.dumps(doc))
    print(f"wrote {onnx_path} and {len(cases)} cases to {out}")
    return out


if __name__ == "__main__":
    main()
