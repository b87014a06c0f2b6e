"""Your own filter: a learned filter in about thirty lines, registered, run and scored beside the EnKF.

    python examples/own_filter.py           # quadratic model, n = 4, N = 1000, 10 steps
    python examples/own_filter.py --tiny    # N = 100, 3 steps, a short spin-up

The "mean-shift" filter learns the conditional mean m(y) = E[x | y] from the simulated pairs by
regression, and moves each forecast particle by m(y_obs) - m(y_i). With m affine this is the
stochastic EnKF; with a network it follows a nonlinear mean, but keeps the forecast's spread around it,
so it cannot split a posterior into modes: on this bimodal problem it scores worse than the EnKF
(error/floor 7.5 against 5.8 at the default size). It is a template to copy, not a competitor; the
built-in learned filters make the map depend on x as well.
The base class LearnedFilter does the rest: standardisation, the spin-up and online regimes, seeding,
timing, validation of the settings, committees (members=K) and the checks of every analysis.
"""
import sys
from dataclasses import dataclass

import torch

import genfilter as gf
from genfilter.filters.learned import LearnedFilter, TrainingParams
from genfilter.nn import ResMLP, fit
from genfilter.params import param

TINY = "--tiny" in sys.argv
N, STEPS, REFERENCE = (100, 3, 5_000) if TINY else (1000, 10, None)


@dataclass(frozen=True, kw_only=True)
class MeanShiftParams(TrainingParams):
    """Settings: the shared training ones (spinup_iters, online_iters, lr, batch_size, ...) and two more."""

    owner = "mean-shift"   # names the filter in error messages
    width: int = param(64, lo=4, hi=4096, doc="hidden width of the regression network")
    depth: int = param(2, lo=0, hi=16, doc="residual blocks of the regression network")


class MeanShift(LearnedFilter):
    """x_a = x + m(y_obs) - m(y), with m a network regressing x on y."""

    name, Params = "mean-shift", MeanShiftParams

    def build(self, dim_x: int, dim_y: int) -> None:
        # called once, at the first analysis, under the filter's seed; linear=True adds an affine path
        p = self.params
        self.net = ResMLP(dim_y, dim_x, width=p.width, depth=p.depth, linear=True).to(self.device)

    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iters: int, spinup: bool) -> dict:
        # x (N, n) and y (N, m) are standardised tensors; spinup tells the first analysis from the later ones
        size = self.params.batch(spinup)

        def loss(_iteration: int) -> torch.Tensor:
            i = self.batch_indices(x.shape[0], size)
            return torch.mean((self.net(y[i]) - x[i]) ** 2)

        losses = fit(self.net, loss, iters, self.params.optim(spinup), where=self.where(), step=self.step)
        return {"loss": losses[-1] if losses else float("nan")}   # lands in flt.info

    def transport(self, x: torch.Tensor, y: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        return x + self.net(y_obs) - self.net(y)   # y_obs has one row (1, m), broadcast over the particles


gf.filters.register("mean-shift", MeanShift)   # now gf.filters.make, RunSpec and sweeps know it

model = gf.models.make("quadratic", dim=4)
short = {"spinup_iters": 100, "online_iters": 8} if TINY else {}
for flt in (gf.filters.make("enkf"), gf.filters.make("mean-shift", seed=0, width=32, **short)):
    res = gf.run(model, flt, n_particles=N, n_steps=STEPS, seed=0, reference_size=REFERENCE)
    print(f"{flt.name:10s} error/floor {res.summary()['ratio']:.2f}")

try:   # every setting is checked when the filter is made
    gf.filters.make("mean-shift", width=2)
except ValueError as exc:
    print("refused:", exc)
