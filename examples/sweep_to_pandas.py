"""Stored run records into pandas, for a notebook: mean error per filter and N beside the floor.

    genfilter sweep particles --profile quick          # or any folder of records
    python examples/load_records.py results/sweeps/particles-quick
"""
import sys

import genfilter as gf

df = gf.experiment.load(sys.argv[1] if len(sys.argv) > 1 else "results/sweeps/particles-quick")
ok = df[df["status"] == "ok"]
table = ok.groupby(["filter", "n_particles"])[["error", "floor", "ratio", "online_seconds"]].agg(["mean", "sem"])
print(table.round(4).to_string())
# the per-step arrays are there too: the mean aa-SW2 per analysis step of one filter
fmf = ok[ok["filter"] == "fmf"]
if len(fmf):
    print("fmf, mean aa-SW2 per step:", fmf["error_steps"].mean().round(3))
if df.attrs["problems"]:
    print("unreadable files:", df.attrs["problems"])
