"""Linear-Gaussian model ``X_t = A X_{t-1} + sigma V``, ``Y_t = H X_t + gamma W`` with an exact
Kalman reference; the model every filter is verified on."""
from __future__ import annotations

import numpy as np

from .base import check_model_numbers, standard_normal
from .gaussian import AdditiveGaussianObservation


class LinearGaussian(AdditiveGaussianObservation):
    """The linear-Gaussian model, whose posterior :meth:`kalman` computes exactly.

    Parameters
    ----------
    dim, obs_dim : int
        State dimension n and observation dimension m.
    A : array_like, optional
        Transition matrix (n, n); default a damped rotation (factor 0.9, angle 0.3) in each pair of
        coordinates.
    H : array_like, optional
        Observation matrix (m, n); default observes the first m coordinates.
    state_std, obs_std, initial_std : float
        Standard deviations sigma, gamma and of the initial law (> 0).
    initial_mean : array_like, optional
        Mean of the initial law (default 0).
    n_steps : int
        Default number of analysis steps.

    Raises
    ------
    ValueError
        A bad dimension, a matrix of the wrong shape or a bad number.
    """

    name = "linear-gaussian"
    reference_method = "kalman"

    def __init__(self, dim: int = 4, obs_dim: int = 2, *, A=None, H=None, state_std: float = 0.5,
                 obs_std: float = 0.5, initial_mean=None, initial_std: float = 1.0, n_steps: int = 20) -> None:
        if isinstance(dim, bool) or int(dim) != dim or dim < 1:
            raise ValueError(f"linear-gaussian model: dim must be an integer >= 1, got {dim!r}")
        if isinstance(obs_dim, bool) or int(obs_dim) != obs_dim or obs_dim < 1:
            raise ValueError(f"linear-gaussian model: obs_dim must be an integer >= 1, got {obs_dim!r}")
        n, m = int(dim), int(obs_dim)
        self.dim_x, self.dim_y, self.n_steps = n, m, int(n_steps)
        if A is None:  # a damped rotation in each pair of coordinates (identity on an odd last one)
            A = np.zeros((n, n))
            for j in range(0, n - 1, 2):
                A[j:j + 2, j:j + 2] = 0.9 * np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
            if n % 2:
                A[-1, -1] = 0.9
        if H is None:  # observe the first m coordinates, wrapping around if m > n
            H = np.zeros((m, n))
            H[np.arange(m), np.arange(m) % n] = 1.0
        self.A, self.H = np.asarray(A, dtype=float), np.asarray(H, dtype=float)
        if self.A.shape != (n, n):
            raise ValueError(f"linear-gaussian model: A must have shape ({n}, {n}), got {self.A.shape}")
        if self.H.shape != (m, n):
            raise ValueError(f"linear-gaussian model: H must have shape ({m}, {n}), got {self.H.shape}")
        n_steps = check_model_numbers("linear-gaussian model", positive={"state_std": state_std, "obs_std": obs_std,
                                      "initial_std": initial_std}, finite={"A": self.A, "H": self.H,
                                      "initial_mean": initial_mean}, n_steps=n_steps)
        self.n_steps = n_steps
        self.state_std, self.obs_std, self.initial_std = float(state_std), float(obs_std), float(initial_std)
        self.initial_mean = np.zeros(n) if initial_mean is None else np.asarray(initial_mean, float).reshape(n)

    def sample_initial(self, n, rng):
        return self.initial_mean + self.initial_std * standard_normal(rng, (n, self.dim_x))

    def transition(self, x, rng):
        x = np.asarray(x, dtype=float)
        return x @ self.A.T + self.state_std * standard_normal(rng, x.shape)

    def h(self, x):
        return np.asarray(x) @ self.H.T

    # -- exact Kalman filter ------------------------------------------------------------------
    def kalman(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact filtering posterior after each observation (the Kalman filter).

        Parameters
        ----------
        observations : numpy.ndarray
            Shape (T, m); a row of NaN is a step without data (prediction only), as in
            :func:`genfilter.assimilate`.

        Returns
        -------
        means : numpy.ndarray
            Shape (T, n).
        covs : numpy.ndarray
            Shape (T, n, n).
        """
        n = self.dim_x
        mean, cov = self.initial_mean.copy(), self.initial_std**2 * np.eye(n)
        Q, R = self.state_std**2 * np.eye(n), self.obs_std**2 * np.eye(self.dim_y)
        means, covs = [], []
        for y in np.asarray(observations, dtype=float):
            mean, cov = self.A @ mean, self.A @ cov @ self.A.T + Q
            if np.isnan(y).all():
                means.append(mean.copy())
                covs.append(cov.copy())
                continue
            S = self.H @ cov @ self.H.T + R
            K = np.linalg.solve(S, self.H @ cov).T
            mean = mean + K @ (y - self.H @ mean)
            cov = (np.eye(n) - K @ self.H) @ cov
            cov = 0.5 * (cov + cov.T)
            means.append(mean.copy())
            covs.append(cov.copy())
        return np.array(means), np.array(covs)

    def config(self):
        return {"name": self.name, "dim": self.dim_x, "obs_dim": self.dim_y, "A": self.A.round(12).tolist(),
                "H": self.H.round(12).tolist(), "state_std": self.state_std, "obs_std": self.obs_std,
                "initial_mean": self.initial_mean.tolist(), "initial_std": self.initial_std,
                "n_steps": self.n_steps}
