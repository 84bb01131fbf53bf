"""Importing the library, its figures and the envs leaves the process as it was."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Run in a fresh process, so that nothing this test session imported hides a change.
PROBE = """
import json, sys
import matplotlib
stdout, stderr = sys.stdout, sys.stderr
before = [matplotlib.get_backend(), matplotlib.rcParams["backend"]]
import safevf_jax, safevf_jax.study.plots, envs
after = [matplotlib.get_backend(), matplotlib.rcParams["backend"]]
same = [sys.stdout is stdout, sys.stderr is stderr]
print(json.dumps({"before": before, "after": after, "same_streams": same}))
"""


def run_fresh(code: str) -> subprocess.CompletedProcess:
    # A backend other than the Agg that the figures draw with, so a switch shows.
    env = {**os.environ, "MPLBACKEND": "svg"}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )


def test_importing_changes_neither_the_streams_nor_the_matplotlib_backend():
    proc = run_fresh(PROBE)
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen["before"] == ["svg", "svg"]
    assert seen["after"] == seen["before"]
    assert seen["same_streams"] == [True, True]


def test_importing_the_envs_prints_none_of_mujocos_warp_notices():
    proc = run_fresh("import envs")
    assert "Failed to import" not in proc.stdout + proc.stderr


def test_importing_the_envs_loads_physics_only():
    # An env is physics: neither the library (with its orbax checkpoints) nor
    # the ground truth's PDE solver (hj_reachability) comes with it.
    code = (
        "import json, sys, time\nstart = time.perf_counter()\nimport envs\n"
        "seconds = time.perf_counter() - start\n"
        "heavy = [m for m in ('orbax', 'hj_reachability', 'safevf_jax') if m in sys.modules]\n"
        "print(json.dumps({'seconds': seconds, 'heavy': heavy}))"
    )
    seen = json.loads(run_fresh(code).stdout.strip().splitlines()[-1])
    print(f"import envs: {seen['seconds']:.1f} s")
    assert seen["heavy"] == []
