"""CEUSP model toolchain: architecture, DSS sampling, losses, training, export.

The package follows "Precise GPS-Denied UAV Self-Positioning via
Context-Enhanced Cross-View Geo-Localization" (CEUSP). Every place where the
paper is silent and a choice was made is documented at the code that makes
it and summarised in ``models/README.md``.
"""

IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
