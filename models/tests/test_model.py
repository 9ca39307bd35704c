"""Architecture: shapes, RCA permutation algebra, weight sharing, checkpoint loading."""

from __future__ import annotations

import pytest
import torch

from ceusp.model import CEUSP, PERMUTATIONS, RubiksCubeAttention, inverse_permutation


@pytest.fixture(scope="module")
def model() -> CEUSP:
    torch.manual_seed(0)
    return CEUSP(num_classes=8, backbone="convnext_atto", img_size=64)


def test_forward_shapes(model: CEUSP) -> None:
    x = torch.rand(4, 3, 64, 64)
    model.train()
    out = model.forward_train(x)
    assert len(out.logits) == 5 and all(l.shape == (4, 8) for l in out.logits)
    assert all(b.shape == (4, 512) for b in out.bottlenecks)
    assert out.metric_feature.shape == (4, model.feature_shape[0])
    model.eval()
    with torch.no_grad():
        d = model(x)
    assert d.shape == (4, 2560) == (4, model.descriptor_dim)
    norms = d.view(4, 5, 512).norm(dim=2)
    torch.testing.assert_close(norms, torch.ones(4, 5))
    # The five heads see different inputs, so their parts differ.
    parts = d.view(4, 5, 512)
    assert (parts[:, 0] - parts[:, 1]).abs().max() > 1e-3


def test_img_size_must_fit_stride() -> None:
    with pytest.raises(ValueError, match="multiple of 32"):
        CEUSP(num_classes=2, backbone="convnext_atto", img_size=100)


@pytest.mark.parametrize("order", list(PERMUTATIONS))
def test_permutations_invert_exactly(order: str) -> None:
    x = torch.randn(2, 5, 3, 4)  # C, H, W all different
    perm = PERMUTATIONS[order]
    y = x.permute(perm)
    sizes = {"C": 5, "H": 3, "W": 4}
    assert tuple(y.shape[1:]) == tuple(sizes[a] for a in order)
    assert torch.equal(y.permute(inverse_permutation(perm)), x)


def test_permutations_are_the_papers_four() -> None:
    assert list(PERMUTATIONS) == ["CHW", "HWC", "WCH", "CWH"]
    assert len(set(PERMUTATIONS.values())) == 4


@pytest.mark.parametrize("caci", ["paper", "spatial", "none"])
def test_rca_restores_layout_on_non_square_maps(caci: str) -> None:
    """With every gate forced open (sigmoid -> 1), RCA must return exactly 4 f."""
    rca = RubiksCubeAttention(channels=6, height=3, width=5, caci=caci).eval()
    for branch in rca.branches:
        branch.spatial_bn.weight.data.zero_()
        branch.spatial_bn.bias.data.fill_(50.0)
        if caci == "paper":  # the channel gate too
            branch.channel_mlp[2].weight.data.zero_()
            branch.channel_mlp[2].bias.data.fill_(50.0)
    f = torch.randn(2, 6, 3, 5)
    with torch.no_grad():
        fused, branches = rca(f)
    assert all(b.shape == f.shape for b in branches)
    torch.testing.assert_close(fused, 4 * f)


@pytest.mark.parametrize("caci", ["paper", "spatial", "none"])
def test_rca_gates_are_not_trivial(caci: str) -> None:
    rca = RubiksCubeAttention(channels=6, height=3, width=5, caci=caci).eval()
    f = torch.randn(2, 6, 3, 5)
    with torch.no_grad():
        _, branches = rca(f)
    ratios = [b / f for b in branches]
    assert all(((r > 0) & (r < 1)).all() for r in ratios)  # sigmoid gates strictly inside (0, 1)
    assert not torch.allclose(ratios[0], ratios[3])  # CHW and CWH see transposed planes


def test_spatial_conv_shared_across_branches() -> None:
    shared = RubiksCubeAttention(8, 4, 4, share="spatial")
    separate = RubiksCubeAttention(8, 4, 4, share="none")
    assert len({id(c.spatial) for c in shared.branches}) == 1
    assert len({id(c.spatial) for c in separate.branches}) == 4
    n = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert n(separate) - n(shared) == 3 * 2 * 7 * 7


def test_backbone_checkpoint_loading(tmp_path, model: CEUSP) -> None:
    state = dict(model.backbone.state_dict())
    state["head.fc.weight"] = torch.zeros(1000, 320)  # an ImageNet classifier, dropped on load
    torch.save({"state_dict": state}, tmp_path / "atto.pth")
    loaded = CEUSP(num_classes=3, backbone="convnext_atto", img_size=64, pretrained=tmp_path / "atto.pth")
    for k, v in model.backbone.state_dict().items():
        assert torch.equal(loaded.backbone.state_dict()[k], v)
    with pytest.raises(ValueError, match="does not fit"):
        CEUSP(num_classes=3, backbone="convnext_femto", img_size=64, pretrained=tmp_path / "atto.pth")
