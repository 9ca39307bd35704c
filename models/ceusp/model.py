"""CEUSP network: shared ConvNeXt backbone, Rubik's Cube Attention, five heads.

Layout of one forward pass (drone and satellite images go through the *same*
module; the paper shares all backbone weights between the two branches)::

    image in [0,1] --normalise--> ConvNeXt --> f (B,C,H,W)
        for k in (CHW, HWC, WCH, CWH):
            x_k  = P_k(f)                          permuted copy
            S_k  = sigmoid(CACI_k(x_k))            gate, broadcast over dim 1
            f_k  = P_k^-1(S_k * x_k)               back to (B,C,H,W)
        f' = sum_k f_k
    head 0 <- GAP(f'),  heads 1..4 <- GAP(f_k)     (5 heads, C -> 512 -> classes)
    descriptor = concat_i L2norm(bottleneck_i)     (5 x 512 = 2560)

Choices where the paper is silent (see also models/README.md):

* CACI on a permuted copy ``x`` of shape (B, d0, d1, d2) treats d0 as its
  "channel" axis and (d1, d2) as its "spatial" plane.  Channel attention
  ``M_c = sigmoid(MLP(AvgPool(x)))`` re-weights d0, a 1x1 conv-BN-ReLU mixes
  along d0 (the cross-channel path), and a CBAM spatial map is computed from
  the avg- and max-pool over d0 by a k x k conv + BN.  That spatial map is
  CACI's output, so ``S_k = sigmoid(CACI(x))`` is the paper's Eq. 2 and the
  channel attention shapes the gate through the pooled maps.
* The k x k spatial conv (2 -> 1 channels) is the one operation whose shape
  does not depend on which axis is "channel", so it is the one shared by all
  four branches (the paper's ablation: sharing spatial-axis weights wins).
  Its BatchNorm stays per branch, because the four branches have different
  statistics and a shared running mean would not match any of them at test
  time.  The channel MLP and the 1x1 path depend on d0 (C, H or W) and are
  per branch.
* Non-square permutations need no special handling: a conv runs on any
  (d1, d2) plane, and per-branch layers are sized from the actual feature
  map, which is why the model is built for one input size (``img_size``,
  a multiple of 32; the ONNX export has a fixed spatial size anyway).
* Five heads, following the MCCG family CEUSP builds on (one classifier on
  the global feature plus one per attention branch): head 0 sees the pooled
  fused RCA output f' (also the feature the triplet loss uses, as the paper
  states), heads 1-4 see each pooled branch output f_k.
* Mean/std normalisation is the first step of ``forward``: the model (and so
  the exported ONNX graph) takes RGB in [0, 1], and the Rust side only
  decodes, resizes and divides by 255.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import timm
import torch
import torch.nn.functional as F
from torch import nn

from . import IMAGENET_MEAN, IMAGENET_STD
from .backbones import WeightsOrigin, create_backbone, freeze

# Axis orders of the (C, H, W) map, as dims of a batched (B, C, H, W) tensor.
PERMUTATIONS: dict[str, tuple[int, int, int, int]] = {
    "CHW": (0, 1, 2, 3),
    "HWC": (0, 2, 3, 1),
    "WCH": (0, 3, 1, 2),
    "CWH": (0, 1, 3, 2),
}
NUM_HEADS = 5
BOTTLENECK = 512


def inverse_permutation(perm: tuple[int, ...]) -> tuple[int, ...]:
    """Return the permutation that undoes ``perm`` (``x.permute(p).permute(inv(p)) == x``)."""
    inv = [0] * len(perm)
    for position, axis in enumerate(perm):
        inv[axis] = position
    return tuple(inv)


class SharedSpatialConv(nn.Module):
    """CBAM spatial-attention conv over [avg-pool, max-pool] of the channel axis.

    One instance is shared by the four RCA branches: its 2 -> 1 kernel does not
    depend on the permuted tensor's shape.
    """

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return self.conv(pooled)


class CACI(nn.Module):
    """Context-Aware Channel Integration for one permuted copy (B, d0, d1, d2).

    Returns spatial-attention *logits* of shape (B, 1, d1, d2); the RCA branch
    applies the sigmoid (paper Eq. 2).
    """

    def __init__(
        self, channels: int, spatial: SharedSpatialConv, reduction: int = 16, min_hidden: int = 8
    ) -> None:
        super().__init__()
        hidden = max(min_hidden, channels // reduction)
        self.channel_mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1),
        )
        self.cross_channel = nn.Sequential(
            nn.Conv2d(channels, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )
        self.spatial = spatial
        self.spatial_bn = nn.BatchNorm2d(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        channel_gate = torch.sigmoid(self.channel_mlp(x.mean(dim=(2, 3), keepdim=True)))
        mixed = self.cross_channel(x * channel_gate)
        return self.spatial_bn(self.spatial(mixed))


class RubiksCubeAttention(nn.Module):
    """RCA: four permuted, CACI-gated copies of the feature map, restored and summed."""

    def __init__(
        self, channels: int, height: int, width: int, share_spatial: bool = True, kernel_size: int = 7
    ) -> None:
        super().__init__()
        sizes = {"C": channels, "H": height, "W": width}
        shared = SharedSpatialConv(kernel_size) if share_spatial else None
        self.orders = tuple(PERMUTATIONS)
        self.branches = nn.ModuleList(
            CACI(sizes[order[0]], shared if shared is not None else SharedSpatialConv(kernel_size))
            for order in self.orders
        )

    def forward(self, f: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Return the fused map f' and the four restored branch maps f_k''."""
        outputs = []
        for order, caci in zip(self.orders, self.branches):
            perm = PERMUTATIONS[order]
            x = f.permute(perm)
            gate = torch.sigmoid(caci(x))
            outputs.append((gate * x).permute(inverse_permutation(perm)))
        return torch.stack(outputs).sum(dim=0), outputs


