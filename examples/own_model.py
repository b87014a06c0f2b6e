"""Your own model: a noisy pendulum observed through sin(angle), written two ways, filtered and scored.

    python examples/own_model.py           # N = 1000, 15 steps, reference of 10^5 particles
    python examples/own_model.py --tiny    # N = 100, 3 steps, reference of 2000

A model is three vectorised methods on particles as rows; log_likelihood is optional and enables the
bootstrap particle filter (SIR) and the SIR reference that scores every filter.
"""
import sys

import numpy as np

import genfilter as gf

TINY = "--tiny" in sys.argv
N, STEPS, REFERENCE = (100, 3, 2_000) if TINY else (1000, 15, 100_000)


class Pendulum(gf.models.StateSpaceModel):
    """State (angle, angular velocity); one observation, sin(angle) + noise: bimodal where sin folds."""

    name, dim_x, dim_y, n_steps = "pendulum", 2, 1, 15

    def __init__(self, dt: float = 0.1, noise: float = 0.05, obs_std: float = 0.1) -> None:
        self.dt, self.noise, self.obs_std = dt, noise, obs_std

    def config(self):   # everything that defines the model: it keys the stored records and cached references
        return {"name": self.name, "dt": self.dt, "noise": self.noise, "obs_std": self.obs_std}

    def sample_initial(self, n, rng):
        return rng.standard_normal((n, 2))

    def transition(self, x, rng):   # one analysis interval, model noise included
        th, om = x[:, 0], x[:, 1]
        nxt = np.stack([th + self.dt * om, om - self.dt * np.sin(th)], axis=1)
        return nxt + self.noise * rng.standard_normal(x.shape)

    def observe(self, x, rng):
        return np.sin(x[:, :1]) + self.obs_std * rng.standard_normal((len(x), 1))

    def log_likelihood(self, y, x):   # log h(y | x_i) for each particle, shape (N,)
        return -0.5 * ((y[0] - np.sin(x[:, 0])) / self.obs_std) ** 2


# The same model from plain functions. Declaring y = h(x) + N(0, R) gives it observe and log_likelihood.
def transition(x, rng, dt=0.1):
    nxt = np.stack([x[:, 0] + dt * x[:, 1], x[:, 1] - dt * np.sin(x[:, 0])], axis=1)
    return nxt + 0.05 * rng.standard_normal(x.shape)


pendulum_fn = gf.models.from_functions(
    dim_x=2, dim_y=1, name="pendulum-fn", n_steps=15,
    sample_initial=lambda n, rng: rng.standard_normal((n, 2)),
    transition=transition,
    h=lambda x: np.sin(x[:, :1]), obs_std=0.1)

# Registered by name, the model is reachable from RunSpec, sweeps and the command line in this process.
gf.models.register("pendulum", Pendulum)

for model in (gf.models.make("pendulum", dt=0.1), pendulum_fn):
    for name in ("enkf", "sir"):
        res = gf.run(model, gf.filters.make(name), n_particles=N, n_steps=STEPS, seed=0,
                     reference_size=REFERENCE)
        print(f"{model.name:12s} {name:5s} error/floor {res.summary()['ratio']:.2f}")
