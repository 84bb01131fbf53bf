"""What every run records of the software and hardware it came from."""

import json
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from safevf_jax import TrainConfig, provenance, sac, save_learner

ROOT = Path(__file__).resolve().parents[1]


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True).stdout


def test_a_checkout_records_its_commit_its_versions_and_its_devices():
    record = provenance.record()
    assert record["commit"] == git("rev-parse", "HEAD").strip()
    tracked_changes = git("status", "--porcelain", "--untracked-files=no").strip()
    assert record["dirty"] == bool(tracked_changes)
    assert record["versions"]["jax"] == jax.__version__
    assert set(record["versions"]) >= {"jaxlib", "brax", "flax", "optax", "orbax-checkpoint"}
    assert record["versions"]["mujoco"] and record["versions"]["hj_reachability"]
    assert record["device_count"] == jax.device_count() and record["cpu"]


def test_the_cpu_s_vector_extensions_are_its_own_flags():
    flags = next(
        (line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
         if line.startswith(("flags", "Features"))),
        None,
    )  # fmt: skip
    if flags is None:
        pytest.skip("no flags line in /proc/cpuinfo")
    isa = provenance.record()["cpu_isa"].split()
    assert isa and set(isa) <= set(flags) and isa == sorted(isa)
    assert "pae" not in isa and ("sse2" in isa or "asimd" in isa)


def test_a_copy_outside_its_checkout_records_no_commit(tmp_path, monkeypatch):
    # As an installed wheel: the source folder is not the top of a git checkout.
    monkeypatch.setattr(provenance, "_SOURCE", tmp_path)
    record = provenance.record()
    assert record["commit"] is None and record["dirty"] is None
    assert record["versions"]["jax"] == jax.__version__


def test_a_checkpoints_config_records_the_provenance(tmp_path):
    cfg = TrainConfig.of(hidden=(4,))
    learner = sac.learner_init(jax.random.PRNGKey(0), 1, 1, cfg, cfg.hparams())
    stacked = jax.tree.map(lambda x: jnp.stack([x]), learner)
    path = save_learner(tmp_path / "ck", stacked, cfg=cfg, env_name="hovership")
    meta = json.loads((path / "config.json").read_text())
    assert meta["provenance"]["commit"] == git("rev-parse", "HEAD").strip()
    assert meta["provenance"]["versions"]["orbax-checkpoint"]
