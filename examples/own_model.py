"""Your own state-space model through a small sweep: three filters x two ensemble sizes x three seeds.

    python examples/own_model_sweep.py          # writes results/examples/pendulum/

The model is registered by name so that the driver (and worker processes) can rebuild it.
"""
import numpy as np

import genfilter as gf
from genfilter.experiment import ResultStore, RunSpec, run_specs
from genfilter.experiment.aggregate import aggregate, markdown_table


class Pendulum(gf.models.StateSpaceModel):
    """A noisy pendulum observed through sin(angle): bimodal where sin is not one-to-one."""

    name, dim_x, dim_y, n_steps = "pendulum", 2, 1, 15

    def __init__(self, dt: float = 0.1, noise: float = 0.05) -> None:
        self.dt, self.noise = dt, noise

    def config(self):  # everything that defines the model: keys its records and its cached references
        return {"name": self.name, "dt": self.dt, "noise": self.noise, "n_steps": self.n_steps}

    def sample_initial(self, n, rng):
        return rng.standard_normal((n, 2))

    def transition(self, x, rng):
        th, om = x[:, 0], x[:, 1]
        nxt = np.stack([th + self.dt * om, om - self.dt * np.sin(th)], axis=1)
        return nxt + self.noise * rng.standard_normal(x.shape)

    def observe(self, x, rng):
        return np.sin(x[:, :1]) + 0.1 * rng.standard_normal((len(x), 1))

    def log_likelihood(self, y, x):  # enables SIR and the SIR reference
        return -0.5 * ((y[0] - np.sin(x[:, 0])) / 0.1) ** 2


def main() -> None:
    gf.models.register("pendulum", Pendulum)
    specs = [RunSpec(model="pendulum", filter=f, n_particles=n, seed=s, reference_size=200_000,
                     filter_params={"spinup_iters": 500} if f == "fmf" else {})
             for f in ("enkf", "sir", "fmf") for n in (200, 1000) for s in range(3)]
    records = run_specs(specs, ResultStore("results/examples/pendulum"))   # a rerun skips stored runs
    rows = aggregate(records, lambda r: r["n_particles"], x_name="N")
    print(markdown_table(rows, "N", columns=("error", "ratio")))


if __name__ == "__main__":
    main()
