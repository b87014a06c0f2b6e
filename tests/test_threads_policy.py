"""OpenMP's wait policy: genfilter makes waiting threads sleep unless the user chose a policy.

With the spinning default, a 2-thread run on 2 cores beside one busy process took OTF's spin-up at
`compare`'s size from 9.6 s to over 590 s (see ``genfilter._torch``). These tests catch the policy lost
(import order changed, the call removed) and a user's own choice overridden. They check the environment
a fresh interpreter sees, since OpenMP reads it once, when torch loads.
"""
import os
import subprocess
import sys

import pytest

PROBE = "import genfilter, os, torch; print(os.environ.get('OMP_WAIT_POLICY'))"


def _probe(env_policy: str | None, code: str = PROBE) -> str:
    """What ``code`` prints in a fresh interpreter whose OMP_WAIT_POLICY is ``env_policy`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if env_policy is not None:
        env["OMP_WAIT_POLICY"] = env_policy
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_importing_genfilter_first_makes_openmp_passive():
    assert _probe(None) == "PASSIVE"


@pytest.mark.parametrize("policy", ["ACTIVE", "passive"])
def test_a_users_own_policy_is_kept(policy):
    assert _probe(policy) == policy


def test_torch_imported_first_is_reported_not_changed():
    code = ("import torch; from genfilter._torch import passive_openmp; "
            "import os; print(passive_openmp(), os.environ.get('OMP_WAIT_POLICY'))")
    assert _probe(None, code).split() == ["False", "None"]
