"""Filter the recorded observations of examples/own_data with your own model, from Python.

    python examples/own_data/filter_from_python.py          # writes results/examples/own_data/
    python examples/own_data/filter_from_python.py --tiny   # N = 100 instead of 1000

The same as the command line in README.md, step by step: load the model, read the CSV (a header
row, a time column, empty or NaN rows for steps without data), filter, write the ensembles
(NetCDF), a JSON record and the density figure.
"""
import sys
from pathlib import Path

import numpy as np

import genfilter as gf
from genfilter.experiment.store import write_record
from genfilter.io import read_observations, write_ensembles
from genfilter.models.loading import load_model, state_names
from genfilter.plots import density_figure

HERE = Path(__file__).resolve().parent
N = 100 if "--tiny" in sys.argv else 1000


def main() -> None:
    # the model file by path (or: from model import Pendulum, with this folder on sys.path)
    model = load_model(f"{HERE / 'model.py'}:Pendulum", {"dt": 0.1})
    series = read_observations(HERE / "observations.csv", model.dim_y, model_name=model.name)
    print(f"{series.n_steps} observation rows, {int(series.missing.sum())} without data, components {series.names}")

    out = Path("results/examples/own_data")
    out.mkdir(parents=True, exist_ok=True)
    names = state_names(model)
    for name, params in (("enkf", {}), ("sir", {})):   # learned filters too, e.g. ("fmf", {"spinup_iters": 500})
        flt = gf.filters.make(name, seed=0, **params)
        res = gf.assimilate(model, flt, series.values, n_particles=N, seed=0)   # keep="moments" for long series
        config = {"model": {"spec": "model.py:Pendulum", "params": {"dt": 0.1}, "config": model.config()},
                  "filter": {"name": name, "params": flt.params.as_dict()}, "n_particles": N, "seed": 0,
                  "observations": {"file": str(series.source)}}
        ens = write_ensembles(res, series, out / f"{name}.nc", config=config, names=names)
        write_record(res, series, out / f"{name}.json", config=config, names=names)
        fig = density_figure(res, series, out / f"{name}.png", model=model, names=names)
        angle = res.mean[1:, 0]
        seen = res.assimilated
        print(f"{name:5s} mean |angle - observed angle| = {np.mean(np.abs(angle[seen] - series.values[seen, 0])):.3f}; "
              f"wrote {ens}, {fig}")


if __name__ == "__main__":
    main()
