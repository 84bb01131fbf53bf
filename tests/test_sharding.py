"""Seeds sharded over two (forced) CPU devices give the single-device results,
and two processes of one multi-host job the two-device results."""

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest
import tiny

from safevf_jax import run_study, sharding

SCRIPT = textwrap.dedent("""
    import sys
    import jax, numpy as np
    from envs.hovership import Hovership
    from safevf_jax import SeedRunner, TrainConfig, make_train

    cfg = TrainConfig.of(total_steps=300, update_after=100, hidden=(16, 16), batch_size=16)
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
    from safevf_jax.studies import hovership

    jax.devices()
    argv = ["--seeds", "3", "--cpu-devices", "3", "--out", str(tmp_path)]
    assert run_study(hovership.SPEC, argv) == 2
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


def launch(out, n_processes: int, argv):
    """``python -m experiments.hovership ARGV`` as ``n_processes`` processes of
    one SLURM-style job, logging to files in ``out``: the processes and their
    (stdout, stderr) files."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
    if n_processes > 1:
        env |= {"SLURM_JOB_ID": str(free_slurm_job_id()), "SLURM_STEP_NODELIST": "localhost",
                "SLURM_NTASKS": str(n_processes), "SLURM_STEP_NUM_NODES": "1"}  # fmt: skip
    cmd = [sys.executable, "-m", "experiments.hovership", *argv]
    out.mkdir(exist_ok=True)
    # Files, not pipes: a process blocked on a full pipe would stall its peers'
    # collectives while the test waits on another process.
    logs = [(out / f"stdout{rank}", out / f"stderr{rank}") for rank in range(n_processes)]
    procs = []
    for rank, (stdout, stderr) in enumerate(logs):
        rank_env = env | {"SLURM_PROCID": str(rank), "SLURM_LOCALID": str(rank)}
        with stdout.open("w") as o, stderr.open("w") as e:
            procs.append(subprocess.Popen(cmd, env=rank_env, stdout=o, stderr=e, text=True))
    return procs, logs


def finish(procs, logs):
    """Waits for every process to succeed; returns each one's stdout."""
    for p, (_, stderr) in zip(procs, logs, strict=True):
        assert p.wait(timeout=600) == 0, stderr.read_text()[-2000:]
    return [stdout.read_text() for stdout, _ in logs]


def study(out, n_processes: int = 1, args=()):
    """The tiny hovership study as ``n_processes`` processes of one SLURM-style job.
    Returns the run folder and each process's stdout."""
    procs, logs = launch(out, n_processes, [*tiny.HOVERSHIP, *args, "--out", str(out / "runs")])
    stdouts = finish(procs, logs)
    (run_dir,) = (out / "runs").iterdir()
    return run_dir, stdouts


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


def test_physical_cores_count_cores_not_hyperthreads_and_only_allowed_ones(tmp_path):
    # Two sockets of two cores, each core with two hyperthreads: CPUs 0-7.
    blocks = []
    for cpu in range(8):
        socket, core = divmod(cpu % 4, 2)
        blocks.append(f"processor\t: {cpu}\nphysical id\t: {socket}\ncore id\t\t: {core}\n")
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("\n".join(blocks))
    assert sharding.physical_cores(str(cpuinfo), set(range(8))) == 4
    # CPUs 0 and 4 are the two threads of socket 0's core 0.
    assert sharding.physical_cores(str(cpuinfo), {0, 4}) == 1
    assert sharding.physical_cores(str(cpuinfo), {0, 1, 4}) == 2
    # Without core ids (some ARM kernels), each allowed CPU counts.
    cpuinfo.write_text("processor\t: 0\n\nprocessor\t: 1\n")
    assert sharding.physical_cores(str(cpuinfo), {0, 1}) == 2
    assert sharding.physical_cores(str(tmp_path / "missing"), {0, 1, 2}) == 3


@pytest.mark.parametrize("text", ["0", "-2", "2.5", "two", ""])
def test_bad_cpu_device_counts_are_refused(text):
    with pytest.raises(ValueError, match=f"{text!r} is not a positive integer or auto"):
        sharding.parse_cpu_devices(text)
    assert sharding.parse_cpu_devices("auto") == "auto"
    assert sharding.parse_cpu_devices("3") == 3


def device_count_after(choice, extra_env=None) -> tuple[int, int]:
    """A new process's device count after ``use_cpu_devices(choice)``, and its physical cores."""
    code = ("import jax; from safevf_jax import sharding; "
            f"sharding.use_cpu_devices({choice!r}); "
            "print(jax.device_count(), sharding.physical_cores())")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "JAX_", "XLA_"))}
    proc = subprocess.run([sys.executable, "-c", code], env=env | (extra_env or {}),
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    devices, cores = proc.stdout.split()
    return int(devices), int(cores)


def test_auto_gives_one_device_per_physical_core_to_a_process_alone():
    devices, cores = device_count_after("auto")
    assert devices == cores and 1 <= cores <= len(os.sched_getaffinity(0))
    # In a multi-process job the launcher has laid out the processes: jax's default.
    assert device_count_after("auto", {"JAX_NUM_PROCESSES": "2"})[0] == 1
    assert device_count_after(3)[0] == 3


def test_auto_keeps_the_devices_of_a_process_already_running_jax():
    running = jax.device_count()
    sharding.use_cpu_devices("auto")
    assert jax.device_count() == running


@pytest.mark.slow
def test_a_rerun_on_auto_devices_reproduces_the_run_bit_for_bit(tmp_path):
    first, _ = study(tmp_path / "first")
    again, _ = study(tmp_path / "again")
    results = json.loads((first / "results.json").read_text())
    assert len(results["devices"]) == sharding.physical_cores()
    assert per_seed_results(again) == per_seed_results(first)
    count = len(results["devices"])
    assert f"Seeds sharded over {count} cpu device" in (first / "table.md").read_text()


# How soon the job stops after one of its processes is killed: the survivor's
# next collective fails at once (well under a second here); one computing
# outside a collective is stopped by the coordinator's heartbeat timeout.
STOP_BOUND_S = sharding.HEARTBEAT_TIMEOUT_S + 10


@pytest.mark.slow
def test_a_killed_process_stops_the_job_fast_and_resume_finishes_it(tmp_path):
    args = ["--set", "all.total_steps=1000"]
    whole, _ = study(tmp_path / "whole", n_processes=2, args=args)
    out = tmp_path / "killed"
    procs, logs = launch(out, 2, [*tiny.HOVERSHIP, *args, "--out", str(out / "runs")])
    # Kill process 1 once LSS has written a checkpoint, mid-phase.
    deadline = time.monotonic() + 300
    while not list(out.glob("runs/*/progress/lss/*")) and time.monotonic() < deadline:
        assert procs[0].poll() is None, logs[0][1].read_text()[-2000:]
        time.sleep(0.1)
    procs[1].kill()
    killed = time.monotonic()
    procs[1].wait()
    assert procs[0].wait(timeout=STOP_BOUND_S + 60) != 0
    assert time.monotonic() - killed <= STOP_BOUND_S
    assert "error: process 0 of 2 stops the job" in logs[0][1].read_text()
    (folder,) = (out / "runs").iterdir()
    assert not (folder / "checkpoints" / "lss").exists()
    resumed = out / "resumed"
    finish(*launch(resumed, 2, ["--resume", str(folder), "--no-progress"]))
    assert json.loads((folder / "results.json").read_text())["complete"]
    assert per_seed_results(folder) == per_seed_results(whole)
