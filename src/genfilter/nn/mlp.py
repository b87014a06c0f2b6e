"""Residual MLPs and the sinusoidal time embedding shared by every learned filter.

Besides the values, :class:`ResMLP` pushes tangent vectors through itself in closed form
(forward-mode Jacobian-vector products written out per layer, :meth:`ResMLP.jvp`), so that
:meth:`ConditionalNet.value_and_divergence` gives a network's x-divergence with only first-order
autograd for the parameter gradient (SBF's implicit score matching).
"""
from __future__ import annotations


import torch
from torch import nn

__all__ = ["ACTIVATIONS", "ResidualBlock", "ResMLP", "TimeEmbedding", "ConditionalNet", "CoordinatewiseNet",
           "LocalNet", "count_parameters"]

ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU,
               "softplus": nn.Softplus}


def activation(name: str) -> nn.Module:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose from {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


def _act_and_slope(module: nn.Module, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An elementwise activation and its derivative at ``u`` (closed forms of torch's modules)."""
    if isinstance(module, nn.SiLU):
        s = torch.sigmoid(u)
        return u * s, s * (1 + u * (1 - s))
    if isinstance(module, nn.Tanh):
        t = torch.tanh(u)
        return t, 1 - t * t
    if isinstance(module, nn.Softplus):
        return module(u), torch.sigmoid(u * module.beta).where(u * module.beta <= module.threshold,
                                                               torch.ones_like(u))
    if isinstance(module, nn.GELU) and module.approximate == "none":
        cdf = 0.5 * (1 + torch.erf(u * 0.7071067811865476))
        return u * cdf, cdf + u * torch.exp(-0.5 * u * u) * 0.3989422804014327
    if isinstance(module, nn.ELU):
        e = torch.expm1(u.clamp(max=0)) * module.alpha
        return torch.where(u > 0, u, e), torch.where(u > 0, torch.ones_like(u), e + module.alpha)
    if isinstance(module, nn.ReLU):
        return torch.relu(u), (u > 0).to(u.dtype)
    raise ValueError(f"no closed-form derivative for activation {type(module).__name__}")


def _norm_and_tangent(norm: nn.Module, h: torch.Tensor, th: torch.Tensor):
    """LayerNorm (or identity) output and its tangent; ``th`` has a probe axis: (B, P, W)."""
    if isinstance(norm, nn.Identity):
        return h, th
    mu = h.mean(-1, keepdim=True)
    c = h - mu
    sd = torch.sqrt((c * c).mean(-1, keepdim=True) + norm.eps)
    xhat = c / sd
    dc = th - th.mean(-1, keepdim=True)
    dxhat = (dc - xhat[:, None, :] * (xhat[:, None, :] * dc).mean(-1, keepdim=True)) / sd[:, None, :]
    w = norm.weight if norm.weight is not None else 1.0
    b = norm.bias if norm.bias is not None else 0.0
    return xhat * w + b, dxhat * w


class ResidualBlock(nn.Module):
    """``h + W2 act(W1 norm(h))``: pre-norm residual block, identity-friendly at initialisation."""

    def __init__(self, width: int, act: str = "silu", layernorm: bool = False) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width) if layernorm else nn.Identity()
        self.lin1, self.act, self.lin2 = nn.Linear(width, width), activation(act), nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.lin2(self.act(self.lin1(self.norm(h))))

    def jvp(self, h: torch.Tensor, th: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The block's output and the tangents ``th`` (B, P, W) pushed through it."""
        u, tu = _norm_and_tangent(self.norm, h, th)
        a, slope = _act_and_slope(self.act, self.lin1(u))
        ta = (tu @ self.lin1.weight.t()) * slope[:, None, :]
        return h + self.lin2(a), th + ta @ self.lin2.weight.t()


class ResMLP(nn.Module):
    """Input layer, ``depth`` residual blocks, activation, output layer.

    ``zero_out=True`` zeroes the output layer so a residual map ``x + net`` starts at the
    identity and a velocity field starts at zero. ``linear=True`` adds an affine path from the
    input straight to the output (zero at initialisation): an affine function, such as the
    transport between Gaussians, is then exact, and the MLP only has to learn what is not affine.
    """

    def __init__(self, in_dim: int, out_dim: int, *, width: int = 64, depth: int = 2, act: str = "silu",
                 layernorm: bool = False, zero_out: bool = True, linear: bool = False) -> None:
        super().__init__()
        self.skip = nn.Linear(in_dim, out_dim) if linear else None
        if self.skip is not None:
            nn.init.zeros_(self.skip.weight)
            nn.init.zeros_(self.skip.bias)
        self.width = width
        self.inp = nn.Linear(in_dim, width)
        self.blocks = nn.Sequential(*[ResidualBlock(width, act, layernorm) for _ in range(depth)])
        self.act = activation(act)
        self.out = nn.Linear(width, out_dim)
        if zero_out:
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def features(self, z: torch.Tensor) -> torch.Tensor:
        """The last hidden layer (after the final activation): what the output layer reads."""
        return self.act(self.blocks(self.inp(z)))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        out = self.out(self.features(z))
        return out if self.skip is None else out + self.skip(z)

    def jvp(self, z: torch.Tensor, tz: torch.Tensor | None = None, *,
            k: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f(z), J v)`` for tangents ``v`` of the first ``k`` inputs, the others held fixed.

        ``tz`` (B, P, k) holds P tangent vectors per row; ``None`` uses the k unit vectors
        (``P = k``, so ``J v`` is the (B, k, out) transposed Jacobian block). Returns the output
        (B, out) and ``J v`` (B, P, out), differentiable by first-order autograd.
        """
        if tz is None and k is None:
            raise ValueError("jvp needs tangents tz or the number k of differentiated inputs")
        k = tz.shape[-1] if tz is not None else k
        w = self.inp.weight[:, :k]                                   # (W, k)
        th = w.t().unsqueeze(0).expand(z.shape[0], k, -1) if tz is None else tz @ w.t()
        h = self.inp(z)
        for block in self.blocks:
            h, th = block.jvp(h, th)
        f, slope = _act_and_slope(self.act, h)
        out, jv = self.out(f), (th * slope[:, None, :]) @ self.out.weight.t()
        if self.skip is not None:
            ws = self.skip.weight[:, :k]                             # (out, k)
            out = out + self.skip(z)
            jv = jv + (ws.t().unsqueeze(0) if tz is None else tz @ ws.t())
        return out, jv


class TimeEmbedding(nn.Module):
    """Sinusoidal features of ``tau in [0, 1]``: ``cos(w_k s tau), sin(w_k s tau)``,
    ``w_k = P^(-k/(D/2))``. ``scale`` s and ``max_period`` P are set for unit time:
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


def time_features(tau, embed: "TimeEmbedding", x: torch.Tensor) -> torch.Tensor:
    """``embed(tau)`` for each of x's B rows, (B, time_dim): ``tau`` a scalar or (B,), required."""
    if tau is None:
        raise ValueError("this network needs a time input tau")
    tau = torch.as_tensor(tau, dtype=x.dtype, device=x.device)
    return embed(tau.expand(x.shape[0]) if tau.dim() == 0 else tau)


def conditional_inputs(x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None,
                       embed: "TimeEmbedding | None") -> torch.Tensor:
    """``concat(x, y[, embed(tau)])``, one row per particle: a single row of ``y`` is broadcast, and
    ``tau`` (a scalar or (B,)) is needed where the network has a time embedding."""
    if y.shape[0] != x.shape[0]:
        y = y.expand(x.shape[0], -1)
    parts = [x, y]
    if embed is not None:
        parts.append(time_features(tau, embed, x))
    return torch.cat(parts, dim=-1)


class ConditionalNet(nn.Module):
    """A ResMLP on ``concat(x, y[, emb(tau)])``: the conditioning networks of OTF, FMF, SIF, SBF.

    Called as ``net(x, y[, tau])``: x (B, dim_x), y (B or 1, dim_y; one row is broadcast), tau a
    scalar or (B,). :meth:`features` and :meth:`head` split the call for filters that read the
    hidden layer with heads of their own; :meth:`value_and_divergence` adds the x-divergence.
    """

    def __init__(self, dim_x: int, dim_y: int, out_dim: int, *, width: int = 64, depth: int = 2,
                 act: str = "silu", layernorm: bool = False, zero_out: bool = True, linear: bool = False,
                 time_dim: int = 0, time_scale: float = 100.0, time_max_period: float = 50.0) -> None:
        super().__init__()
        self.dim_x, self.dim_y, self.out_dim, self.width = dim_x, dim_y, out_dim, width
        self.embed = TimeEmbedding(time_dim, time_scale, time_max_period) if time_dim else None
        self.net = ResMLP(dim_x + dim_y + time_dim, out_dim, width=width, depth=depth, act=act,
                          layernorm=layernorm, zero_out=zero_out, linear=linear)

    def inputs(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        return conditional_inputs(x, y, tau, self.embed)

    def features(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        """The hidden features (B, width) that the output head reads."""
        return self.net.features(self.inputs(x, y, tau))

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """The output layer on :meth:`features`: ``head(features(x, y, tau)) == net(x, y, tau)``
        (for a network without the affine path, which reads the inputs, not the features)."""
        if self.net.skip is not None:
            raise ValueError("head() cannot add the affine path of a linear=True network: call the network")
        return self.net.out(h)

    def forward(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(self.inputs(x, y, tau))

    def value_and_divergence(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None,
                             probes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(net(x, y, tau), ∇_x · net)`` for a network whose output has x's size.

        ``probes=None`` pushes the dim_x unit vectors (the exact trace); Rademacher ``probes``
        (B, P, dim_x) give Hutchinson's unbiased estimate ``mean_p v_pᵀ J v_p``.
        """
        if self.out_dim != self.dim_x:
            raise ValueError(f"a divergence needs out_dim == dim_x, got {self.out_dim} and {self.dim_x}")
        out, jv = self.net.jvp(self.inputs(x, y, tau), probes, k=self.dim_x)
        if probes is None:
            return out, torch.diagonal(jv, dim1=1, dim2=2).sum(-1)
        return out, (jv * probes).sum(-1).mean(-1)


class CoordinatewiseNet(nn.Module):
    """One ResMLP that answers for one state coordinate at a time: row ``(x, y, emb(τ), e_k)`` gives the
    ``per_coord`` outputs of coordinate ``k`` (``e_k`` the one-hot of k), as KRF's trunk does.

    A shared network of width w spreads one hidden layer over all n outputs; here each output has the
    whole hidden layer, and the one-hot selects which function it computes. Where the pairs are few for
    the number of inputs (quadratic n = 30, N = 10^3), the shared layer could not be made wide enough for
    n outputs without overfitting, and this one could (docs/notes/few-pairs.md). The price is n rows per particle: n times the arithmetic of a shared network of the same width.
    Returns (B, n, per_coord).
    """

    def __init__(self, dim_x: int, dim_y: int, per_coord: int, *, width: int = 64, depth: int = 2,
                 act: str = "silu", layernorm: bool = False, time_dim: int = 0, time_scale: float = 100.0,
                 time_max_period: float = 50.0) -> None:
        super().__init__()
        self.dim_x, self.dim_y, self.width = dim_x, dim_y, width
        self.embed = TimeEmbedding(time_dim, time_scale, time_max_period) if time_dim else None
        self.net = ResMLP(dim_x + dim_y + time_dim + dim_x, per_coord, width=width, depth=depth, act=act,
                          layernorm=layernorm, zero_out=True)
        self.register_buffer("onehot", torch.eye(dim_x))

    def forward(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        B, n = x.shape
        z = conditional_inputs(x, y, tau, self.embed)
        rows = torch.cat([z[:, None, :].expand(B, n, z.shape[1]), self.onehot.expand(B, n, n)], dim=-1)
        return self.net(rows)


class LocalNet(nn.Module):
    """One ResMLP shared by every state coordinate, reading only its neighbourhood: row ``k`` is
    ``(x[x_table[k]], y[y_table[k]], masks, emb(τ))`` and gives the ``per_coord`` outputs of coordinate k.

    The local counterpart of :class:`CoordinatewiseNet` for models that declare positions: a coordinate's
    field sees the state and the observations within a radius (the tables of
    :meth:`genfilter.structure.Structure.neighbourhoods`, -1 where a row is shorter), so its inputs do
    not grow with n, and every particle gives n training rows of one small function, which is what lets
    N = 100 pairs fit a field in n = 40 dimensions. On a regular ring (Lorenz-96) the rows are alike and
    the sharing is exact; elsewhere ``coordinate_input`` adds the one-hot of k. Returns (B, n, per_coord).
    """

    def __init__(self, x_table, y_table, dim_y: int, per_coord: int, *, width: int = 64, depth: int = 2, act: str = "silu",
                 layernorm: bool = False, time_dim: int = 0, time_scale: float = 100.0, time_max_period: float = 50.0,
                 coordinate_input: bool = False) -> None:
        super().__init__()
        xt, yt = torch.as_tensor(x_table, dtype=torch.long), torch.as_tensor(y_table, dtype=torch.long)
        self.dim_x, self.width = xt.shape[0], width
        # a pad index points at an appended zero column; the masks say which entries are real
        self.register_buffer("x_index", torch.where(xt < 0, torch.full_like(xt, xt.shape[0]), xt))
        self.register_buffer("y_index", torch.where(yt < 0, torch.full_like(yt, dim_y), yt))
        masks = [m.float() for m in (xt >= 0, yt >= 0) if not bool(m.all())]
        self.register_buffer("masks", torch.cat(masks, dim=1) if masks else torch.zeros(xt.shape[0], 0))
        self.register_buffer("onehot", torch.eye(self.dim_x) if coordinate_input else torch.zeros(self.dim_x, 0))
        # where coordinate k itself sits in its row (-1 if a row leaves it out): the divergence's column
        own = xt == torch.arange(self.dim_x)[:, None]
        if not bool(own.any(1).all()):
            raise ValueError("every row of x_table must hold its own coordinate (distance 0 is within any radius)")
        self.register_buffer("self_column", own.float().argmax(1))
        self.embed = TimeEmbedding(time_dim, time_scale, time_max_period) if time_dim else None
        inputs = xt.shape[1] + yt.shape[1] + self.masks.shape[1] + self.onehot.shape[1] + time_dim
        self.net = ResMLP(inputs, per_coord, width=width, depth=depth, act=act, layernorm=layernorm, zero_out=True)

    def rows(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        """The (B, n, inputs) rows: the x neighbourhood first (so a Jacobian in it is the first columns)."""
        B, n = x.shape
        if y.shape[0] != B:
            y = y.expand(B, -1)
        parts = [torch.cat([x, x.new_zeros(B, 1)], dim=1)[:, self.x_index],
                 torch.cat([y, y.new_zeros(B, 1)], dim=1)[:, self.y_index],
                 self.masks.expand(B, n, -1), self.onehot.expand(B, n, -1)]
        if self.embed is not None:
            emb = time_features(tau, self.embed, x)
            parts.append(emb[:, None, :].expand(B, n, emb.shape[1]))
        return torch.cat(parts, dim=-1)

    def forward(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(self.rows(x, y, tau))

    def value_and_divergence(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None,
                             probes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f (B, n), ∇_x · f (B,))`` of a one-output field (``per_coord=1``), the divergence exact.

        f_k reads x_k at one column of its own row, so ``∂f_k/∂x_k`` is that row's derivative in that
        column: one forward-mode tangent per row, whatever n (``probes`` is accepted and ignored)."""
        B, n = x.shape
        r = self.rows(x, y, tau).reshape(B * n, -1)
        kx = self.x_index.shape[1]
        tangent = torch.nn.functional.one_hot(self.self_column, kx).to(r.dtype)       # (n, kx)
        out, jv = self.net.jvp(r, tangent.repeat(B, 1)[:, None, :])
        return out.reshape(B, n), jv.reshape(B, n).sum(-1)


class LocalField(nn.Module):
    """A one-output :class:`LocalNet` as a field over the state, ``f(x, y[, tau])`` (B, n): a map's
    displacement or a bridge's drift; ``summed``: the scalar ``sum_k f_k(x_N(k), y_N(k))`` (B, 1), a
    critic that sees only the neighbourhoods' joint laws."""

    def __init__(self, net: LocalNet, summed: bool = False) -> None:
        super().__init__()
        self.net, self.summed = net, summed

    def forward(self, x: torch.Tensor, y: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        out = self.net(x, y, tau)[..., 0]
        return out.sum(-1, keepdim=True) if self.summed else out

    def value_and_divergence(self, x, y, tau=None, probes=None):
        """The field and its exact x-divergence (:meth:`LocalNet.value_and_divergence`)."""
        if self.summed:
            raise ValueError("a summed (scalar) field has no divergence")
        return self.net.value_and_divergence(x, y, tau)


def count_parameters(module: nn.Module) -> int:
    """The number of trainable and frozen scalars of ``module``."""
    return sum(p.numel() for p in module.parameters())
