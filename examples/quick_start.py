"""Quick start: two filters on one problem, each scored against the reference posterior.

    python examples/quick_start.py           # quadratic model, n = 4, N = 1000, 20 steps (a minute or two)
    python examples/quick_start.py --tiny    # the same in a few seconds (N = 100, 3 steps, small reference)

The quadratic model observes x_1^2 and x_3^2: each posterior has two modes, which the EnKF's affine
update cannot represent and a generative filter (here FMF) can.
"""
import sys

import genfilter as gf

TINY = "--tiny" in sys.argv
N, STEPS, REFERENCE = (100, 3, 5_000) if TINY else (1000, 20, None)   # None: the model's default size

model = gf.models.make("quadratic", dim=4)
for name in ("enkf", "fmf"):
    settings = {"spinup_iters": 50} if TINY and name == "fmf" else {}   # any setting by keyword
    flt = gf.filters.make(name, seed=0, **settings)
    res = gf.run(model, flt, n_particles=N, n_steps=STEPS, seed=0, reference_size=REFERENCE)
    # per analysis step: aa-SW2 against the reference, and the floor N exact samples would reach
    s = res.summary()
    print(f"{name:5s} error {s['error']:.3f}  floor {s['floor']:.3f}  error/floor {s['ratio']:.2f}  "
          f"online {s['online_seconds']:.3f} s/step")

# everything a run keeps: the ensembles, the truth and the observations
print("particles", res.particles.shape, "truth", res.truth.shape, "observations", res.observations.shape)
