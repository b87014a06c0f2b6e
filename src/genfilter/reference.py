"""Reference posteriors: exact Kalman, block-wise SIR, large-ensemble SIR.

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
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import special

from .errors import ModelOutputError
from .models.base import StateSpaceModel
from .resampling import normalise_log_weights, resample

__all__ = ["Reference", "compute", "kalman_reference", "sir_reference", "block_sir_reference",
           "default_size", "resolved_size", "check_size", "cache_dir", "fingerprint"]

# particles of the Monte-Carlo references (the Kalman reference is exact: its size is 0)
DEFAULT_SIZES = {"block-sir": 100_000, "sir": 1_000_000}


@dataclass
class Reference:
    """The reference posterior of every analysis step of one series of observations.

    Parameters
    ----------
    method : str
        ``"kalman"``, ``"block-sir"`` or ``"sir"``.
    size : int
        Its number of particles (0 for the exact Kalman reference).
    quantiles : numpy.ndarray
        (T, Q, n) marginal quantile functions at the midpoints ``(j + 1/2)/Q``.
    samples : numpy.ndarray
        (T, S, n) joint draws, stored in float32.
    means, covs : numpy.ndarray
        (T, n) and (T, n, n) weighted means and covariances.
    ess : numpy.ndarray
        (T,) effective sample size of each weighted cloud (inf for Kalman).
    """

    method: str
    size: int
    quantiles: np.ndarray
    samples: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    ess: np.ndarray

    def __post_init__(self) -> None:
        # joint samples are stored in float32 (plots, joint checks); round now so a cached and a
        # freshly computed reference are identical
        self.samples = np.asarray(self.samples, dtype=np.float32).astype(np.float64)

    @property
    def n_steps(self) -> int:
        """The number of steps T it covers."""
        return len(self.quantiles)

    def draw(self, t: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draws whose marginals are exact draws of the step-``t`` reference marginals.

        Inverse CDF per coordinate, the coordinates independent: enough for aa-SW2 and its floor.

        Parameters
        ----------
        t, n : int
            The step (0-based) and the number of draws.
        rng : numpy.random.Generator

        Returns
        -------
        numpy.ndarray
            Shape (n, dim).
        """
        q = self.quantiles[t]
        idx = rng.integers(0, len(q), size=(n, q.shape[1]))
        return np.take_along_axis(q, idx, axis=0)

    def joint_draw(self, t: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """Joint draws from the stored joint sample of step ``t`` (without replacement when possible).

        Parameters
        ----------
        t, n : int
            The step (0-based) and the number of draws.
        rng : numpy.random.Generator

        Returns
        -------
        numpy.ndarray
            Shape (n, dim).
        """
        s = self.samples[t]
        idx = rng.choice(len(s), size=n, replace=n > len(s))
        return s[idx]

    def save(self, path: Path) -> None:
        """Write the reference to a compressed ``.npz`` file, atomically.

        Parameters
        ----------
        path : pathlib.Path
        """
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp.npz")
        np.savez_compressed(tmp, method=self.method, size=self.size, quantiles=self.quantiles,
                            samples=self.samples.astype(np.float32), means=self.means, covs=self.covs, ess=self.ess)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> "Reference":
        """Read a reference written by :meth:`save`.

        Parameters
        ----------
        path : pathlib.Path

        Returns
        -------
        Reference
        """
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
def kalman_reference(model, observations: np.ndarray, *, size: int = 0, quantiles: int = 10_000,
                     samples: int = 4_000, rng: np.random.Generator | None = None) -> Reference:
    """The exact Gaussian posteriors of a linear-Gaussian model (one with ``kalman``).

    Parameters
    ----------
    model : StateSpaceModel
    observations : numpy.ndarray
        Shape (T, m).
    size, quantiles, samples : int
        Particles of the cloud; midpoints of each quantile table; joint draws kept per step.
    rng : numpy.random.Generator or seed, optional

    Returns
    -------
    Reference
    """
    rng = np.random.default_rng(rng)
    means, covs = model.kalman(observations)
    u = (np.arange(quantiles) + 0.5) / quantiles
    z = np.sqrt(2.0) * special.erfinv(2 * u - 1)
    sd = np.sqrt(np.einsum("tii->ti", covs))
    qs = means[:, None, :] + z[None, :, None] * sd[:, None, :]
    chol = np.linalg.cholesky(covs)
    draws = means[:, None, :] + np.einsum("tij,tsj->tsi", chol, rng.standard_normal((len(means), samples,
                                                                                     model.dim_x)))
    return Reference("kalman", 0, qs, draws, means, covs, np.full(len(means), np.inf))


def sir_reference(model: StateSpaceModel, observations: np.ndarray, *, size: int = 1_000_000,
                  quantiles: int = 10_000, samples: int = 4_000, rng: np.random.Generator | None = None,
                  chunk: int = 1 << 17, progress: Callable[[int], None] | None = None) -> Reference:
    """Bootstrap SIR with ``size`` particles, run in chunks; the summaries use each step's weighted cloud.

    Parameters
    ----------
    model : StateSpaceModel
    observations : numpy.ndarray
        Shape (T, m).
    size, quantiles, samples : int
        Particles of the cloud; midpoints of each quantile table; joint draws kept per step.
    rng : numpy.random.Generator or seed, optional
    chunk : int
        Particles propagated and weighted at a time (keeps temporaries small).
    progress : callable, optional
        ``progress(step)`` after each step.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        The model has no likelihood.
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
        part = x[s:s + chunk]
        with np.errstate(over="ignore", invalid="ignore"):
            out = np.asarray(model.transition(part, g), dtype=np.float64)
        if out.shape != part.shape or not np.isfinite(out).all():
            raise ModelOutputError(f"model {model.name!r}: transition returned "
                                   + (f"shape {out.shape} for {part.shape}" if out.shape != part.shape
                                      else "NaN or inf") + f" in the SIR reference at step {t + 1}")
        x[s:s + chunk] = out
        lw = np.asarray(model.log_likelihood(y, out), dtype=np.float64)
        if lw.shape != (len(out),) or np.isnan(lw).any():
            raise ModelOutputError(f"model {model.name!r}: log_likelihood returned "
                                   + (f"shape {lw.shape}, expected ({len(out)},)" if lw.shape != (len(out),)
                                      else "NaN") + f" in the SIR reference at step {t + 1}")
        logw[s:s + chunk] = lw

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
    """Independent SIR per block of ``model.block_models()``, stacked (the paper's block-wise reference).

    Exact up to Monte Carlo when the blocks are independent, and free of the curse of dimension
    that a full SIR suffers. Joint samples of different blocks are independent draws.

    Parameters
    ----------
    model : StateSpaceModel
    observations : numpy.ndarray
        Shape (T, m).
    size, quantiles, samples : int
        Particles of the cloud; midpoints of each quantile table; joint draws kept per step.
    rng : numpy.random.Generator or seed, optional
    progress : callable, optional
        ``progress(block)`` after each block.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        The model has no block structure.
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
    """The reference method of ``model``: its ``reference_method``, else ``"sir"`` where it has a
    likelihood; ``ValueError`` otherwise.
    """
    if model.reference_method:
        return model.reference_method
    if model.has_likelihood:
        return "sir"
    raise ValueError(f"model {model.name!r} has no reference: give it log_likelihood or reference_method")


def default_size(model: StateSpaceModel) -> int:
    """The default reference size of ``model``'s method.

    Parameters
    ----------
    model : StateSpaceModel

    Returns
    -------
    int
        0 for the exact Kalman reference.
    """
    return DEFAULT_SIZES.get(method_for(model), 0)


def check_size(model: StateSpaceModel, size: int | None) -> None:
    """Check a reference size before any work.

    Parameters
    ----------
    model : StateSpaceModel
    size : int or None
        None (the default size) or an integer >= 2.

    Raises
    ------
    ValueError
        Any other value.
    """
    if size is None:
        return
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 2:
        raise ValueError(f"reference size must be an integer >= 2 (or None for the default "
                         f"{default_size(model)}), got {size!r}")


def resolved_size(model: StateSpaceModel, size: int | None) -> int:
    """The reference size actually used.

    Parameters
    ----------
    model : StateSpaceModel
    size : int or None

    Returns
    -------
    int
        0 for Kalman (exact), else ``size`` or the method's default.
    """
    check_size(model, size)
    method = method_for(model)
    if method == "kalman":
        return 0
    return int(size) if size is not None else DEFAULT_SIZES[method]


def cache_dir() -> Path:
    """The folder of cached references.

    Returns
    -------
    pathlib.Path
        ``$GENFILTER_CACHE/references``, by default under ``~/.cache/genfilter``.
    """
    return Path(os.environ.get("GENFILTER_CACHE", Path.home() / ".cache" / "genfilter")) / "references"


def fingerprint(model: StateSpaceModel, probe: int = 64) -> str:
    """A hash of the model's outputs on a fixed probe ensemble, from fixed seeds.

    Its initial law, one transition, one observation and the log-likelihood: two models with the
    same config but different dynamics get different fingerprints, so a cached reference is never
    reused for another model.

    Parameters
    ----------
    model : StateSpaceModel
    probe : int
        Particles of the probe ensemble.

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    rng = np.random.default_rng(20240607)
    with np.errstate(all="ignore"):
        x0 = np.asarray(model.sample_initial(probe, rng), dtype=np.float64)
        x1 = np.asarray(model.transition(x0, rng), dtype=np.float64)
        y1 = np.asarray(model.observe(x1, rng), dtype=np.float64)
        parts = [x0, x1, y1]
        if model.has_likelihood:
            parts.append(np.asarray(model.log_likelihood(y1.reshape(len(x1), -1)[0], x1), dtype=np.float64))
    for a in parts:
        h.update(str(a.shape).encode())
        h.update(np.round(a, 10).tobytes())
    return h.hexdigest()[:16]


def _key(model, observations, method, size, seed, quantiles, samples) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"model": model.config(), "fingerprint": fingerprint(model), "method": method,
                         "size": size, "seed": seed, "q": quantiles, "s": samples, "v": 2},
                        sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(observations, dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def compute(model: StateSpaceModel, observations: np.ndarray, *, size: int | None = None, seed: int = 0,
            method: str | None = None, cache: bool = True, quantiles: int = 10_000, samples: int = 4_000,
            progress: Callable[[int], None] | None = None) -> Reference:
    """The reference posterior of ``model`` given ``observations``, cached on disk.

    Parameters
    ----------
    model, observations : StateSpaceModel, numpy.ndarray
        The model and its observations (T, m).
    size, seed : int
        Particles (None: the method's default) and seed.
    method, cache : {"kalman", "block-sir", "sir"} or None, bool
        None: the model's method; use the cache under :func:`cache_dir` (a read-only one is no error).
    quantiles, samples : int
        Midpoints of each quantile table; joint draws kept per step.
    progress : callable, optional
        Called after each step or block.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        An unknown method, a bad size, or a model without a reference.
    """
    method = method or method_for(model)
    check_size(model, size)
    if method not in ("kalman", "block-sir", "sir"):
        raise ValueError(f"unknown reference method {method!r}; choose kalman, block-sir or sir")
    size = 0 if method == "kalman" else int(size if size is not None else DEFAULT_SIZES[method])
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in model.name)
    path = cache_dir() / f"{safe}-{method}-{_key(model, observations, method, size, seed, quantiles, samples)}.npz"
    if cache and path.exists():
        try:
            ref = Reference.load(path)
            if ref.n_steps == len(observations):
                return ref
        except Exception:  # noqa: BLE001 - a truncated or foreign cache entry is recomputed and replaced
            pass
    rng = np.random.default_rng([seed, 7])
    kw = dict(size=size, quantiles=quantiles, samples=samples, rng=rng)
    if method == "kalman":
        ref = kalman_reference(model, observations, **kw)
    elif method == "block-sir":
        ref = block_sir_reference(model, observations, progress=progress, **kw)
    elif method == "sir":
        ref = sir_reference(model, observations, progress=progress, **kw)
    if cache:
        try:
            ref.save(path)
        except OSError:
            pass  # a read-only cache is not an error
    return ref
