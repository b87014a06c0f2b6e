"""Runs on a Dask cluster: each worker computes a run and sends its record back to this process, which
writes it, so the workers need no shared disk.

    python examples/dask_run.py                         # a LocalCluster of 2 worker processes
    python examples/dask_run.py tcp://scheduler:8786    # a running cluster (e.g. SLURM via dask-jobqueue)
    python examples/dask_run.py --tiny                  # 1 local worker, 2 filters x 2 seeds, 2 steps

Needs dask and distributed (bash setup.sh --dask, or pip install -e ".[dask]"). From the command line:
genfilter sweep dim --executor dask [--scheduler tcp://HOST:PORT] --workers 4
"""
import argparse

from genfilter.experiment import ResultStore, RunSpec, run_specs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scheduler", nargs="?", default=None, help="a Dask scheduler address (none: a LocalCluster)")
    ap.add_argument("--tiny", action="store_true", help="a run of a few seconds")
    args = ap.parse_args()

    filters = {"enkf": {}, "sir": {}} if args.tiny else {"enkf": {}, "sir": {}, "fmf": {"spinup_iters": 500}}
    seeds = range(2 if args.tiny else 4)
    size = dict(n_particles=100, n_steps=2, reference_size=2000) if args.tiny else dict(n_particles=1000, n_steps=10)

    specs = [RunSpec(model="quadratic", model_params={"dim": 4}, filter=f, filter_params=params, seed=s, **size)
             for f, params in filters.items() for s in seeds]
    # with a scheduler address the cluster's workers run the specs; workers= sizes a LocalCluster only
    records = run_specs(specs, ResultStore("results/examples/dask"), executor="dask", scheduler=args.scheduler,
                        workers=1 if args.tiny else 2)
    for r in records:
        outcome = f"error {r['summary']['error']:.4f}" if r["status"] == "ok" else r["reason"]
        print(r["filter"], "seed", r["seed"], r["status"], outcome)


if __name__ == "__main__":   # the guard is needed: Dask's worker processes import this file
    main()
