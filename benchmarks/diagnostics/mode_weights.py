"""Where a filter's mode weights go wrong on the quadratic benchmark: at the analysis or at the forecast.

Each 2-D block of the quadratic model has a posterior with two mirror-image modes, x and -x (y sees
only x_1^2, and the dynamics commute with the flip), so the exact posterior gives each mode weight 1/2.
A filter's weight of the truth's mode is the share of its particles whose block vector points to the
truth's side, <x_block, truth_block> > 0. Exact Bayes on the filter's own ensemble leaves that share as
it is, up to the sampling noise of N particles; so its change at each analysis is the analysis map's
error, and the change at each forecast is the dynamics' (about the sampling noise where measured).

    python benchmarks/diagnostics/mode_weights.py --filter otf --seed 0
    python benchmarks/diagnostics/mode_weights.py --filter otf --seed 0 --set members=4 --set online_iters=12

prints, per step, each block's weight after the forecast and after the analysis, then the standard
deviation of the changes and the mean distance from 1/2 (docs/notes/quadratic-cycle.md).
"""
from __future__ import annotations

import argparse

import numpy as np

import genfilter as gf
from genfilter.cycle import simulate_observations
from genfilter.params import parse_settings


def truth_side_share(x: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per block, the share of the particles x (N, n) on the truth's (n,) side of its block's flip."""
    blocks = x.reshape(len(x), -1, 2)
    return np.mean(np.einsum("nbi,bi->nb", blocks, truth.reshape(-1, 2)) > 0, axis=0)


def main() -> None:
    """Parse the options, run the filter with its forecasts kept, print the weights and their changes."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--filter", default="otf")
    ap.add_argument("--dim", type=int, default=10)
    ap.add_argument("-N", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a hyper-parameter")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    import torch
    torch.set_num_threads(args.threads)

    # typed against the filter's parameters, as `genfilter run --set` parses them
    params = parse_settings(gf.filters.get_class(args.filter).Params, args.set)
    model = gf.models.make("quadratic", dim=args.dim)
    flt = gf.filters.make(args.filter, seed=args.seed, **params)
    truth, obs = simulate_observations(model, args.steps, args.seed)
    # the same ensembles as gf.run with this seed (its docstring), forecasts kept
    res = gf.assimilate(model, flt, obs, args.N, args.seed, forecasts=True, truth=truth)

    before = np.array([truth_side_share(res.forecasts[t], truth[t + 1]) for t in range(args.steps)])
    after = np.array([truth_side_share(res.particles[t + 1], truth[t + 1]) for t in range(args.steps)])
    print(f"{args.filter} {params or ''} quadratic n = {args.dim}, N = {args.N}, seed {args.seed}: "
          "the truth's mode weight per block, forecast -> analysis (exact: 0.50)")
    for t in range(args.steps):
        print(f"{t + 1:3d}  " + "  ".join(f"{b:.2f}->{a:.2f}" for b, a in zip(before[t], after[t])))
    analysis_change = (after - before)[1:]   # the online analyses (the first is the spin-up's)
    forecast_change = before[1:] - after[:-1]
    print(f"first analysis: mean |w - 1/2| {np.mean(np.abs(after[0] - 0.5)):.3f}")
    print(f"sd of the change at the online analyses {analysis_change.std():.3f}, at the forecasts "
          f"{forecast_change.std():.3f} (sampling noise of N particles ~ {0.5 / np.sqrt(args.N):.3f})")
    print(f"mean |w - 1/2| over the steps {np.mean(np.abs(after - 0.5)):.3f}, "
          f"at the last {np.mean(np.abs(after[-1] - 0.5)):.3f}")


if __name__ == "__main__":
    main()
