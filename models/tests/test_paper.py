"""The paper's details, pinned directly (models/tools/mutate.py checks that each one can fail).

Values are the paper's (shared/reference/ceusp-paper.tex): Implementation Details (SGD,
learning rates, schedule, batch), the loss section (m = 0.3, L = L_rpt + L_mtc + L_kl),
DSS (50/25/25 GDS/FSS/RS, then 25/50/25 from epoch 20, similarities every 6 epochs),
CACI (Eq. 4 channel attention + CBAM spatial attention, applied to the rotated map).
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from ceusp.losses import ceusp_loss, hard_triplet_loss, symmetric_kl
from ceusp.model import CACI, CEUSP, SharedSpatialConv, TrainOutput
from ceusp.sampling import DSSConfig, DynamicSampler, feature_neighbours
from ceusp.train import build_parser, resolve, train_step


def _caci(variant: str, channels: int = 6) -> CACI:
    """A CACI in eval mode with non-trivial BatchNorm statistics (so BN is no identity)."""
    torch.manual_seed(0)
    caci = CACI(channels, SharedSpatialConv(), variant).eval()
    for bn in (caci.cross_channel[1], caci.spatial_bn):
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.data.uniform_(0.5, 1.5)
        bn.bias.data.uniform_(-0.2, 0.2)
    return caci


def _by_hand(caci: CACI, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """M_c and M_s from the module's weights, written out with functional ops."""
    mlp0, mlp2 = caci.channel_mlp[0], caci.channel_mlp[2]
    pooled = x.mean(dim=(2, 3), keepdim=True)
    mc = torch.sigmoid(F.conv2d(F.relu(F.conv2d(pooled, mlp0.weight, mlp0.bias)), mlp2.weight, mlp2.bias))
    bn = caci.cross_channel[1]
    z = F.relu(F.batch_norm(F.conv2d(x * mc, caci.cross_channel[0].weight), bn.running_mean, bn.running_var,
                            bn.weight, bn.bias, eps=bn.eps))
    zpool = torch.cat([z.mean(dim=1, keepdim=True), z.amax(dim=1, keepdim=True)], dim=1)
    conv = caci.spatial.conv
    sbn = caci.spatial_bn
    ms = torch.sigmoid(F.batch_norm(F.conv2d(zpool, conv.weight, padding=conv.padding), sbn.running_mean,
                                    sbn.running_var, sbn.weight, sbn.bias, eps=sbn.eps))
    return mc, ms