class ClassBlock(nn.Module):
    """One head: FC -> BN -> Dropout (512-d bottleneck) -> class layer."""

    def __init__(self, in_dim: int, num_classes: int, bottleneck: int = BOTTLENECK, dropout: float = 0.5) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, bottleneck)
        self.bn = nn.BatchNorm1d(bottleneck)
        self.dropout = nn.Dropout(dropout)
        self.classifier = nn.Linear(bottleneck, num_classes)
        nn.init.kaiming_normal_(self.fc.weight, mode="fan_out")
        nn.init.zeros_(self.fc.bias)
        # Small class-layer init, as in the University-1652 / MCCG baselines:
        # uniform initial logits keep the five CE terms and the KL term tame.
        nn.init.normal_(self.classifier.weight, std=0.001)
        nn.init.zeros_(self.classifier.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (class logits, bottleneck feature before dropout)."""
        feature = self.bn(self.fc(x))
        return self.classifier(self.dropout(feature)), feature


@dataclass
class TrainOutput:
    """What the losses need from one forward pass in training mode."""

    logits: list[torch.Tensor]  # NUM_HEADS x (B, num_classes)
    bottlenecks: list[torch.Tensor]  # NUM_HEADS x (B, 512)
    metric_feature: torch.Tensor  # (B, C): GAP of the fused RCA output, for the triplet loss


class CEUSP(nn.Module):
    """The CEUSP encoder + classifiers. ``forward`` gives the 2560-d descriptor."""

    def __init__(
        self,
        num_classes: int,
        backbone: str = "convnext_tiny",
        img_size: int = 256,
        pretrained: str | Path | None = None,
        share_spatial: bool = True,
        dropout: float = 0.5,
        freeze_backbone: bool = False,
    ) -> None:
        super().__init__()
        if img_size % 32:
            raise ValueError(f"img_size must be a multiple of 32 (the backbone's stride), got {img_size}")
        self.backbone_name = backbone
        self.img_size = img_size
        self.num_classes = num_classes
        self.backbone, self.weights_origin = create_backbone(backbone, pretrained)
        # A frozen backbone keeps its pretrained look: no gradients and BatchNorm statistics
        # fixed (train() keeps it in eval mode). Sim training then shapes only RCA and the heads.
        self.freeze_backbone = freeze_backbone
        if freeze_backbone:
            freeze(self.backbone)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        was_training = self.backbone.training
        self.backbone.eval()
        with torch.no_grad():
            channels, height, width = self.backbone(torch.zeros(1, 3, img_size, img_size)).shape[1:]
        self.backbone.train(was_training and not freeze_backbone)
        self.feature_shape = (channels, height, width)
        self.rca = RubiksCubeAttention(channels, height, width, share_spatial=share_spatial)
        self.heads = nn.ModuleList(ClassBlock(channels, num_classes, dropout=dropout) for _ in range(NUM_HEADS))

    def train(self, mode: bool = True) -> "CEUSP":
        super().train(mode)
        if self.freeze_backbone:
            self.backbone.eval()
        return self

    @property
    def descriptor_dim(self) -> int:
        return NUM_HEADS * BOTTLENECK

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """Normalise and run the backbone: the last feature map (B, C, H, W)."""
        normalised = (images - self.mean) / self.std
        if self.freeze_backbone and torch.is_grad_enabled():
            with torch.no_grad():
                return self.backbone(normalised)
        return self.backbone(normalised)

    def _pooled_features(self, f: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """RCA on a feature map; return GAP(f') and the five head inputs."""
        fused, branches = self.rca(f)
        fused_pooled = fused.mean(dim=(2, 3))
        return fused_pooled, [fused_pooled] + [b.mean(dim=(2, 3)) for b in branches]

    def _pooled(self, images: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        return self._pooled_features(self.features(images))

    def embed(self, f: torch.Tensor) -> torch.Tensor:
        """Descriptor of a backbone feature map (what :meth:`forward` does after the backbone)."""
        _, head_inputs = self._pooled_features(f)
        parts = [F.normalize(head.bn(head.fc(x)), dim=1) for head, x in zip(self.heads, head_inputs)]
        return torch.cat(parts, dim=1)

    def forward_train(self, images: torch.Tensor) -> TrainOutput:
        """Training pass on RGB images in [0, 1], NCHW."""
        metric_feature, head_inputs = self._pooled(images)
        logits, bottlenecks = zip(*(head(x) for head, x in zip(self.heads, head_inputs)))
        return TrainOutput(list(logits), list(bottlenecks), metric_feature)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Descriptor: the five bottlenecks, each L2-normalised, concatenated (B, 2560)."""
        return self.embed(self.features(images))

    def parameter_groups(self, lr_backbone: float, lr_rest: float) -> list[dict]:
        """SGD parameter groups: the paper uses a smaller lr for the backbone."""
        backbone_ids = {id(p) for p in self.backbone.parameters()}
        rest = [p for p in self.parameters() if id(p) not in backbone_ids]
        groups = [{"params": rest, "lr": lr_rest, "name": "rest"}]
        if not self.freeze_backbone:
            groups.insert(0, {"params": list(self.backbone.parameters()), "lr": lr_backbone, "name": "backbone"})
        return groups

    def config(self) -> dict:
        """Constructor arguments needed to rebuild this model from a state dict."""
        return {
            "num_classes": self.num_classes,
            "backbone": self.backbone_name,
            "img_size": self.img_size,
            "share_spatial": self.rca.branches[0].spatial is self.rca.branches[1].spatial,
            "freeze_backbone": self.freeze_backbone,
            "backbone_weights": self.weights_origin.as_dict(),
        }


def build_model(config: dict) -> CEUSP:
    """Rebuild a model from :meth:`CEUSP.config` (weights loaded separately)."""
    model = CEUSP(
        num_classes=config["num_classes"],
        backbone=config["backbone"],
        img_size=config["img_size"],
        share_spatial=config.get("share_spatial", True),
        freeze_backbone=config.get("freeze_backbone", False),
        pretrained=config.get("pretrained"),
    )
    if "backbone_weights" in config and config.get("pretrained") is None:
        model.weights_origin = WeightsOrigin(**config["backbone_weights"])
    return model


class GapBaseline(nn.Module):
    """The untrained baseline: the backbone's ImageNet features, global-average-pooled and
    L2-normalised (B, C). The floor that a trained encoder must not fall below off the sim."""

    def __init__(self, backbone: str = "efficientnet_lite0", img_size: int = 224, pretrained: str | Path = "imagenet"):
        super().__init__()
        self.backbone_name, self.img_size = backbone, img_size
        self.backbone, self.weights_origin = create_backbone(backbone, pretrained, trim=False)
        freeze(self.backbone)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        f = self.backbone((images - self.mean) / self.std)
        return F.normalize(f.mean(dim=(2, 3)), dim=1)
