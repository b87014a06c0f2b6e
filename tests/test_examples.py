"""The example scripts keep working against the public API (they are documentation that runs)."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_truth_side_share_counts_each_block_against_its_own_truth():
    """Catches a share taken over the wrong axis or against one block's truth for all: two blocks, the
    first with every particle on the truth's side, the second mirrored to the other side but for one."""
    share = _load("mode_weights").truth_side_share
    truth = np.array([1.0, 0.5, -2.0, 1.0])
    x = np.tile(truth, (4, 1)) + 0.01
    x[:, 2:] *= -1                # block 2 flipped: the wrong mode
    x[0, 2:] = truth[2:]          # one particle of block 2 back on the truth's side
    np.testing.assert_allclose(share(x, truth), [1.0, 0.25])
    # a flip-symmetric ensemble gives each mode half
    rng = np.random.default_rng(0)
    z = rng.normal(size=(2000, 4)) + truth
    sym = np.concatenate([z, -z])
    np.testing.assert_allclose(share(sym, truth), [0.5, 0.5])


def test_mode_weights_script_runs_and_reports_both_changes():
    """The script end to end on a small cheap run (EnKF, n = 2, N = 100, 3 steps), a typed --set included."""
    out = subprocess.run([sys.executable, str(EXAMPLES / "mode_weights.py"), "--filter", "enkf", "--dim", "2",
                          "-N", "100", "--steps", "3", "--seed", "1", "--set", "inflation=1.0"],
                         capture_output=True, text=True, check=True)
    assert "sd of the change at the online analyses" in out.stdout
    steps = [ln for ln in out.stdout.splitlines() if ln.split() and ln.split()[0].isdigit()]
    assert len(steps) == 3 and all("->" in ln for ln in steps)
