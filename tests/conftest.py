"""Study runs shared by several test modules, made once per session, and a
compilation cache for the session.

The tests compile the same small programs many times over, in this process
and in the study processes they start (which inherit the environment), so
jax's persistent compilation cache, in a folder of this session's own, saves
most of their compile time.
"""

import os
import shutil
import tempfile

_CACHE = tempfile.mkdtemp(prefix="safevf-jax-compile-cache-")
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
# Ground truths the tests solve go to a folder of the session's own, never
# to the user's cache.
_TRUTH_CACHE = tempfile.mkdtemp(prefix="safevf-jax-truth-cache-")
os.environ["SAFEVF_CACHE"] = _TRUTH_CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402
import pytest  # noqa: E402
import tiny  # noqa: E402

from experiments import cartpole, hovership  # noqa: E402

# jax starts here on its one CPU device, so that every study this process
# runs with ``--cpu-devices auto`` keeps it, whichever test comes first; the
# study processes the tests start get auto's count.
jax.devices()


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_CACHE, ignore_errors=True)
    shutil.rmtree(_TRUTH_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def hovership_runs(tmp_path_factory):
    """The tiny hovership study, and a transfer run for goal 1.5 from its
    supervisor without TensorBoard: their run folders."""
    out = tmp_path_factory.mktemp("hovership-runs")
    assert hovership.main(tiny.HOVERSHIP + ["--out", str(out / "study")]) == 0
    (study,) = (out / "study").iterdir()
    argv = tiny.HOVERSHIP + ["--out", str(out / "transfer"), "--phase", "transfer"]
    argv += ["--goal", "1.5", "--safety-checkpoint", str(study), "--no-tensorboard"]
    assert hovership.main(argv) == 0
    (transfer,) = (out / "transfer").iterdir()
    return study, transfer


@pytest.fixture(scope="session")
def cartpole_run(tmp_path_factory):
    """The tiny cart-pole study with one task γ per seed: its run folder."""
    out = tmp_path_factory.mktemp("cartpole-runs")
    gammas = ",".join(map(str, tiny.CARTPOLE_GAMMAS))
    assert (
        cartpole.main(tiny.CARTPOLE + ["--sweep", f"task.gamma={gammas}", "--out", str(out)]) == 0
    )
    (run_dir,) = out.iterdir()
    return run_dir
