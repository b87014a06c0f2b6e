"""The same runs on a Dask cluster: records come back to this process, which writes them, so the
workers need no shared disk. Without an address a LocalCluster is started.

    python examples/dask_run.py                        # LocalCluster of 2 processes
    python examples/dask_run.py tcp://scheduler:8786   # an existing cluster (e.g. dask-jobqueue)

From the command line: genfilter sweep dim --executor dask [--scheduler tcp://HOST:PORT] --workers 4
"""
import sys

from genfilter.experiment import ResultStore, RunSpec, run_specs

scheduler = sys.argv[1] if len(sys.argv) > 1 else None
specs = [RunSpec(model="quadratic", filter=f, n_particles=1000, n_steps=10, seed=s, model_params={"dim": 4},
                 filter_params={"spinup_iters": 500} if f == "fmf" else {})
         for f in ("enkf", "sir", "fmf") for s in range(4)]
records = run_specs(specs, ResultStore("results/examples/dask"), executor="dask", scheduler=scheduler, workers=2)
for r in records:
    print(r["filter"], r["seed"], r["status"], round(r["summary"]["error"], 4) if r["status"] == "ok" else r["reason"])
