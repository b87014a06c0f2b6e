"""Index draws for the independent coupling ``P_Y ⊗ P_X`` (paper ``sec:transport``).

A learned filter pairs each observation ``Y^i`` with a source particle ``X̄ = X^j``, ``j ≠ i``:
pairing a particle with its own observation would sample the joint, not the product, and
break the conditioning. These two draws are the only places that choose ``j``.
"""
from __future__ import annotations

import torch

__all__ = ["independent_pairs", "derangement"]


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