def test_paper_caci_gate_is_channel_then_spatial_attention() -> None:
    """Paper CACI: x * M_c * M_s, M_s computed on the channel-refined, 1x1-mixed map (CBAM's order)."""
    caci = _caci("paper")
    x = torch.randn(2, 6, 5, 4)
    with torch.no_grad():
        gate = caci(x)
        mc, ms = _by_hand(caci, x)
    assert gate.shape == x.shape
    torch.testing.assert_close(gate, mc * ms, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(gate * x, x * mc * ms, rtol=1e-5, atol=1e-6)


def test_legacy_caci_gate_is_the_spatial_map_alone() -> None:
    """The pre-switch variant (the bundled model): gate M_s (B, 1, d1, d2), M_c inside it only."""
    caci = _caci("spatial")
    x = torch.randn(2, 6, 5, 4)
    with torch.no_grad():
        gate = caci(x)
        _, ms = _by_hand(caci, x)
    assert gate.shape == (2, 1, 5, 4)
    torch.testing.assert_close(gate, ms, rtol=1e-5, atol=1e-6)


def test_paper_caci_weights_channels() -> None:
    """An input in which only one channel differs: the paper gate scales channels apart
    (channel weights reach the output), the legacy gate cannot."""
    x = torch.rand(1, 1, 5, 4).repeat(1, 6, 1, 1) + 0.5
    x[:, 2] *= 3.0
    with torch.no_grad():
        paper = _caci("paper")(x)  # the per-element factor the branch applies to x
        legacy = _caci("spatial")(x).expand_as(x)
        mc, _ = _by_hand(_caci("paper"), x)
    spread = lambda g: (g.amax(dim=1) - g.amin(dim=1)).min()  # noqa: E731  across channels, at every place
    assert spread(paper) > 1e-3 and spread(legacy) == 0
    # The channel profile of the factor is M_c's, at every place (rank one: M_c[c] * M_s[h, w]).
    profile = paper / paper[:, :1]
    torch.testing.assert_close(profile, (mc / mc[:, :1]).expand_as(profile), rtol=1e-5, atol=1e-6)


def test_paper_caci_weights_places() -> None:
    """The spatial map reaches the output too: the factor varies over the plane at a fixed channel."""
    x = torch.randn(1, 6, 5, 4)
    with torch.no_grad():
        gate = _caci("paper")(x)
    assert (gate.amax(dim=(2, 3)) - gate.amin(dim=(2, 3))).min() > 1e-3


@pytest.mark.parametrize("variant", ["paper", "spatial"])
def test_cross_channel_1x1_path_is_used(variant: str) -> None:
    caci = _caci(variant)
    x = torch.randn(2, 6, 5, 4)
    with torch.no_grad():
        before = caci(x)
        caci.cross_channel[0].weight.mul_(-1.0)
        after = caci(x)
    assert (before - after).abs().max() > 1e-3


def test_head0_sees_the_fused_rca_output() -> None:
    """Head 0's input is GAP(f'), f' = sum of the restored branches; head k's is GAP(f_k'')."""
    torch.manual_seed(0)
    model = CEUSP(4, "convnext_atto", 64).eval()
    seen = []
    hooks = [h.fc.register_forward_hook(lambda _m, args, _out: seen.append(args[0])) for h in model.heads]
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        model(x)
        f = model.features(x)
        fused, branches = model.rca(f)
    for h in hooks:
        h.remove()
    torch.testing.assert_close(fused, sum(branches))
    torch.testing.assert_close(seen[0], fused.mean(dim=(2, 3)))
    assert (seen[0] - f.mean(dim=(2, 3))).abs().max() > 1e-3  # not the backbone's GAP
    for k, branch in enumerate(branches, start=1):
        torch.testing.assert_close(seen[k], branch.mean(dim=(2, 3)))


def test_loss_is_the_plain_sum_of_ce_triplet_and_symmetric_kl() -> None:
    """L = L_rpt + L_mtc + L_kl, each with weight 1; KL by the paper's formula, both directions."""
    torch.manual_seed(0)
    b, classes = 4, 6
    labels = torch.arange(b)
    logits = [torch.randn(2 * b, classes) * 2 for _ in range(5)]
    out = TrainOutput(logits, [torch.randn(2 * b, 8)] * 5, torch.randn(2 * b, 16))
    parts = ceusp_loss(out, labels)
    both = torch.cat([labels, labels])
    ce = sum(F.cross_entropy(lg[:b], labels) + F.cross_entropy(lg[b:], labels) for lg in logits)
    kl = 0.0
    for lg in logits:
        pd, ps = lg[:b].softmax(1), lg[b:].softmax(1)
        kl = kl + ((pd * (pd / ps).log()).sum(1) + (ps * (ps / pd).log()).sum(1)).mean()
    tri = hard_triplet_loss(out.metric_feature, both, 0.3)
    assert float(kl) > 0.5  # the KL term is not negligible here
    assert parts["kl"].item() == pytest.approx(float(kl), rel=1e-5)
    assert parts["ce"].item() == pytest.approx(float(ce), rel=1e-5)
    assert parts["loss"].item() == pytest.approx(float(ce + tri + kl), rel=1e-5)


def test_fss_picks_the_most_similar_locations() -> None:
    """FSS neighbours of location i: satellite descriptors most similar to i's drone descriptor, best first."""
    rng = np.random.default_rng(0)
    n, d = 6, 6
    drone = np.eye(n, d)
    # Satellite j is a mix of drone directions; its cosine to drone i is sim[i, j].
    sim = rng.permutation(np.linspace(0.05, 0.95, n * n)).reshape(n, n)
    satellite = sim.T.copy()  # satellite[j] . drone[i] = sim[i, j]
    table = feature_neighbours(drone, satellite, k=3)
    cos = drone @ (satellite / np.linalg.norm(satellite, axis=1, keepdims=True)).T
    for i in range(n):
        row = cos[i].copy()
        row[i] = -np.inf  # not itself
        assert list(table[i]) == list(np.argsort(-row)[:3]), i
    sampler = DynamicSampler(n, None, DSSConfig(batch_size=2, neighbours=3))
    sampler.set_features(drone, satellite)
    assert np.array_equal(sampler.fss, table)


def _paper_args():
    return resolve(build_parser().parse_args(["--data", "d", "--out", "o", "--preset", "paper"]))


def test_paper_preset_is_the_papers_setup() -> None:
    """Implementation Details: SGD momentum 0.9, wd 5e-4, batch 32, lr 0.003 backbone / 0.01 rest,
    x0.1 at epochs 70 and 110, 120 epochs, 256 px, ConvNeXt-T; fp32."""
    a = _paper_args()
    assert (a.backbone, a.img_size, a.epochs) == ("convnext_tiny", 256, 120)
    assert (a.lr_backbone, a.lr_rest) == (0.003, 0.01)
    assert (a.momentum, a.weight_decay, a.batch_size) == (0.9, 5e-4, 32)
    assert (tuple(a.milestones), a.gamma, a.warmup_epochs) == ((70, 110), 0.1, 0)
    assert a.bf16 is False and a.pad == 10
    assert (a.caci, a.share, a.rca, a.head0, a.permutations) == ("paper", "spatial", True, "fused",
                                                                  ("CHW", "HWC", "WCH", "CWH"))


def test_triplet_margin_is_0_3_everywhere() -> None:
    assert _paper_args().margin == 0.3
    for fn in (hard_triplet_loss, ceusp_loss, train_step):
        assert inspect.signature(fn).parameters["margin"].default == 0.3, fn.__name__
    labels = torch.tensor([0, 1, 0, 1])
    bad = torch.tensor([[1.0, 0], [0, 1.0], [0, 1.0], [1.0, 0]])  # d(a, p) = 1, d(a, n) = 0
    assert hard_triplet_loss(bad, labels).item() == pytest.approx(1.3, abs=1e-6)


def test_dss_schedule_is_the_papers() -> None:
    """50% GDS / 25% FSS / 25% RS early, 25 / 50 / 25 from epoch 20; similarities every 6 epochs."""
    a = _paper_args()
    for early, late in ((a.dss_early, a.dss_late), (DSSConfig().early, DSSConfig().late)):
        assert tuple(early) == (0.5, 0.25, 0.25) and tuple(late) == (0.25, 0.5, 0.25)
    assert (a.dss_start, a.fss_every) == (20, 6) == (DSSConfig().start_epoch, DSSConfig().fss_every)


def test_symmetric_kl_is_both_directions() -> None:
    a, b = torch.randn(3, 5), torch.randn(3, 5)
    assert symmetric_kl(a, b).item() == pytest.approx(symmetric_kl(b, a).item(), rel=1e-5)
