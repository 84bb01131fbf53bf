"""Seeds sharded over two (forced) CPU devices give the single-device results."""

import os
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent("""
    import sys
    import jax, numpy as np
    from envs.hovership import Hovership
    from safevf_jax import runner, sharding
    from safevf_jax.config import TrainConfig
    from safevf_jax.train import make_train

    cfg = TrainConfig(total_steps=300, update_after=100, hidden=(16, 16), batch_size=16)
    trainer = make_train(cfg, Hovership())
    keys = sharding.shard_seeds(jax.random.split(jax.random.PRNGKey(0), 4), 4)
    states = jax.jit(jax.vmap(trainer.init))(keys)
    states, metrics, _, _ = runner.run_seeds(trainer, states, chunk_periods=2, desc="",
                                             disable_progress=True)
    print(jax.device_count(), len(states.learner.critic[0]["w"].sharding.device_set))
    np.savez(sys.argv[1], w=np.asarray(states.learner.actor[1]["w"]),
             p=metrics["penalty"], q=metrics["q_loss"])
""")


def run(tmp_path, devices: int):
    out = tmp_path / f"out{devices}.npz"
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    counts = proc.stdout.strip().splitlines()[-1].split()
    return [int(c) for c in counts], np.load(out)


def test_two_devices_give_the_single_device_results(tmp_path):
    (one_dev, one_used), single = run(tmp_path, 1)
    (two_dev, two_used), sharded = run(tmp_path, 2)
    assert (one_dev, one_used) == (1, 1) and (two_dev, two_used) == (2, 2)
    # Each device runs its seeds with the same ops; only the batch size of the
    # matmuls changes (4 seeds or 2), which may reorder float sums slightly.
    np.testing.assert_allclose(sharded["w"], single["w"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(sharded["p"], single["p"], rtol=1e-5)
    np.testing.assert_allclose(sharded["q"], single["q"], rtol=1e-3)


def test_uneven_seeds_are_refused(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.hovership", "--seeds", "3", "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    assert "--seeds 3 does not divide evenly over 2 devices" in proc.stderr
    assert not any(tmp_path.iterdir())
