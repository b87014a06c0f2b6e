"""PyTorch device and thread helpers (one home for every layer that needs them)."""
from __future__ import annotations

import os

__all__ = ["resolve_device", "set_threads", "synchronize", "passive_openmp"]

# OpenMP's default wait policy spins on a barrier until every thread of a parallel region arrives. When
# another process holds a core, the thread that lost it holds up every small operator of a training step
# for a scheduler slice: OTF's spin-up at `compare`'s size took over 590 s at 2 threads on 2 cores beside
# one busy process, against 9.6 s at 1 thread (12.3 s at 2 threads with the passive policy). Run alone, the
# passive policy measured the same as the spinning one (quadratic n = 40, N = 10^4: FMF 6.6 s against
# 7.9 s, KRF 22.0 against 24.1, SBF 11.9 against 11.3).
WAIT_POLICY = "PASSIVE"


def passive_openmp() -> bool:
    """Make OpenMP threads sleep, not spin, while they wait (``OMP_WAIT_POLICY``), unless the user set a
    policy. OpenMP reads it when PyTorch loads, so this acts only before ``import torch``; returns
    whether the policy in force is passive (False where torch was imported first with another one)."""
    import sys

    if "torch" not in sys.modules:
        os.environ.setdefault("OMP_WAIT_POLICY", WAIT_POLICY)
    return os.environ.get("OMP_WAIT_POLICY", "").upper() == WAIT_POLICY


def resolve_device(device: str | None) -> str:
    """Check a device name and resolve ``"auto"``, before any expensive work.

    Parameters
    ----------
    device : str or None
        ``"cpu"``, ``"cuda"``, ``"cuda:K"`` or ``"auto"`` (None: auto, CUDA when available).

    Returns
    -------
    str
        A torch device string.

    Raises
    ------
    ValueError
        An unknown name, or a CUDA device that is not present.
    """
    import torch

    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    device = str(device)
    if device == "cpu":
        return device
    if device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit()):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but no CUDA device is available; use device='cpu'")
        if ":" in device and int(device[5:]) >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) present")
        return device
    raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:K' or 'auto', got {device!r}")


def set_threads(n: int | None) -> int:
    """Set PyTorch's intra-op thread count (``None``: all cores); returns the count set."""
    import torch

    if n is not None and (isinstance(n, bool) or int(n) != n or n < 1):
        raise ValueError(f"threads must be an integer >= 1, got {n!r}")
    count = int(n) if n is not None else max(1, os.cpu_count() or 1)
    torch.set_num_threads(count)
    return count


def synchronize(device: str) -> None:
    """Wait for queued CUDA work (timings around an analysis step); a no-op on the CPU."""
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize(device)
