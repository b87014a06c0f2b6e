import os
import sys

import pytest
import torch

import genfilter as gf

sys.path.insert(0, os.path.dirname(__file__))  # for `import helpers`

# one thread: the test networks are small, and two threads on a busy 2-core machine oversubscribe
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The CLI sets PyTorch's threads to all cores by default: restore one after every test, or the
    tests that follow a CLI test run oversubscribed (2-5x slower on 2 cores)."""
    yield
    torch.set_num_threads(1)


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(12345)


@pytest.fixture
def registered():
    """Register test filters for the duration of one test only."""
    added = []

    def add(name, cls):
        gf.filters.register(name, cls)
        added.append(name)

    yield add
    for name in added:
        gf.filters._REGISTRY.pop(name, None)
