"""Seeds sharded over two (forced) CPU devices give the single-device results,
and two processes of one multi-host job the two-device results."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
import tiny

SCRIPT = textwrap.dedent("""
    import sys
    import jax, numpy as np
    from envs.hovership import Hovership
    from safevf_jax import SeedRunner, TrainConfig, make_train

    cfg = TrainConfig(total_steps=300, update_after=100, hidden=(16, 16), batch_size=16)
    trainer = make_train(cfg, Hovership())
    run = SeedRunner(4).train(trainer, jax.random.split(jax.random.PRNGKey(0), 4),
                              chunk_periods=2, progress=False)
    states, metrics = run.states, run.metrics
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


@pytest.mark.slow
def test_two_devices_give_the_single_device_results(tmp_path):
    (one_dev, one_used), single = run(tmp_path, 1)
    (two_dev, two_used), sharded = run(tmp_path, 2)
    assert (one_dev, one_used) == (1, 1) and (two_dev, two_used) == (2, 2)
    # Each device runs its seeds with the same ops; only the batch size of the
    # matmuls changes (4 seeds or 2), which may reorder float sums slightly.
    np.testing.assert_allclose(sharded["w"], single["w"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(sharded["p"], single["p"], rtol=1e-5)
    np.testing.assert_allclose(sharded["q"], single["q"], rtol=1e-3)


def numbers(tree):
    """Every number of a JSON tree, in order (None for a diverged seed's null)."""
    if isinstance(tree, dict):
        return [n for k in sorted(tree) for n in numbers(tree[k])]
    if isinstance(tree, list):
        return [n for v in tree for n in numbers(v)]
    return [float(tree)] if isinstance(tree, int | float) else []


@pytest.mark.slow
def test_seeds_that_do_not_divide_over_the_devices_are_padded_and_dropped(tmp_path):
    runs = {}
    for devices in (1, 4):
        out = tmp_path / str(devices)
        argv = [*tiny.HOVERSHIP, "--seeds", "6", "--cpu-devices", str(devices), "--out", str(out)]
        proc = subprocess.run(
            [sys.executable, "-m", "experiments.hovership", *argv],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        (runs[devices],) = out.iterdir()
    assert "computing 2 padding seeds" in proc.stdout
    one, four = (json.loads((runs[d] / "results.json").read_text()) for d in (1, 4))
    assert len(four["devices"]) == 4
    for phase in ("lss", "tlss", "sacpa", "curves"):
        a, b = numbers(one[phase]), numbers(four[phase])
        assert len(a) == len(b)
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6, err_msg=phase)
    assert len(four["tlss"]["failures"]) == 6
    for phase in ("lss", "tlss", "sacpa"):
        meta = json.loads((runs[4] / "checkpoints" / phase / "config.json").read_text())
        assert meta["seeds"] == 6
    with np.load(runs[4] / "metrics.npz") as m:
        assert m["lss/penalty"].shape[0] == m["tlss/test_return"].shape[0] == 6


def test_cpu_devices_after_jax_started_are_refused(tmp_path, capsys):
    from experiments import hovership

    jax.devices()
    argv = ["--seeds", "3", "--cpu-devices", "3", "--out", str(tmp_path)]
    assert hovership.main(argv) == 2
    assert "--cpu-devices 3: this process already runs jax on 1 CPU devices" in (
        capsys.readouterr().err
    )
    assert not any(tmp_path.iterdir())


def free_slurm_job_id() -> int:
    """A SLURM job id whose coordinator port (jax derives it from the id) is free here."""
    for job_id in range(1000, 4096):
        with socket.socket() as s:
            try:
                s.bind(("localhost", 61440 + job_id))
            except OSError:
                continue
            return job_id
    raise RuntimeError("no free coordinator port")


def study(out, n_processes: int = 1, args=()):
    """The tiny hovership study as ``n_processes`` processes of one SLURM-style job.
    Returns the run folder and each process's stdout."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
    if n_processes > 1:
        env |= {"SLURM_JOB_ID": str(free_slurm_job_id()), "SLURM_STEP_NODELIST": "localhost",
                "SLURM_NTASKS": str(n_processes), "SLURM_STEP_NUM_NODES": "1"}  # fmt: skip
    cmd = [
        sys.executable,
        "-m",
        "experiments.hovership",
        *tiny.HOVERSHIP,
        *args,
        "--out",
        str(out / "runs"),
    ]
    out.mkdir()
    # Files, not pipes: a process blocked on a full pipe would stall its peers'
    # collectives while the test waits on another process.
    logs = [(out / f"stdout{rank}", out / f"stderr{rank}") for rank in range(n_processes)]
    procs = []
    for rank, (stdout, stderr) in enumerate(logs):
        rank_env = env | {"SLURM_PROCID": str(rank), "SLURM_LOCALID": str(rank)}
        with stdout.open("w") as o, stderr.open("w") as e:
            procs.append(subprocess.Popen(cmd, env=rank_env, stdout=o, stderr=e, text=True))
    for p, (_, stderr) in zip(procs, logs, strict=True):
        assert p.wait(timeout=600) == 0, stderr.read_text()[-2000:]
    (run_dir,) = (out / "runs").iterdir()
    return run_dir, [stdout.read_text() for stdout, _ in logs]


def per_seed_results(run_dir):
    results = json.loads((run_dir / "results.json").read_text())
    return {k: results[k] for k in ("lss", "tlss", "sacpa", "curves")}


@pytest.mark.slow
def test_two_processes_give_the_two_device_results(tmp_path):
    two_devices, _ = study(tmp_path / "devices", args=["--cpu-devices", "2"])
    assert len(json.loads((two_devices / "results.json").read_text())["devices"]) == 2
    two_hosts, stdouts = study(tmp_path / "hosts", n_processes=2)
    results = json.loads((two_hosts / "results.json").read_text())
    assert results["complete"] and len(results["devices"]) == 2
    # Each process runs one seed with the same ops as one of the two forced
    # devices; the collectives between them only move values.
    assert per_seed_results(two_hosts) == per_seed_results(two_devices)
    for name in ("table.md", "reward.png", "viable_set.png"):
        assert (two_hosts / name).is_file()
    assert sorted(p.name for p in (two_hosts / "checkpoints").iterdir()) == ["lss", "sacpa", "tlss"]
    # Only the primary process reports.
    assert "results saved in" in stdouts[0]
    assert "run folder" not in stdouts[1] and "results saved in" not in stdouts[1]
