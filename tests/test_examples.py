"""The gallery's scripts keep working against the public API (they are documentation that runs), each at
its --tiny size, and the diagnostics kept under benchmarks/diagnostics/ keep their arithmetic."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
DIAGNOSTICS = ROOT / "benchmarks" / "diagnostics"

# each gallery script and a line of what it prints at --tiny
GALLERY = {
    "quick_start.py": "fmf",
    "own_model.py": "pendulum-fn",
    "own_filter.py": "mean-shift",
    "sweep_to_pandas.py": "aa-SW2 per step",
    "dask_run.py": "sir seed 1 ok",
    "own_data/filter_from_python.py": "wrote",
}


def _run(script: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """A script in a fresh folder (its results/ lands there) with its own reference cache and one thread."""
    env = {**os.environ, "GENFILTER_CACHE": str(cwd / "cache"), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(script), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("name", sorted(GALLERY))
def test_gallery_script_runs_at_its_tiny_size(name, tmp_path):
    """Catches an example broken by an API change: each runs end to end (--tiny) and prints its result."""
    if name == "dask_run.py":
        pytest.importorskip("distributed")
    out = _run(EXAMPLES / name, "--tiny", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert GALLERY[name] in out.stdout, out.stdout


def test_sweep_to_pandas_resumes_from_its_store(tmp_path):
    """A second call finds every run in the store and prints the same table without running them again."""
    first = _run(EXAMPLES / "sweep_to_pandas.py", "--tiny", cwd=tmp_path)
    again = _run(EXAMPLES / "sweep_to_pandas.py", "--tiny", cwd=tmp_path)
    assert first.returncode == again.returncode == 0, again.stderr[-3000:]
    assert first.stdout == again.stdout
    assert len(list((tmp_path / "results/examples/sweep/runs").glob("*.json"))) == 8   # 2 filters x 2 N x 2 seeds


def test_every_example_is_in_the_gallery_and_on_the_site():
    """A script added to examples/ is run here and has a page under docs/examples/ that includes it."""
    scripts = {p.relative_to(EXAMPLES).as_posix() for p in EXAMPLES.rglob("*.py")} - {"own_data/model.py"}
    assert scripts == set(GALLERY)
    pages = "\n".join(p.read_text() for p in (ROOT / "docs" / "examples").glob("*.md"))
    for name in GALLERY:
        assert f'--8<-- "examples/{name}"' in pages, name


def _load_diagnostic(name: str):
    spec = importlib.util.spec_from_file_location(name, DIAGNOSTICS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_truth_side_share_counts_each_block_against_its_own_truth():
    """Catches a share taken over the wrong axis or against one block's truth for all: two blocks, the
    first with every particle on the truth's side, the second mirrored to the other side but for one."""
    share = _load_diagnostic("mode_weights").truth_side_share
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


def test_mode_weights_script_runs_and_reports_both_changes(tmp_path):
    """The diagnostic end to end on a small cheap run (EnKF, n = 2, N = 100, 3 steps), a typed --set included."""
    out = _run(DIAGNOSTICS / "mode_weights.py", "--filter", "enkf", "--dim", "2", "-N", "100", "--steps", "3",
               "--seed", "1", "--set", "inflation=1.0", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "sd of the change at the online analyses" in out.stdout
    steps = [ln for ln in out.stdout.splitlines() if ln.split() and ln.split()[0].isdigit()]
    assert len(steps) == 3 and all("->" in ln for ln in steps)
