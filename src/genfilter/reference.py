"""Reference posteriors (DESIGN §6): exact Kalman, block-wise SIR, large-ensemble SIR.

A :class:`Reference` holds, for every analysis step, the marginal quantile functions of the
reference posterior (``quantiles``, (T, Q, n), each column the quantile function at midpoints
``(j + 1/2)/Q`` of the *weighted, pre-resampling* cloud), a joint sample (``samples``, (T, S, n),
shuffled resampled draws, for plots and joint checks) and its weighted mean and covariance.
aa-SW2 only depends on marginals, so the quantile table is the whole reference for the metric:
it uses every reference particle (not a 2000-particle subsample) and stores 10^6-particle clouds
in a few megabytes. References are cached on disk keyed by model, observations, method, size
and seed, so a 10^6-particle Lorenz-63 SIR is computed once.
"""
from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import special

from .models.base import StateSpaceModel
from .resampling import normalise_log_weights, resample

__all__ = ["Reference", "compute", "kalman_reference", "sir_reference", "block_sir_reference",
           "default_size", "cache_dir"]

DEFAULT_SIZES = {"kalman": 100_000, "block-sir": 100_000, "sir": 1_000_000}


@dataclass
class Reference:
    method: str
    size: int
    quantiles: np.ndarray     # (T, Q, n)
    samples: np.ndarray       # (T, S, n)
    means: np.ndarray         # (T, n)
    covs: np.ndarray          # (T, n, n)
    ess: np.ndarray           # (T,) effective sample size of the weighted cloud (size for Kalman)

    def __post_init__(self) -> None:
        # joint samples are stored in float32 (plots, joint checks); round now so a cached and a
        # freshly computed reference are identical
        self.samples = np.asarray(self.samples, dtype=np.float32).astype(np.float64)

    @property
    def n_steps(self) -> int:
        return len(self.quantiles)

    def draw(self, t: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` draws whose marginals are exact draws from the step-``t`` reference marginals
        (inverse-CDF per coordinate; coordinates independent). Enough for aa-SW2 and its floor."""
        q = self.quantiles[t]
        idx = rng.integers(0, len(q), size=(n, q.shape[1]))
        return np.take_along_axis(q, idx, axis=0)

    def joint_draw(self, t: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` joint draws from the stored joint sample (without replacement when possible)."""
        s = self.samples[t]
        idx = rng.choice(len(s), size=n, replace=n > len(s))
        return s[idx]

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, method=self.method, size=self.size, quantiles=self.quantiles,
                            samples=self.samples.astype(np.float32), means=self.means, covs=self.covs, ess=self.ess)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> "Reference":
        with np.load(path) as d:
            return cls(method=str(d["method"]), size=int(d["size"]), quantiles=d["quantiles"],
                       samples=d["samples"].astype(np.float64), means=d["means"], covs=d["covs"], ess=d["ess"])


# -- summaries of one weighted cloud ----------------------------------------------------------------
def weighted_quantiles(x: np.ndarray, w: np.ndarray | None, q: int) -> np.ndarray:
    """Midpoint quantile functions (q, n) of the weighted empirical marginals of ``x`` (M, n)."""
    u = (np.arange(q) + 0.5) / q
    out = np.empty((q, x.shape[1]))
    for k in range(x.shape[1]):
        order = np.argsort(x[:, k])
        xs = x[order, k]
        if w is None:
            cdf = (np.arange(1, len(xs) + 1)) / len(xs)
        else:
            cdf = np.cumsum(w[order])
            cdf /= cdf[-1]
        out[:, k] = xs[np.minimum(np.searchsorted(cdf, u, side="left"), len(xs) - 1)]
    return out


def _moments(x: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    w = np.full(len(x), 1.0 / len(x)) if w is None else w
    mean = w @ x
    d = x - mean
    return mean, (d * w[:, None]).T @ d


# -- the three methods ----------------------------------------------------------------------------
def kalman_reference(model, observations: np.ndarray, *, size: int = 100_000, quantiles: int = 10_000,
                     samples: int = 4_000, rng: np.random.Generator | None = None) -> Reference:
    """Exact Gaussian posteriors of a linear-Gaussian model (needs ``model.kalman``)."""
    rng = np.random.default_rng(rng)
    means, covs = model.kalman(observations)
    u = (np.arange(quantiles) + 0.5) / quantiles
    z = np.sqrt(2.0) * special.erfinv(2 * u - 1)
    sd = np.sqrt(np.einsum("tii->ti", covs))
    qs = means[:, None, :] + z[None, :, None] * sd[:, None, :]
    chol = np.linalg.cholesky(covs)
    draws = means[:, None, :] + np.einsum("tij,tsj->tsi", chol, rng.standard_normal((len(means), samples,
                                                                                     model.dim_x)))
    return Reference("kalman", size, qs, draws, means, covs, np.full(len(means), float(size)))


def sir_reference(model: StateSpaceModel, observations: np.ndarray, *, size: int = 1_000_000,
                  quantiles: int = 10_000, samples: int = 4_000, rng: np.random.Generator | None = None,
                  chunk: int = 1 << 17, progress: Callable[[int], None] | None = None) -> Reference:
    """Bootstrap SIR with ``size`` particles; the summaries use the weighted cloud of each step.

    Propagation and weighting run in chunks of ``chunk`` particles, so temporaries stay small
    (a 10^6-particle, 3-D cloud itself is 24 MB).
    """
    if not model.has_likelihood:
        raise ValueError(f"model {model.name!r} has no log_likelihood: an SIR reference needs one")
    rng = np.random.default_rng(rng)
    obs = np.asarray(observations, dtype=float)
    starts = list(range(0, size, chunk))
    x = np.concatenate([model.sample_initial(min(chunk, size - s), rng) for s in starts])
    qs, ss, ms, cs, es = [], [], [], [], []
    logw = np.empty(size)

    def advance(job):  # one chunk: its own generator, so threads never share random state
        s, seed = job
        g = np.random.default_rng(seed)
        x[s:s + chunk] = model.transition(x[s:s + chunk], g)
        logw[s:s + chunk] = model.log_likelihood(y, x[s:s + chunk])

    with ThreadPoolExecutor(max_workers=max(1, min(os.cpu_count() or 1, len(starts)))) as pool:
        for t, y in enumerate(obs):
            seeds = rng.integers(0, 2**63, size=len(starts))
            list(pool.map(advance, zip(starts, seeds)))  # NumPy releases the GIL: chunks run in parallel
            w = normalise_log_weights(logw)
            qs.append(weighted_quantiles(x, w, quantiles))
            mean, cov = _moments(x, w)
            ms.append(mean)
            cs.append(cov)
            es.append(1.0 / np.sum(w * w))
            ss.append(x[rng.permutation(resample(w, samples, rng, "systematic"))])
            x = x[resample(w, size, rng, "systematic")]
            if progress:
                progress(t + 1)
    return Reference("sir", size, np.array(qs), np.array(ss), np.array(ms), np.array(cs), np.array(es))


def block_sir_reference(model: StateSpaceModel, observations: np.ndarray, *, size: int = 100_000,
                        quantiles: int = 10_000, samples: int = 4_000, rng: np.random.Generator | None = None,
                        progress: Callable[[int], None] | None = None) -> Reference:
    """Independent SIR per block (``model.block_models()``), stacked (paper §IV-B).

    Exact up to Monte Carlo when the blocks are independent, and free of the curse of dimension
    that a full SIR suffers. Joint samples of different blocks are independent draws.
    """
    blocks = model.block_models()
    if not blocks:
        raise ValueError(f"model {model.name!r} has no block structure (block_models() is None)")
    rng = np.random.default_rng(rng)
    obs = np.asarray(observations, dtype=float)
    T, n = len(obs), model.dim_x
    qs, ss = np.empty((T, quantiles, n)), np.empty((T, samples, n))
    ms, cs, es = np.zeros((T, n)), np.zeros((T, n, n)), np.full(T, np.inf)
    for b, (sidx, oidx, sub) in enumerate(blocks):
        ref = sir_reference(sub, obs[:, oidx], size=size, quantiles=quantiles, samples=samples, rng=rng)
        qs[:, :, sidx], ss[:, :, sidx], ms[:, sidx] = ref.quantiles, ref.samples, ref.means
        cs[:, sidx[:, None], sidx[None, :]] = ref.covs
        es = np.minimum(es, ref.ess)
        if progress:
            progress(b + 1)
    return Reference("block-sir", size, qs, ss, ms, cs, es)


# -- dispatch and cache ---------------------------------------------------------------------------
def method_for(model: StateSpaceModel) -> str:
    if model.reference_method:
        return model.reference_method
    if model.has_likelihood:
        return "sir"
    raise ValueError(f"model {model.name!r} has no reference: give it log_likelihood or reference_method")


def default_size(model: StateSpaceModel) -> int:
    return DEFAULT_SIZES[method_for(model)]


def cache_dir() -> Path:
    return Path(os.environ.get("GENFILTER_CACHE", Path.home() / ".cache" / "genfilter")) / "references"


def _key(model, observations, method, size, seed, quantiles, samples) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"model": model.config(), "method": method, "size": size, "seed": seed,
                         "q": quantiles, "s": samples, "v": 1}, sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(observations, dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def compute(model: StateSpaceModel, observations: np.ndarray, *, size: int | None = None, seed: int = 0,
            method: str | None = None, cache: bool = True, quantiles: int = 10_000, samples: int = 4_000,
            progress: Callable[[int], None] | None = None) -> Reference:
    """The reference posterior of ``model`` given ``observations`` (T, m), cached on disk."""
    method = method or method_for(model)
    size = int(size or DEFAULT_SIZES[method])
    if size < 2:
        raise ValueError(f"reference size must be >= 2, got {size}")
    path = cache_dir() / f"{model.name}-{method}-{_key(model, observations, method, size, seed, quantiles, samples)}.npz"
    if cache and path.exists():
        try:
            return Reference.load(path)
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache entry is recomputed
    rng = np.random.default_rng([seed, 7])
    kw = dict(size=size, quantiles=quantiles, samples=samples, rng=rng)
    if method == "kalman":
        ref = kalman_reference(model, observations, **kw)
    elif method == "block-sir":
        ref = block_sir_reference(model, observations, progress=progress, **kw)
    elif method == "sir":
        ref = sir_reference(model, observations, progress=progress, **kw)
    else:
        raise ValueError(f"unknown reference method {method!r}; choose kalman, block-sir or sir")
    if cache:
        try:
            ref.save(path)
        except OSError:
            pass  # a read-only cache is not an error
    return ref
