"""A user's own state-space model, in its own file: a noisy pendulum.

State (angle, angular velocity); every 0.1 s a sensor reports the angle and a second one the
squared angular velocity (it cannot tell the direction of swing), both with Gaussian noise.

    genfilter assimilate --model examples/own_data/model.py:Pendulum --observations examples/own_data/observations.csv ...
"""
import numpy as np

import genfilter as gf


class Pendulum(gf.models.StateSpaceModel):
    name, dim_x, dim_y = "pendulum", 2, 2
    state_names = ("angle", "omega")      # names of the state coordinates in files and figures
    observed_coordinates = (0, None)      # y1 measures x1 (the angle) directly; y2 is omega^2, not a coordinate

    def __init__(self, dt: float = 0.1, noise: float = 0.05, obs_std: float = 0.1, substeps: int = 10) -> None:
        self.dt, self.noise, self.obs_std, self.substeps = float(dt), float(noise), float(obs_std), int(substeps)

    def config(self):  # everything that defines the model: stored with the results
        return {"name": self.name, "dt": self.dt, "noise": self.noise, "obs_std": self.obs_std,
                "substeps": self.substeps}

    def sample_initial(self, n, rng):
        return np.array([1.0, 0.0]) + 0.5 * rng.standard_normal((n, 2))

    def transition(self, x, rng):
        th, om = x[:, 0].copy(), x[:, 1].copy()
        h = self.dt / self.substeps
        for _ in range(self.substeps):       # semi-implicit Euler, stable for the pendulum
            om = om - h * 9.81 * np.sin(th)
            th = th + h * om
        return np.stack([th, om], axis=1) + self.noise * rng.standard_normal(x.shape)

    def h(self, x):
        return np.stack([x[:, 0], x[:, 1] ** 2], axis=1)

    def observe(self, x, rng):
        return self.h(x) + self.obs_std * rng.standard_normal((len(x), 2))

    def log_likelihood(self, y, x):  # optional: enables the SIR filter
        r = y[None, :] - self.h(x)
        return -0.5 * np.sum(r * r, axis=1) / self.obs_std ** 2
