"""CEUSP network: shared backbone, Rubik's Cube Attention (RCA) with CACI, 1 + P heads.

Layout of one forward pass (drone and satellite images go through the *same*
module; the paper shares all backbone weights between the two branches)::

    image in [0,1] --normalise--> backbone --> f (B,C,H,W)
        for k in permutations (default CHW, HWC, WCH, CWH; P of them):
            x_k  = P_k(f)                          permuted copy (B, d0, d1, d2)
            S_k  = CACI_k(x_k)                     gate in (0, 1)
            f_k  = P_k^-1(S_k * x_k)               back to (B,C,H,W)
        f' = sum_k f_k
    head 0 <- GAP(f'),  heads 1..P <- GAP(f_k)     (C -> 512 -> classes each)
    descriptor = concat_i L2norm(bottleneck_i)     ((1 + P) x 512; 2560 by default)

CACI (``caci="paper"``, the default for new models). The paper: CACI "generat[es]
channel-wise attention weights applied to the rotated feature map", "combines
channel and spatial attention mechanisms, utilizing 1x1 convolutions to enable
cross-channel interactions", with Eq. 4 for the channel map and CBAM's
avg+max-pool spatial map. On a permuted copy x (B, d0, d1, d2), d0 is the
"channel" axis and (d1, d2) the "spatial" plane; in CBAM's order::

    M_c = sigmoid(MLP(AvgPool_{d1,d2}(x)))                 (B, d0, 1, 1)   Eq. 4
    x_c = M_c * x                                          channel-refined map
    z   = ReLU(BN(Conv1x1(x_c)))                           cross-channel path along d0
    M_s = sigmoid(BN(Conv_kxk([AvgPool_d0(z); MaxPool_d0(z)])))   (B, 1, d1, d2)  CBAM
    S   = M_c * M_s,   so the branch output is  x * M_c * M_s

Where the 1x1 path goes is our reading: the paper names it beside the two
attentions without placing it; here it mixes the channel-refined map before
the spatial attention pools it, so the spatial map sees cross-channel
interactions (the MLP of Eq. 4 is itself a pair of 1x1 convs, but along the
pooled vector only). The paper's Eq. 2, ``S_k = sigmoid(C_k(P_k(x)))``, is read
as the two sigmoids of CBAM (one per attention map): a further sigmoid on
M_c * M_s would squash the gate into (0.5, 0.73).

``caci="spatial"`` is the variant every model before this switch was trained
with (the bundled one included; a config without a ``caci`` key means it):
the same layers, but the gate is M_s alone (B, 1, d1, d2), so M_c shapes the
spatial map through the pooled maps and never scales the output.
``caci="none"`` (``--no-caci``) keeps RCA's rotations and gives each branch the
bare CBAM spatial gate on the rotated map, ``S = sigmoid(BN(Conv_kxk([AvgPool_d0(x);
MaxPool_d0(x)])))``: no channel attention, no 1x1 path. ``rca=False``
(``--no-rca``) drops the rotations: one CACI on the map in its own (C, H, W)
order, f' = S * f; with ``caci="none"`` as well there is no attention, f' = f.
Without branches the P branch heads see GAP(f') too, so the head count and the
descriptor length do not change. See models/README.md, "Ablation switches".

Other choices where the paper is silent (see also models/README.md):

* Weight sharing (``share``), "a weight-sharing strategy is applied for
  spatial-axis operations": ``"spatial"`` (the default) shares the k x k
  spatial conv (2 -> 1 channels, the one operation whose shape does not depend
  on which axis is "channel") across all branches. ``"spatial+1x1"`` also shares
  the 1x1 conv and ``"all"`` also the channel MLP, among branches whose d0 has
  the same size (CHW and CWH: C; HWC and WCH: H and W, equal for a square
  input; a shared layer there mixes rows in one branch and columns in the
  other). ``"none"`` shares nothing. BatchNorms stay per branch: the branches
  have different statistics and a shared running mean would fit none of them.
* Non-square permutations need no special handling: a conv runs on any
  (d1, d2) plane, and per-branch layers are sized from the actual feature
  map, which is why the model is built for one input size (``img_size``,
  a multiple of 32; the ONNX export has a fixed spatial size anyway).
* 1 + P heads, following the MCCG family CEUSP builds on (one classifier on
  the global feature plus one per attention branch): head 0 sees the pooled
  fused RCA output f' (``head0="fused"``; also the feature the triplet loss
  uses, as the paper states), or GAP(f) of the backbone (``head0="backbone"``,
  an ablation); heads 1..P see each pooled branch output f_k.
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
BOTTLENECK = 512
# The gate of each RCA branch: "paper" x*Mc*Ms, "spatial" the pre-switch x*Ms (legacy),
# "none" the bare CBAM spatial gate (--no-caci). See the module docstring.
CACI_VARIANTS = ("paper", "spatial", "none")
LEGACY_CACI = "spatial"  # what a config without a "caci" key was built with
# Which CACI layers the branches share (see the module docstring).
SHARING = ("none", "spatial", "spatial+1x1", "all")
HEAD0_INPUTS = ("fused", "backbone")
NUM_HEADS = 1 + len(PERMUTATIONS)  # with the default permutations: 5 heads, a 2560-d descriptor


def inverse_permutation(perm: tuple[int, ...]) -> tuple[int, ...]:
    """Return the permutation that undoes ``perm`` (``x.permute(p).permute(inv(p)) == x``)."""
    inv = [0] * len(perm)
    for position, axis in enumerate(perm):
        inv[axis] = position
    return tuple(inv)


class SharedSpatialConv(nn.Module):
    """CBAM spatial-attention conv over [avg-pool, max-pool] of the channel axis (d0).

    Its 2 -> 1 kernel does not depend on the permuted tensor's shape, so one
    instance can serve every RCA branch.
    """

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return self.conv(pooled)


def channel_mlp(channels: int, reduction: int = 16, min_hidden: int = 8) -> nn.Sequential:
    """Eq. 4's MLP on the pooled (B, d0, 1, 1) vector, as two 1x1 convs."""
    hidden = max(min_hidden, channels // reduction)
    return nn.Sequential(nn.Conv2d(channels, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, channels, 1))


class CACI(nn.Module):
    """Context-Aware Channel Integration for one permuted copy x (B, d0, d1, d2); returns its gate.

    ``variant="paper"``: M_c * M_s (B, d0, d1, d2); ``"spatial"``: M_s (B, 1, d1, d2), the
    legacy gate. Both variants have the same layers, so their state dicts are alike.
    ``mlp`` and ``cross_conv`` are modules shared with other branches, if any.
    """

    def __init__(
        self,
        channels: int,
        spatial: SharedSpatialConv,
        variant: str = "paper",
        mlp: nn.Sequential | None = None,
        cross_conv: nn.Conv2d | None = None,
    ) -> None:
        super().__init__()
        if variant not in ("paper", "spatial"):
            raise ValueError(f"CACI variant must be 'paper' or 'spatial', got {variant!r}")
        self.variant = variant
        self.channel_mlp = channel_mlp(channels) if mlp is None else mlp
        self.cross_channel = nn.Sequential(
            nn.Conv2d(channels, channels, 1, bias=False) if cross_conv is None else cross_conv,
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )
        self.spatial = spatial
        self.spatial_bn = nn.BatchNorm2d(1)

    def channel_attention(self, x: torch.Tensor) -> torch.Tensor:
        """M_c = sigmoid(MLP(AvgPool(x))), (B, d0, 1, 1): paper Eq. 4."""
        return torch.sigmoid(self.channel_mlp(x.mean(dim=(2, 3), keepdim=True)))

    def spatial_attention(self, refined: torch.Tensor) -> torch.Tensor:
        """M_s, (B, 1, d1, d2): CBAM's spatial map of the 1x1-mixed, channel-refined map."""
        return torch.sigmoid(self.spatial_bn(self.spatial(self.cross_channel(refined))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        channel = self.channel_attention(x)
        spatial = self.spatial_attention(x * channel)
        if self.variant == "spatial":
            return spatial
        return channel * spatial


class SpatialGate(nn.Module):
    """``--no-caci``: the bare CBAM spatial gate on the rotated map (no channel attention, no 1x1 path)."""

    def __init__(self, spatial: SharedSpatialConv) -> None:
        super().__init__()
        self.spatial = spatial
        self.spatial_bn = nn.BatchNorm2d(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.spatial_bn(self.spatial(x)))


class RubiksCubeAttention(nn.Module):
    """RCA: permuted, gated copies of the feature map, restored and summed.

    ``orders`` are keys of :data:`PERMUTATIONS`; ``caci`` one of :data:`CACI_VARIANTS`;
    ``share`` one of :data:`SHARING`.
    """

    def __init__(
        self,
        channels: int,
        height: int,
        width: int,
        orders: tuple[str, ...] = tuple(PERMUTATIONS),
        caci: str = "paper",
        share: str = "spatial",
        kernel_size: int = 7,
    ) -> None:
        super().__init__()
        check_orders(orders)
        if caci not in CACI_VARIANTS:
            raise ValueError(f"caci must be one of {CACI_VARIANTS}, got {caci!r}")
        if share not in SHARING:
            raise ValueError(f"share must be one of {SHARING}, got {share!r}")
        sizes = {"C": channels, "H": height, "W": width}
        self.orders = tuple(orders)
        self.caci, self.share = caci, share
        shared = SharedSpatialConv(kernel_size) if share != "none" else None
        # Layers sized by d0 are shared among branches whose d0 has the same size: the
        # first branch of such a group builds them (in the usual order), the others reuse them.
        mlps: dict[int, nn.Sequential] = {}
        convs: dict[int, nn.Conv2d] = {}
        branches: list[nn.Module] = []
        for order in self.orders:
            d0 = sizes[order[0]]
            spatial = shared if shared is not None else SharedSpatialConv(kernel_size)
            if caci == "none":
                branches.append(SpatialGate(spatial))
                continue
            branch = CACI(d0, spatial, caci, mlp=mlps.get(d0), cross_conv=convs.get(d0))
            if share == "all":
                mlps.setdefault(d0, branch.channel_mlp)
            if share in ("spatial+1x1", "all"):
                convs.setdefault(d0, branch.cross_channel[0])
            branches.append(branch)
        self.branches = nn.ModuleList(branches)

    def forward(self, f: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Return the fused map f' and the restored branch maps f_k''."""
        outputs = []
        for order, gate in zip(self.orders, self.branches):
            perm = PERMUTATIONS[order]
            x = f.permute(perm)
            outputs.append((gate(x) * x).permute(inverse_permutation(perm)))
        return torch.stack(outputs).sum(dim=0), outputs


def check_orders(orders: tuple[str, ...] | list[str]) -> None:
    """A non-empty list of distinct keys of :data:`PERMUTATIONS`."""
    if not orders or len(set(orders)) != len(orders) or any(o not in PERMUTATIONS for o in orders):
        raise ValueError(f"permutations must be distinct names from {list(PERMUTATIONS)}, got {list(orders)}")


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

    logits: list[torch.Tensor]  # num_heads x (B, num_classes)
    bottlenecks: list[torch.Tensor]  # num_heads x (B, 512)
    metric_feature: torch.Tensor  # (B, C): GAP of the fused RCA output, for the triplet loss


class CEUSP(nn.Module):
    """The CEUSP encoder + classifiers. ``forward`` gives the (1 + P) x 512-d descriptor.

    ``caci``, ``share``, ``permutations``, ``rca`` and ``head0`` select the paper's
    model (the defaults) or one of its ablations; see the module docstring.
    """

    def __init__(
        self,
        num_classes: int,
        backbone: str = "convnext_tiny",
        img_size: int = 256,
        pretrained: str | Path | None = None,
        dropout: float = 0.5,
        freeze_backbone: bool = False,
        caci: str = "paper",
        share: str = "spatial",
        permutations: tuple[str, ...] = tuple(PERMUTATIONS),
        rca: bool = True,
        head0: str = "fused",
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
        check_orders(permutations)
        if head0 not in HEAD0_INPUTS:
            raise ValueError(f"head0 must be one of {HEAD0_INPUTS}, got {head0!r}")
        self.caci, self.share, self.head0 = caci, share, head0
        self.permutations, self.use_rca = tuple(permutations), rca
        # Without RCA: one gate in the map's own order, or no attention at all.
        orders = self.permutations if rca else ("CHW",)
        self.rca = (
            RubiksCubeAttention(channels, height, width, orders, caci, share) if rca or caci != "none" else None
        )
        self.heads = nn.ModuleList(
            ClassBlock(channels, num_classes, dropout=dropout) for _ in range(self.num_heads)
        )

    def train(self, mode: bool = True) -> "CEUSP":
        super().train(mode)
        if self.freeze_backbone:
            self.backbone.eval()
        return self

    @property
    def num_heads(self) -> int:
        return 1 + len(self.permutations)

    @property
    def descriptor_dim(self) -> int:
        return self.num_heads * BOTTLENECK

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """Normalise and run the backbone: the last feature map (B, C, H, W)."""
        normalised = (images - self.mean) / self.std
        if self.freeze_backbone and torch.is_grad_enabled():
            with torch.no_grad():
                return self.backbone(normalised)
        return self.backbone(normalised)

    def _pooled_features(self, f: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """RCA on a feature map; return GAP(f') (the triplet feature) and the head inputs."""
        if self.rca is None:
            fused, branches = f, []
        else:
            fused, branches = self.rca(f)
        fused_pooled = fused.mean(dim=(2, 3))
        if self.use_rca:
            branch_pooled = [b.mean(dim=(2, 3)) for b in branches]
        else:  # no branches: the branch heads see f' too, so the descriptor keeps its length
            branch_pooled = [fused_pooled] * len(self.permutations)
        head0 = fused_pooled if self.head0 == "fused" else f.mean(dim=(2, 3))
        return fused_pooled, [head0] + branch_pooled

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
        """Descriptor: the 1 + P bottlenecks, each L2-normalised, concatenated (B, 512 (1 + P))."""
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
            "caci": self.caci,
            "share": self.share,
            "share_spatial": self.share != "none",  # the pre-switch key, for older readers
            "permutations": list(self.permutations),
            "rca": self.use_rca,
            "head0": self.head0,
            "freeze_backbone": self.freeze_backbone,
            "backbone_weights": self.weights_origin.as_dict(),
        }


def build_model(config: dict) -> CEUSP:
    """Rebuild a model from :meth:`CEUSP.config` (weights loaded separately).

    Configs written before the ablation switches have none of their keys: they are
    the legacy CACI (``caci="spatial"``), the four permutations, RCA and a fused head 0,
    and ``share_spatial`` says whether the spatial conv was shared.
    """
    share = config.get("share", "spatial" if config.get("share_spatial", True) else "none")
    model = CEUSP(
        num_classes=config["num_classes"],
        backbone=config["backbone"],
        img_size=config["img_size"],
        freeze_backbone=config.get("freeze_backbone", False),
        pretrained=config.get("pretrained"),
        caci=config.get("caci", LEGACY_CACI),
        share=share,
        permutations=tuple(config.get("permutations", PERMUTATIONS)),
        rca=config.get("rca", True),
        head0=config.get("head0", "fused"),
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
