"""The quadratic-observation benchmark (paper ``sec:dynamic``, ``eq:dynamic``), any even dimension.

``X_t = F X_{t-1} + sigma V``, ``Y_t = (x_1^2, x_3^2, ...) + gamma W`` with
``F = kron(I_b, [[a, -c], [c, a]])``, ``a = 0.9 * 0.99``, ``c = sqrt(1 - 0.9^2)``,
``sigma^2 = gamma^2 = 0.1``, ``X_0 ~ N(0, I)``. Each observation sees one coordinate of its
2-D block up to sign, so the posterior is bimodal in every block; blocks are independent,
which gives the block-wise SIR reference.
"""
from __future__ import annotations

import math

import numpy as np

from .base import check_model_numbers, standard_normal
from .gaussian import AdditiveGaussianObservation


class Quadratic(AdditiveGaussianObservation):
    """Rotating 2x2 blocks observed through squares: ``y_j = x_{2j}^2 + noise``.

    Each block's posterior is bimodal (the sign of its unobserved coordinate); the blocks are
    independent, so the reference is a block-wise SIR.

    Parameters
    ----------
    dim : int
        State dimension n, even (n/2 observations).
    a, c : float
        The block ``[[a, -c], [c, a]]`` of the linear transition.
    state_std, obs_std, initial_std : float
        Standard deviations of the model noise, the observation noise and the initial law (> 0).
    n_steps : int
        Default number of analysis steps.

    Raises
    ------
    ValueError
        An odd or too small ``dim``, a non-positive std or a non-finite number.
    """

    name = "quadratic"
    reference_method = "block-sir"

    def __init__(self, dim: int = 10, *, a: float = 0.9 * 0.99, c: float = math.sqrt(1 - 0.9**2),
                 state_std: float = math.sqrt(0.1), obs_std: float = math.sqrt(0.1),
                 initial_std: float = 1.0, n_steps: int = 20) -> None:
        if isinstance(dim, bool) or int(dim) != dim or dim < 2 or dim % 2:
            raise ValueError(f"quadratic model: dim must be an even integer >= 2, got {dim!r}")
        n_steps = check_model_numbers("quadratic model", positive={"state_std": state_std, "obs_std": obs_std,
                                      "initial_std": initial_std}, finite={"a": a, "c": c}, n_steps=n_steps)
        self.dim_x, self.dim_y = int(dim), int(dim) // 2
        self.a, self.c = float(a), float(c)
        self.state_std, self.obs_std, self.initial_std = float(state_std), float(obs_std), float(initial_std)
        self.n_steps = int(n_steps)
        self.block = np.array([[self.a, -self.c], [self.c, self.a]])
        # y sees x_1^2, x_3^2, ...: each block's posterior has two modes of opposite sign; the sign of
        # the unobserved coordinate of each block tells them apart
        # (a range, not a tuple: at n = 10^9 a tuple took a minute and gigabytes before the size check)
        self.mode_coordinates = range(1, self.dim_x, 2)

    @property
    def F(self) -> np.ndarray:
        """The dense (n, n) transition matrix, built on request (``transition`` applies the 2x2 blocks)."""
        return np.kron(np.eye(self.dim_y), self.block)

    def sample_initial(self, n, rng):
        return self.initial_std * standard_normal(rng, (n, self.dim_x))

    def transition(self, x, rng):
        x = np.asarray(x, dtype=float)
        b = x.reshape(len(x), -1, 2)  # (N, blocks, 2): apply the 2x2 block without a dense matmul
        fx = np.einsum("ij,nbj->nbi", self.block, b).reshape(x.shape)
        return fx + self.state_std * standard_normal(rng, x.shape)

    def h(self, x):
        return np.asarray(x)[:, 0::2] ** 2

    def config(self):
        return {"name": self.name, "dim": self.dim_x, "a": self.a, "c": self.c, "state_std": self.state_std,
                "obs_std": self.obs_std, "initial_std": self.initial_std, "n_steps": self.n_steps}

    def block_models(self):
        sub = Quadratic(2, a=self.a, c=self.c, state_std=self.state_std, obs_std=self.obs_std,
                        initial_std=self.initial_std, n_steps=self.n_steps)
        return [(np.array([2 * j, 2 * j + 1]), np.array([j]), sub) for j in range(self.dim_y)]
