"""Index draws for the independent coupling ``P_Y ⊗ P_X`` (paper ``sec:transport``).

A learned filter pairs each observation ``Y^i`` with a source particle ``X̄ = X^j``, ``j ≠ i``:
pairing a particle with its own observation would sample the joint, not the product, and
break the conditioning. These two draws are the only places that choose ``j``.
"""
from __future__ import annotations

import torch

__all__ = ["ot_assignment", "independent_pairs", "derangement"]


def independent_pairs(n: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``size`` (capped at n) distinct joint indices ``i`` and source indices ``j``, each ``j``
    uniform over the other ``n - 1`` particles, independently of the others (mini-batches)."""
    if n < 2:
        raise ValueError(f"independent pairs need at least 2 particles, got {n}")
    i = torch.randperm(n, generator=gen, device=gen.device)[:min(size, n)]
    shift = torch.randint(1, n, (len(i),), generator=gen, device=gen.device)
    return i, (i + shift) % n


def derangement(n: int, gen: torch.Generator) -> torch.Tensor:
    """A random permutation ``σ`` of ``range(n)`` without fixed points (a cyclic shift of a random
    order): ``(X^σ(i), Y^i)`` pairs the whole ensemble independently, each particle used once."""
    if n < 2:
        raise ValueError(f"a derangement needs at least 2 particles, got {n}")
    order = torch.randperm(n, generator=gen, device=gen.device)
    sigma = torch.empty_like(order)
    sigma[order] = order.roll(-1)
    return sigma


def ot_assignment(targets: torch.Tensor, sources: torch.Tensor, target_index: torch.Tensor,
                  source_index: torch.Tensor) -> torch.Tensor:
    """The order of ``sources`` that pairs them with ``targets`` at the least total squared distance
    (an exact assignment, scipy's ``linear_sum_assignment``), never pairing a target with a source drawn
    from its own particle (that pair would carry the target's own observation)."""
    from scipy.optimize import linear_sum_assignment

    cost = torch.cdist(targets.double(), sources.double()).pow(2)
    own = target_index[:, None] == source_index[None, :]
    cost = torch.where(own, torch.full_like(cost, float(cost.max()) * 10.0 + 1.0), cost)
    _, cols = linear_sum_assignment(cost.cpu().numpy())
    return torch.as_tensor(cols, device=sources.device)
