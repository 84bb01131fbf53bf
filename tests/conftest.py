"""Study runs shared by several test modules, made once per session, and the
caches the tests share.

The tests compile the same small programs many times over, in this process
and in the study processes they start (which inherit the environment). jax's
persistent compilation cache, in the repo's ignored ``.cache/`` folder keyed
by the jax version, keeps those programs between runs: ``make test-slow``
reuses what ``make test`` compiled, and a rerun compiles only what changed.
"""

import fcntl
import importlib.metadata
import os
import shutil
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_CACHE = _ROOT / ".cache" / f"jax-{importlib.metadata.version('jax')}"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
# The ground truths the tests solve are kept there too, never in the user's
# cache: their file names hash everything that defines them.
os.environ["SAFEVF_CACHE"] = str(_ROOT / ".cache" / "truth")
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402
import pytest  # noqa: E402
import tiny  # noqa: E402

from safevf_jax import run_study  # noqa: E402
from safevf_jax.studies import cartpole, hovership  # noqa: E402

# jax starts here on its one CPU device, so that every study this process
# runs with ``--cpu-devices auto`` keeps it, whichever test comes first; the
# study processes the tests start get auto's count.
jax.devices()


def shared_run(tmp_path_factory, name: str, make) -> Path:
    """The folder ``name`` that ``make(folder)`` fills, made once per test run:
    under pytest-xdist every worker would otherwise train the same study, so
    the first to ask makes it under a lock and the others wait and read it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    out, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            make(out)
            done.touch()
    return out


def _hovership_runs(out: Path) -> None:
    assert run_study(hovership.SPEC, tiny.HOVERSHIP + ["--out", str(out / "study")]) == 0
    (study,) = (out / "study").iterdir()
    argv = tiny.HOVERSHIP + ["--out", str(out / "transfer"), "--phase", "transfer"]
    argv += ["--goal", "1.5", "--safety-checkpoint", str(study), "--no-tensorboard"]
    assert run_study(hovership.SPEC, argv) == 0


@pytest.fixture(scope="session")
def hovership_runs(tmp_path_factory):
    """The tiny hovership study, and a transfer run for goal 1.5 from its
    supervisor without TensorBoard: their run folders."""
    out = shared_run(tmp_path_factory, "hovership-runs", _hovership_runs)
    ((study,), (transfer,)) = ((out / "study").iterdir(), (out / "transfer").iterdir())
    return study, transfer


def _cartpole_run(out: Path) -> None:
    gammas = ",".join(map(str, tiny.CARTPOLE_GAMMAS))
    argv = tiny.CARTPOLE + ["--sweep", f"task.gamma={gammas}", "--out", str(out)]
    assert run_study(cartpole.SPEC, argv) == 0


@pytest.fixture(scope="session")
def cartpole_run(tmp_path_factory):
    """The tiny cart-pole study with one task γ per seed: its run folder."""
    (run_dir,) = shared_run(tmp_path_factory, "cartpole-runs", _cartpole_run).iterdir()
    return run_dir
