"""Residual MLPs and the sinusoidal time embedding shared by every learned filter."""
from __future__ import annotations


import torch
from torch import nn

__all__ = ["ACTIVATIONS", "ResidualBlock", "ResMLP", "TimeEmbedding", "ConditionalNet"]

ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU,
               "softplus": nn.Softplus}


def activation(name: str) -> nn.Module:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose from {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


class ResidualBlock(nn.Module):
    """``h + W2 act(W1 norm(h))``: pre-norm residual block, identity-friendly at initialisation."""

    def __init__(self, width: int, act: str = "silu", layernorm: bool = False) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width) if layernorm else nn.Identity()
        self.lin1, self.act, self.lin2 = nn.Linear(width, width), activation(act), nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.lin2(self.act(self.lin1(self.norm(h))))


class ResMLP(nn.Module):
    """Input layer, ``depth`` residual blocks, activation, output layer.

    ``zero_out=True`` zeroes the output layer so a residual map ``x + net`` starts at the
    identity and a velocity field starts at zero.
    """

    def __init__(self, in_dim: int, out_dim: int, *, width: int = 64, depth: int = 2, act: str = "silu",
                 layernorm: bool = False, zero_out: bool = True) -> None:
        super().__init__()
        self.inp = nn.Linear(in_dim, width)
        self.blocks = nn.Sequential(*[ResidualBlock(width, act, layernorm) for _ in range(depth)])
        self.act = activation(act)
        self.out = nn.Linear(width, out_dim)
        if zero_out:
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def features(self, z: torch.Tensor) -> torch.Tensor:
        return self.act(self.blocks(self.inp(z)))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.out(self.features(z))


class TimeEmbedding(nn.Module):
    """Sinusoidal features of ``tau in [0, 1]``: ``cos(w_k s tau), sin(w_k s tau)``,
    ``w_k = P^(-k/(D/2))``. ``scale`` s and ``max_period`` P are set for unit time (notes §2.4):
    the 10 000 period of integer diffusion indices would make every feature nearly constant."""

    def __init__(self, dim: int = 16, scale: float = 100.0, max_period: float = 50.0) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"time embedding dim must be an even integer >= 2, got {dim}")
        half = dim // 2
        freqs = scale * max_period ** (-torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs)
        self.dim = dim

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        arg = tau.reshape(-1, 1) * self.freqs
        return torch.cat([torch.cos(arg), torch.sin(arg)], dim=-1)


class ConditionalNet(nn.Module):
    """A ResMLP on ``concat(x, y[, emb(tau)])``: the conditioning networks of OTF, FMF, SIF, SBF."""

    def __init__(self, dim_x: int, dim_y: int, out_dim: int, *, width: int = 64, depth: int = 2,
                 act: str = "silu", layernorm: bool = False, zero_out: bool = True,
                 time_dim: int = 0, time_scale: float = 100.0, time_max_period: float = 50.0) -> None:
        super().__init__()
        self.embed = TimeEmbedding(time_dim, time_scale, time_max_period) if time_dim else None
        self.net = ResMLP(dim_x + dim_y + time_dim, out_dim, width=width, depth=depth, act=act,
                          layernorm=layernorm, zero_out=zero_out)

    def inputs(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        if y.shape[0] != x.shape[0]:
            y = y.expand(x.shape[0], -1)
        parts = [x, y]
        if self.embed is not None:
            if tau is None:
                raise ValueError("this network needs a time input tau")
            tau = torch.as_tensor(tau, dtype=x.dtype, device=x.device)
            parts.append(self.embed(tau.expand(x.shape[0]) if tau.dim() == 0 else tau))
        return torch.cat(parts, dim=-1)

    def forward(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(self.inputs(x, y, tau))


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


