"""A small sweep into a result store, then the records into pandas: mean error per filter and N.

    python examples/sweep_to_pandas.py           # 3 filters x 2 ensemble sizes x 3 seeds, quadratic n = 4
    python examples/sweep_to_pandas.py --tiny    # 2 filters x 2 sizes x 2 seeds, 2 steps

Each run is stored as one JSON record in results/examples/sweep/runs/ as it ends; rerunning the script
skips the runs already there, so a stopped sweep resumes. gf.experiment.load reads any such folder,
also one that `genfilter sweep` or `genfilter bench` wrote.
"""
import sys

import numpy as np

import genfilter as gf
from genfilter.experiment import ResultStore, RunSpec, run_specs

TINY = "--tiny" in sys.argv
if TINY:
    filters, sizes, seeds, steps, reference = ("enkf", "sir"), (50, 100), range(2), 2, 2_000
else:
    filters, sizes, seeds, steps, reference = ("enkf", "sir", "fmf"), (500, 1000), range(3), 10, None

specs = [RunSpec(model="quadratic", model_params={"dim": 4}, filter=f, n_particles=n, seed=s, n_steps=steps,
                 reference_size=reference)
         for f in filters for n in sizes for s in seeds]
store = ResultStore("results/examples/sweep")
run_specs(specs, store, workers=1)   # workers=K: K processes; runs that share a truth share one reference

df = gf.experiment.load("results/examples/sweep", status="ok")   # one row per run
table = df.groupby(["filter", "n_particles"])[["error", "floor", "ratio", "online_seconds"]].agg(["mean", "sem"])
print(table.round(4).to_string())

# the per-step arrays are columns too (one NumPy array per row): the mean aa-SW2 per analysis step
for name, rows in df.groupby("filter"):
    print(name, "aa-SW2 per step:", np.stack(rows["error_steps"]).mean(axis=0).round(3))
