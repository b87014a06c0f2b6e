"""The training loop shared by the learned filters: AdamW, cosine schedule with linear warm-up,
gradient clipping, optional EMA weights and loud failure on a non-finite loss."""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable, Iterable

import torch
from torch import nn

from ..errors import NonFiniteError

__all__ = ["OptimConfig", "EMA", "EarlyStopping", "make_optimizer", "make_schedule", "check_finite", "fit"]


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser settings of one training phase (spin-up or online)."""

    lr: float
    weight_decay: float = 0.0
    warmup_frac: float = 0.0
    grad_clip: float = 0.0        # 0 disables clipping
    schedule: str = "cosine"      # "cosine" (to lr * min_lr_frac) or "constant"
    min_lr_frac: float = 1e-2


def make_optimizer(params: Iterable[nn.Parameter], cfg: OptimConfig) -> torch.optim.Optimizer:
    """AdamW with the fused update where this PyTorch supports it for the parameters' device (on
    the CPU it cuts the optimiser's share of a step for small networks by about a third), else
    the multi-tensor (foreach) update."""
    params = list(params)
    try:
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)


def make_schedule(opt: torch.optim.Optimizer, iters: int, cfg: OptimConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup_frac * iters`` then cosine decay (or constant)."""
    warm = int(round(cfg.warmup_frac * iters))

    def factor(k: int) -> float:
        if k < warm:
            return (k + 1) / warm
        if cfg.schedule == "constant" or iters <= warm:
            return 1.0
        prog = min(1.0, (k - warm) / max(1, iters - warm))
        return cfg.min_lr_frac + (1 - cfg.min_lr_frac) * 0.5 * (1 + math.cos(math.pi * prog))

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def check_finite(loss: torch.Tensor, where: str, step: int, it: int) -> None:
    """Raise :class:`NonFiniteError` naming the filter, analysis step and iteration."""
    if not torch.isfinite(loss).all():
        raise NonFiniteError(f"{where}: non-finite training loss at analysis step {step}, iteration {it}; "
                             "lower the learning rate or enable grad_clip")


class EMA:
    """Exponential moving average of a module's parameters (a frozen copy used for sampling).

    With ``warmup=True`` the decay at the k-th update since :meth:`restart` is
    ``min(decay, (1 + k) / (10 + k))``, so an average restarted before a short training phase
    follows it instead of lagging behind the weights it started from.
    """

    def __init__(self, module: nn.Module, decay: float, *, warmup: bool = False) -> None:
        self.decay, self.warmup, self.count = decay, warmup, 0
        self.module = copy.deepcopy(module).requires_grad_(False)

    def restart(self) -> None:
        self.count = 0

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        k, self.count = self.count, self.count + 1
        decay = min(self.decay, (1.0 + k) / (10.0 + k)) if self.warmup else self.decay
        for pe, p in zip(self.module.parameters(), module.parameters()):
            pe.lerp_(p, 1.0 - decay)
        for be, b in zip(self.module.buffers(), module.buffers()):
            be.copy_(b)


@dataclass
class EarlyStopping:
    """Stop training when a held-out loss has not improved for ``patience`` checks in a row, and
    keep the weights of its best check (so the amount of training follows the data, not a count).

    ``validate()`` returns the held-out loss of the current weights (a fixed set of pairs and fixed
    noise, so that checks differ only by the weights); it runs every ``every`` iterations.
    ``modules`` are what is snapshotted and restored (the trained module and, if kept, its EMA copy).
    After :func:`fit`, ``stopped_at`` is the number of iterations run and ``best_at`` the iteration
    whose weights were kept (``None`` if no check ran).
    """

    validate: Callable[[], float]
    every: int
    patience: int
    modules: tuple[nn.Module, ...] = ()
    best: float = math.inf
    best_at: int | None = None
    stopped_at: int | None = None
    _bad: int = 0
    _state: list | None = None

    def check(self, k: int) -> bool:
        """Evaluate after iteration ``k``; True when training should stop."""
        value = float(self.validate())
        if value < self.best:
            self.best, self.best_at, self._bad = value, k + 1, 0
            self._state = [copy.deepcopy(m.state_dict()) for m in self.modules]
        else:
            self._bad += 1
        return self._bad >= self.patience

    def restore(self) -> None:
        if self._state is not None:
            for m, state in zip(self.modules, self._state):
                m.load_state_dict(state)


def fit(module: nn.Module, loss_fn: Callable[[int], torch.Tensor], iters: int, cfg: OptimConfig, *,
        where: str, step: int, ema: EMA | None = None, stopping: EarlyStopping | None = None) -> list[float]:
    """Minimise ``loss_fn(k)`` (a fresh mini-batch loss at iteration k) for ``iters`` iterations, or
    until ``stopping`` says the held-out loss stopped improving (its best weights are then restored).

    A new optimiser is made for each call (each analysis step), as warm-started online training
    uses other settings than the spin-up. Returns the loss history of the iterations run.
    """
    if iters <= 0:
        return []
    params = [p for p in module.parameters() if p.requires_grad]
    opt = make_optimizer(params, cfg)
    sched = make_schedule(opt, iters, cfg)
    losses = torch.empty(iters)
    ran = iters
    for k in range(iters):
        loss = loss_fn(k)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        sched.step()
        if ema is not None:
            ema.update(module)
        losses[k] = loss.detach()
        if (k & 63) == 63 or k == iters - 1:  # check in blocks: avoids a device sync every iteration
            check_finite(losses[max(0, k - 63):k + 1], where, step, k)
        if stopping is not None and ((k + 1) % stopping.every == 0 or k == iters - 1):
            with torch.no_grad():
                done = stopping.check(k)
            if done:
                check_finite(losses[max(0, k - 63):k + 1], where, step, k)
                ran = k + 1
                break
    if stopping is not None:
        stopping.stopped_at = ran
        stopping.restore()
    return losses[:ran].tolist()
