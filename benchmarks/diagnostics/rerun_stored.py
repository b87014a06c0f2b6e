"""Rerun stored runs with today's code and compare their figures with the stored ones.

A record's key is the hash of its settings, so a stored run that today's code would redo under the
same key is a check that nothing changed behind the keys: the same seed, settings and thread count
give the same figures bit for bit on the same CPU, or say by how much a change moved them. On another
CPU (other vector extensions, hence other rounding in PyTorch's and NumPy's kernels) a chaotic model
can amplify the rounding: the record's environment names the CPU it was made on.

    python benchmarks/diagnostics/rerun_stored.py benchmarks/stores/l63-defaults-paper --seeds 0
    python benchmarks/diagnostics/rerun_stored.py benchmarks/stores/lg-default --filters krf,fmf --seeds 0,1
    python benchmarks/diagnostics/rerun_stored.py benchmarks/stores/dim-defaults-paper --where dim=10
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from genfilter.experiment.spec import RunSpec, environment, execute
from genfilter.experiment.store import ResultStore

FIGURES = ("error", "rmse")


def _summary_value(rec: dict, key: str) -> float:
    v = (rec.get("summary") or {}).get(key)
    return float(v) if v is not None else math.nan


def main(argv=None) -> int:
    """Rerun the selected records; exit 0 where every rerun matches, 1 otherwise, 2 where none is selected."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store", help="a store folder (holding runs/)")
    ap.add_argument("--filters", help="comma-separated filters (default: all)")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    ap.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                    help="only runs whose model parameter or ensemble size KEY (dim, n_particles, ...) is VALUE")
    ap.add_argument("--limit", type=int, default=0, help="at most this many runs (0: no limit)")
    ap.add_argument("--tolerance", type=float, default=1e-6,
                    help="relative change of a figure counted as unchanged (default 1e-6)")
    args = ap.parse_args(argv)

    wanted = set(args.filters.split(",")) if args.filters else None
    seeds = {int(s) for s in args.seeds.split(",")}
    where = dict(w.split("=", 1) for w in args.where)

    def matches(spec: dict) -> bool:
        values = {**spec.get("model_params", {}), "n_particles": spec["n_particles"]}
        return all(str(values.get(k)) == v for k, v in where.items())

    recs = [r for r in ResultStore(args.store).records()
            if r.get("spec") and r["spec"]["seed"] in seeds and (wanted is None or r["spec"]["filter"] in wanted)
            and matches(r["spec"])]
    recs.sort(key=lambda r: (r["spec"]["filter"], r["spec"]["n_particles"], r["spec"]["seed"]))
    if args.limit:
        recs = recs[:args.limit]
    if not recs:
        print(f"no stored runs in {args.store} match", file=sys.stderr)
        return 2
    env = environment("cpu", 1)
    print(f"this CPU: {env['cpu']} ({env['torch_cpu_capability']}); 'made on' is the stored record's "
          "(– where not recorded)")
    print("| filter | N | seed | stored error | rerun error | stored rmse | rerun rmse | rerun s | same | made on |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    changed = 0
    for rec in recs:
        spec = RunSpec(**rec["spec"])
        t0 = time.perf_counter()
        new = execute(spec, threads=1)
        wall = time.perf_counter() - t0
        if new.get("status") != "ok":
            print(f"| {spec.filter} | {spec.n_particles} | {spec.seed} | – | failed: {new.get('reason', '')[:60]} "
                  f"| | | {wall:.0f} | no | |")
            changed += 1
            continue
        same = all(abs(_summary_value(new, k) - _summary_value(rec, k)) <= args.tolerance * abs(_summary_value(rec, k))
                   or (math.isnan(_summary_value(new, k)) and math.isnan(_summary_value(rec, k))) for k in FIGURES)
        changed += not same
        print(f"| {spec.filter} | {spec.n_particles} | {spec.seed} | {_summary_value(rec, 'error'):.4f} | "
              f"{_summary_value(new, 'error'):.4f} | {_summary_value(rec, 'rmse'):.4f} | "
              f"{_summary_value(new, 'rmse'):.4f} | {wall:.0f} | {'yes' if same else 'no'} | "
              f"{(rec.get('environment') or {}).get('torch_cpu_capability', '–')} |", flush=True)
    print(f"\n{len(recs) - changed} of {len(recs)} reruns match the stored figures within {args.tolerance:g}")
    return 0 if changed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
