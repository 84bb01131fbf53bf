"""Importing the library, its figures and the envs leaves the process as it was."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# One fresh process for every test here, so that nothing this test session
# imported hides a change: the envs first, alone, then the library.
PROBE = """
import json, sys, time
import matplotlib
stdout, stderr = sys.stdout, sys.stderr
before = [matplotlib.get_backend(), matplotlib.rcParams["backend"]]
start = time.perf_counter()
import envs
seconds = time.perf_counter() - start
heavy = [m for m in ("orbax", "hj_reachability", "safevf_jax") if m in sys.modules]
import safevf_jax, safevf_jax.study.plots
after = [matplotlib.get_backend(), matplotlib.rcParams["backend"]]
same = [sys.stdout is stdout, sys.stderr is stderr]
print(json.dumps({"before": before, "after": after, "same_streams": same,
                  "envs_seconds": seconds, "envs_heavy": heavy}))
"""


@pytest.fixture(scope="module")
def fresh_import():
    """The probe's findings, and everything it printed besides."""
    # A backend other than the Agg that the figures draw with, so a switch shows.
    env = {**os.environ, "MPLBACKEND": "svg"}
    proc = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    *printed, last = proc.stdout.strip().splitlines()
    return json.loads(last), "\n".join(printed) + proc.stderr


def test_importing_changes_neither_the_streams_nor_the_matplotlib_backend(fresh_import):
    seen, _ = fresh_import
    assert seen["before"] == ["svg", "svg"]
    assert seen["after"] == seen["before"]
    assert seen["same_streams"] == [True, True]


def test_importing_the_envs_prints_none_of_mujocos_warp_notices(fresh_import):
    _, printed = fresh_import
    assert "Failed to import" not in printed


def test_importing_the_envs_loads_physics_only(fresh_import):
    # An env is physics: neither the library (with its orbax checkpoints) nor
    # the ground truth's PDE solver (hj_reachability) comes with it.
    seen, _ = fresh_import
    print(f"import envs: {seen['envs_seconds']:.1f} s")
    assert seen["envs_heavy"] == []
