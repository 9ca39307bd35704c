"""CEUSP's training objective: L = L_rpt + L_mtc + L_kl (a plain sum, as in the paper).

* L_rpt: cross-entropy of every head on both views (summed over heads and views,
  as the multi-classifier baselines do).
* L_mtc: batch-hard triplet loss, margin 0.3, on GAP of the fused RCA output.
  The paper writes D as "cosine similarity" in ``max(0, D(a,p) - D(a,n) + m)``,
  which only makes sense for a *distance*; we use the cosine distance
  ``1 - cos(a, b)``. Anchors are all 2B images (drone and satellite), positives
  share the location label, so every anchor's hardest positive is cross-view.
* L_kl: symmetric KL between the drone and satellite class distributions of
  the same pair, for each head (summed over heads), batch-mean. Gradients flow
  into both sides (mutual learning, neither view is a fixed teacher).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from .model import TrainOutput


def hard_triplet_loss(features: torch.Tensor, labels: torch.Tensor, margin: float = 0.3) -> torch.Tensor:
    """Batch-hard triplet loss with cosine distance; anchors without a positive or negative are skipped."""
    z = F.normalize(features.float(), dim=1)
    dist = 1.0 - z @ z.t()
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(len(labels), dtype=torch.bool, device=labels.device)
    positive = same & ~eye
    valid = positive.any(dim=1) & (~same).any(dim=1)
    if not valid.any():
        return dist.new_zeros(())
    hardest_pos = dist.masked_fill(~positive, float("-inf")).amax(dim=1)
    hardest_neg = dist.masked_fill(same, float("inf")).amin(dim=1)
    return F.relu(hardest_pos - hardest_neg + margin)[valid].mean()


def symmetric_kl(logits_a: torch.Tensor, logits_b: torch.Tensor) -> torch.Tensor:
    """KL(p_a || p_b) + KL(p_b || p_a) of softmax distributions, batch-mean."""
    log_a = F.log_softmax(logits_a.float(), dim=1)
    log_b = F.log_softmax(logits_b.float(), dim=1)
    kl_ab = F.kl_div(log_b, log_a, log_target=True, reduction="batchmean")
    kl_ba = F.kl_div(log_a, log_b, log_target=True, reduction="batchmean")
    return kl_ab + kl_ba


def ceusp_loss(
    out: TrainOutput,
    labels: torch.Tensor,
    margin: float = 0.3,
    gather: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> dict[str, torch.Tensor]:
    """Loss for a batch laid out as [drone_0..drone_{B-1}, sat_0..sat_{B-1}].

    ``labels`` has length B (pair i is location ``labels[i]``). ``gather`` (a data-parallel
    run: ``ceusp.distributed.gather``) makes the triplet loss mine over every rank's batch.
    Returns the total and its three parts (for logging).
    """
    b = len(labels)
    both = torch.cat([labels, labels])
    ce = sum(F.cross_entropy(logits.float(), both) * 2 for logits in out.logits)
    kl = sum(symmetric_kl(logits[:b], logits[b:]) for logits in out.logits)
    features = out.metric_feature
    if gather is not None:
        features, both = gather(features), gather(both)
    tri = hard_triplet_loss(features, both, margin)
    return {"loss": ce + tri + kl, "ce": ce, "triplet": tri, "kl": kl}
