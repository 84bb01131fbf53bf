"""Resume after a kill or Ctrl-C, bad input, and seeds that diverge."""

import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.hovership import Hovership
from experiments.__main__ import main as experiments_main
from safevf_jax import SeedRunner
from safevf_jax.checkpoint import ChunkCheckpoints
from safevf_jax.config import TrainConfig
from safevf_jax.study import run_dir as run_dirs
from safevf_jax.study.config import StudyConfig
from safevf_jax.train import make_train
from safevf_jax.trees import diverged

ROOT = Path(__file__).resolve().parents[1]

# Ten LSS chunks and six of each task phase, a checkpoint after each; the task
# phases update in their last two periods only. Seed 1's LSS learning rate makes
# it diverge on purpose.
STUDY = [
    "--preset", "smoke", "--seeds", "2", "--set", "lss.total_steps=1000", "--set",
    "task.total_steps=600", "--set", "all.hidden=(16,16)", "--set", "lss.update_after=200",
    "--set", "task.update_after=500",
    "--eval-every", "100", "--checkpoint-every", "100", "--eval-steps", "20", "--test-len", "20",
    "--sweep", "lss.lr=3e-3,1e30", "--no-progress",
]  # fmt: skip


def start(args, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "experiments.hovership", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def finish(proc):
    out, err = proc.communicate(timeout=600)
    return proc.returncode, out, err


def saved_steps(run_dir: Path, phase: str) -> list[int]:
    folder = run_dir / "progress" / phase
    return (
        sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.is_dir() else []
    )


def wait_for_checkpoint(proc, out: Path, phase: str, at_least: int) -> Path:
    """Polls until the run in ``out`` has a complete checkpoint of ``phase`` at
    ``at_least`` steps or more; returns its run folder."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        for run_dir in out.glob("hovership-*"):
            if any(s >= at_least for s in saved_steps(run_dir, phase)):
                return run_dir
        time.sleep(0.01)
    raise AssertionError(f"no {phase} checkpoint at {at_least} steps within 300 s")


def per_seed_results(run_dir: Path) -> str:
    """Everything a run computed, as JSON text (so NaN-free and exact)."""
    results = json.loads((run_dir / "results.json").read_text())
    assert results["complete"] is True
    return json.dumps({k: results[k] for k in ("lss", "tlss", "sacpa", "curves")}, sort_keys=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted study."""
    out = tmp_path_factory.mktemp("reference")
    code, _, err = finish(start(STUDY + ["--out", str(out)], out))
    assert code == 0, err
    (run_dir,) = out.iterdir()
    return run_dir


@pytest.mark.slow
def test_ctrl_c_then_sigkill_then_resume_matches_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "runs"
    proc = start(STUDY + ["--out", str(out)], tmp_path)
    run_dir = wait_for_checkpoint(proc, out, "lss", 200)
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    assert f"--resume {run_dir}" in err
    interrupted_at = saved_steps(run_dir, "lss")[-1]
    assert 200 <= interrupted_at < 1000, "Ctrl-C must stop LSS mid-phase"
    assert len(saved_steps(run_dir, "lss")) <= 2, "keeps the last --keep-checkpoints"

    proc = start(["--resume", str(run_dir)], tmp_path)
    wait_for_checkpoint(proc, out, "tlss", 200)
    proc.send_signal(signal.SIGKILL)
    finish(proc)
    assert 200 <= saved_steps(run_dir, "tlss")[-1] < 600, "SIGKILL must land mid-TL-SS"
    partial = json.loads((run_dir / "results.json").read_text())
    assert "lss" in partial and "tlss" not in partial and partial["complete"] is False

    # What the resume reads back is the study's config and nothing else.
    saved = json.loads((run_dir / run_dirs.STUDY_FILE).read_text())
    assert set(saved) == {f.name for f in dataclasses.fields(StudyConfig)}
    assert saved == partial["config"]
    code, stdout, err = finish(start(["--resume", str(run_dir)], tmp_path))
    assert code == 0, err
    assert "resuming run folder" in stdout
    assert per_seed_results(run_dir) == per_seed_results(reference)
    assert not (run_dir / "progress").exists()


@pytest.mark.slow
def test_a_diverged_seed_is_reported_and_left_out_of_the_means(reference):
    results = json.loads((reference / "results.json").read_text())
    assert results["lss"]["diverged"] == [False, True]
    # Its supervisor is non-finite, so TL-SS seed 1 is left out too; SAC-PA's is not.
    assert results["diverged_seeds"] == {"lss": [1], "tlss": [1]}
    assert results["sacpa"]["diverged"] == [False, False]
    assert results["lss"]["misclassified"][0] is not None
    table = (reference / "table.md").read_text()
    assert "LSS: seeds [1] diverged" in table and "TL-SS: seeds [1] diverged" in table
    # The sweep gives each learning rate its own row; the diverged seed's has no figures.
    main_table = table.split("\n\n")[0]
    rows = [line for line in main_table.splitlines() if line.startswith("| LSS (")]
    assert [row.split(" | ")[0] for row in rows] == ["| LSS (lr=0.003)", "| LSS (lr=1e+30)"]
    misclassified = results["lss"]["misclassified"]
    # Seed 1's NaN critic calls nothing safe (NaN > 0 is false): its every
    # error is a viable cell called unsafe: the viable fraction of vibly's Q_V
    # (which the study's matches cell for cell), 13439 of 201 x 161 = 32361.
    with np.load(ROOT / "tests" / "data" / "vibly_hover_map.npz") as vibly:
        viable = int(vibly["Q_V"].sum()) / vibly["Q_V"].size
    assert viable == pytest.approx(13439 / 32361)
    assert misclassified[1] == pytest.approx(viable, rel=1e-6)
    assert results["lss"]["false_unsafe"][1] == pytest.approx(viable, rel=1e-6)
    assert results["lss"]["false_safe"][1] == 0.0
    m = misclassified[0]
    assert rows[0].endswith(f"| {m:.4f} [{m:.4f}, {m:.4f}] |") and rows[1].endswith("| n/a |")


def tiny_trainer():
    cfg = TrainConfig.of(total_steps=400, update_after=100, hidden=(16, 16), batch_size=16)
    return make_train(cfg, Hovership())


def run_tiny(trainer, lrs, **kwargs):
    keys = jax.random.split(jax.random.PRNGKey(3), len(lrs))
    hp = trainer.cfg.seed_hparams(len(lrs), lr=lrs)
    run = SeedRunner(len(lrs)).train(
        trainer, keys, hp=hp, chunk_periods=2, progress=False, **kwargs
    )
    return run.states, run.metrics, run.evals, run.wall_s


def test_a_per_seed_learning_rate_diverges_one_seed_and_leaves_the_others_bit_identical():
    trainer = tiny_trainer()
    calm, calm_metrics, _, _ = run_tiny(trainer, [1e-3, 1e-3, 1e-3])
    wild, wild_metrics, _, _ = run_tiny(trainer, [1e-3, 1e30, 1e-3])
    np.testing.assert_array_equal(diverged(calm_metrics), [False, False, False])
    np.testing.assert_array_equal(diverged(wild_metrics), [False, True, False])
    assert not np.isfinite(np.asarray(wild.learner.critic[0]["w"][1])).all()
    for a, b in zip(jax.tree.leaves(calm.learner), jax.tree.leaves(wild.learner), strict=True):
        np.testing.assert_array_equal(np.asarray(a)[[0, 2]], np.asarray(b)[[0, 2]])
    for k in calm_metrics:
        np.testing.assert_array_equal(calm_metrics[k][[0, 2]], wild_metrics[k][[0, 2]], k)


def test_a_seed_diverged_if_any_of_its_periods_went_nonfinite():
    # Seed 0 stays finite, seed 1 goes non-finite in its last period, seed 2 in its first.
    nonfinite = np.array([[False, False, False], [False, False, True], [True, False, False]])
    np.testing.assert_array_equal(diverged({"nonfinite": nonfinite}), [False, True, True])


def test_ctrl_c_in_the_runner_saves_a_checkpoint_that_resumes_bit_for_bit(tmp_path):
    trainer = tiny_trainer()
    # Three seeds, as in the divergence test: the same compiled chunk.
    lrs = [1e-3, 2e-3, 1e-3]
    ref_states, ref_metrics, ref_evals, _ = run_tiny(
        trainer, lrs, on_chunk=lambda s, step: {"p": s.learner.penalty.value}
    )
    checkpoints = ChunkCheckpoints(tmp_path / "ck", every_steps=10_000, keep=2)

    def interrupt_at_200(states, step):
        if step == 200:
            os.kill(os.getpid(), signal.SIGINT)
        return {"p": states.learner.penalty.value}

    with pytest.raises(KeyboardInterrupt):
        run_tiny(trainer, lrs, on_chunk=interrupt_at_200, checkpoints=checkpoints)
    assert checkpoints.latest_step() == 200
    states, metrics, evals, _ = run_tiny(
        trainer,
        lrs,
        on_chunk=lambda s, step: {"p": s.learner.penalty.value},
        checkpoints=checkpoints,
    )
    assert checkpoints.latest_step() == 400
    np.testing.assert_array_equal(evals["step"], ref_evals["step"])
    np.testing.assert_array_equal(evals["p"], ref_evals["p"])
    for k in ref_metrics:
        np.testing.assert_array_equal(metrics[k], ref_metrics[k], k)
    for a, b in zip(jax.tree.leaves(ref_states), jax.tree.leaves(states), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_write_killed_midway_leaves_the_previous_checkpoint_the_latest(tmp_path):
    state = {"w": jnp.arange(3.0), "key": jax.random.PRNGKey(1)}
    record = {"metrics": {"failures": np.ones((1, 2), np.float32)}}
    ChunkCheckpoints(tmp_path, every_steps=1, keep=2).save(100, state, record)
    # What orbax leaves of a save that was killed: its unfinalized temporary folder.
    partial = tmp_path / "200.orbax-checkpoint-tmp-1765584000"
    partial.mkdir()
    (partial / "state").mkdir()
    (partial / "state" / "_METADATA").write_text("{trunc")
    reopened = ChunkCheckpoints(tmp_path, every_steps=1, keep=2)
    step, restored, restored_record = reopened.restore(state)
    assert step == 100
    np.testing.assert_array_equal(restored["w"], state["w"])
    np.testing.assert_array_equal(restored_record["metrics"]["failures"], [[1, 1]])
    # A damaged latest checkpoint falls back on the one kept before it.
    reopened.save(300, {**state, "w": state["w"] + 1}, record)
    (tmp_path / "300" / "state" / "manifest.ocdbt").unlink()
    assert reopened.restore(state)[0] == 100


def test_seed_hparams_refuses_a_wrong_count_or_a_bad_value():
    cfg = TrainConfig.of()
    with pytest.raises(ValueError, match="one per seed needs 3"):
        cfg.seed_hparams(3, lr=[1e-3, 1e-3])
    with pytest.raises(ValueError, match="lr=-1.0"):
        cfg.seed_hparams(2, lr=[1e-3, -1.0])
    with pytest.raises(ValueError, match="not a per-seed hyperparameter"):
        cfg.seed_hparams(2, batch_size=[1, 2])
    hp = cfg.seed_hparams(2, gamma=[0.9, 0.99])
    np.testing.assert_allclose(hp.gamma, [0.9, 0.99])
    assert hp.lr.shape == (2,) and hp.lr.dtype == jnp.float32


# --- bad input ------------------------------------------------------------


def copy_checkpoint(reference: Path, tmp_path: Path, change=None) -> Path:
    path = tmp_path / "ck"
    shutil.copytree(reference / "checkpoints" / "lss", path)
    if change is not None:
        change(path)
    return path


def first_data_file(path: Path) -> Path:
    return next(
        f for f in sorted((path / "state").rglob("*")) if f.is_file() and f.parent.name == "d"
    )


def truncate(path):
    f = first_data_file(path)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def corrupt(path):
    f = first_data_file(path)
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))


def other_env(path):
    meta = json.loads((path / "config.json").read_text())
    (path / "config.json").write_text(json.dumps({**meta, "env": "cartpole"}))


def garbled_config(path):
    (path / "config.json").write_text('{"env": "hovership"')


def unfinished(reference: Path, tmp_path: Path) -> Path:
    path = tmp_path / "unfinished"
    shutil.copytree(reference, path)
    results = json.loads((path / "results.json").read_text())
    (path / "results.json").write_text(json.dumps({**results, "complete": False}))
    return path


def without_results(reference: Path, tmp_path: Path) -> Path:
    path = tmp_path / "no-results"
    path.mkdir()
    shutil.copy(reference / run_dirs.STUDY_FILE, path)
    return path


HIDDEN = ["--set", "all.hidden=(16,16)"]
TRANSFER = ["--phase", "transfer", "--seeds", "2", *HIDDEN, "--safety-checkpoint"]

# (name, argv builder(reference, tmp_path), text the one-line error must contain)
BAD_INPUT = [
    ("unknown env", lambda r, t: ["bogus"], "unknown env 'bogus'"),
    ("unknown phase", lambda r, t: ["hovership", "--phase", "bogus"], "--phase 'bogus'"),
    ("zero seeds", lambda r, t: ["hovership", "--seeds", "0"], "--seeds"),
    ("negative seeds", lambda r, t: ["hovership", "--seeds", "-3"], "-3"),
    ("fractional seeds", lambda r, t: ["hovership", "--seeds", "2.5"], "'2.5'"),
    ("zero cpu devices", lambda r, t: ["hovership", "--cpu-devices", "0"], "--cpu-devices"),
    ("negative lr", lambda r, t: ["hovership", "--set", "lss.lr=-1"], "lr=-1"),
    ("zero lr", lambda r, t: ["hovership", "--set", "task.lr=0"], "lr=0"),
    ("gamma above 1", lambda r, t: ["hovership", "--set", "lss.gamma=1.5"], "gamma=1.5"),
    ("gamma 0", lambda r, t: ["cartpole", "--set", "task.gamma=0"], "gamma=0"),
    ("cart-pole goal off the rail", lambda r, t: ["cartpole", "--goal", "2.5"], "--goal 2.5"),
    ("hovership goal above the ceiling", lambda r, t: ["hovership", "--goal", "3"], "--goal 3.0"),
    ("unknown field", lambda r, t: ["hovership", "--set", "lss.bogus=1"], "'bogus'"),
    ("unknown set phase", lambda r, t: ["hovership", "--set", "foo.lr=1"], "'foo'"),
    (
        "batch above buffer",
        lambda r, t: ["hovership", "--set", "lss.batch_size=6000"],
        "batch_size=6000",
    ),
    (
        "critic normaliser not sized to the observation",
        lambda r, t: ["hovership", "--seeds", "2", "--set", "all.critic_obs_scale=[1.0, 2.0]"],
        "normaliser.scale=(1.0, 2.0): needs 1 entries",
    ),
    (
        "critic normaliser scale of 0",
        lambda r, t: ["hovership", "--set", "all.critic_obs_scale=[0.0]"],
        "every entry must be > 0",
    ),
    (
        "sweep of the wrong length",
        lambda r, t: ["hovership", "--seeds", "3", "--sweep", "lss.lr=1e-3,2e-3"],
        "one per seed needs 3",
    ),
    ("NaN swept lr", lambda r, t: ["hovership", "--seeds", "1", "--sweep", "lss.lr=nan"], "lr=nan"),
    (
        "transfer without a checkpoint",
        lambda r, t: ["hovership", "--phase", "transfer"],
        "needs --safety-checkpoint",
    ),
    (
        "lss with a checkpoint",
        lambda r, t: ["hovership", "--phase", "lss", "--safety-checkpoint", str(r)],
        "takes no --safety-checkpoint",
    ),
    (
        "mismatched LSS and TL-SS networks",
        lambda r, t: ["hovership", "--set", "lss.hidden=(8,8)"],
        "hidden must match; lss [8, 8], tlss [256, 256]",
    ),
    (
        "negative swept lr",
        lambda r, t: ["hovership", "--seeds", "1", "--sweep", "task.lr=-1"],
        "lr=-1.0",
    ),
    (
        "checkpoint at nothing",
        lambda r, t: ["hovership", *TRANSFER, str(t / "nope")],
        "does not exist",
    ),
    (
        "checkpoint folder without a checkpoint",
        lambda r, t: ["hovership", *TRANSFER, str(t)],
        "is not a learner checkpoint",
    ),
    (
        "truncated checkpoint",
        lambda r, t: ["hovership", *TRANSFER, str(copy_checkpoint(r, t, truncate))],
        "corrupt or truncated",
    ),
    (
        "corrupt checkpoint",
        lambda r, t: ["hovership", *TRANSFER, str(copy_checkpoint(r, t, corrupt))],
        "corrupt or truncated",
    ),
    (
        "garbled checkpoint config",
        lambda r, t: ["hovership", *TRANSFER, str(copy_checkpoint(r, t, garbled_config))],
        "is not a valid checkpoint config",
    ),
    (
        "checkpoint of another env",
        lambda r, t: ["hovership", *TRANSFER, str(copy_checkpoint(r, t, other_env))],
        "is for env 'cartpole'",
    ),
    (
        "checkpoint of another network shape",
        lambda r, t: [
            "hovership",
            "--phase",
            "transfer",
            "--seeds",
            "2",
            "--set",
            "all.hidden=(32,32)",
            "--safety-checkpoint",
            str(r),
        ],  # fmt: skip
        "hidden must match; lss [16, 16], tlss [32, 32]",
    ),
    (
        "checkpoint of another seed count",
        lambda r, t: [
            "hovership",
            "--phase",
            "transfer",
            "--seeds",
            "4",
            *HIDDEN,
            "--safety-checkpoint",
            str(r),
        ],  # fmt: skip
        "has 2 seeds; --seeds is 4",
    ),
    ("resume of a finished run", lambda r, t: ["hovership", "--resume", str(r)], "is finished"),
    (
        "resume of a foreign folder",
        lambda r, t: ["hovership", "--resume", str(t)],
        "not a run folder of this project",
    ),
    (
        "resume of a folder without results",
        lambda r, t: ["hovership", "--resume", str(without_results(r, t))],
        "results.json is missing",
    ),
    ("resume of nothing", lambda r, t: ["hovership", "--resume", str(t / "x")], "no such run"),
    (
        "resume of another env's run",
        lambda r, t: ["cartpole", "--resume", str(unfinished(r, t))],
        "is a 'hovership' run",
    ),
    (
        "output folder that is a file",
        lambda r, t: ["hovership", "--seeds", "2", "--out", str(r / "table.md")],
        "--out",
    ),
]


def folder_state(path: Path) -> dict:
    return {
        str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
@pytest.mark.parametrize("argv", [c[1] for c in BAD_INPUT], ids=[c[0] for c in BAD_INPUT])
def test_bad_input_is_one_line_exit_2_and_changes_nothing(argv, reference, tmp_path, capfd):
    message = next(m for _, a, m in BAD_INPUT if a is argv)
    before = folder_state(reference.parent)
    args = argv(reference, tmp_path)
    if "--out" not in args and args[0] != "bogus":
        args += ["--out", str(tmp_path / "runs")]
    assert experiments_main(args) == 2
    captured = capfd.readouterr()
    assert message in captured.err, captured.err
    assert len(captured.err.strip().splitlines()) == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    assert folder_state(reference.parent) == before
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("text", [None, "not json", "[]", '{"complete": true}'])
def test_reading_the_results_of_a_folder_that_is_not_a_run_folder_names_it(tmp_path, text):
    if text is not None:
        (tmp_path / "results.json").write_text(text)
    with pytest.raises(run_dirs.RunDirError, match="is not a run folder") as err:
        run_dirs.read_results(tmp_path)
    assert str(tmp_path) in str(err.value) and len(str(err.value).splitlines()) == 1


def test_the_results_of_a_run_folder_read_back_as_written(tmp_path):
    results = {"complete": False, "config": {"env": "hovership"}, "lss": {"failures": [3, None]}}
    run_dirs.write_json(tmp_path / "results.json", results)
    assert run_dirs.read_results(tmp_path) == results


def test_an_existing_run_folder_name_is_never_reused(tmp_path, monkeypatch):
    monkeypatch.setattr(time, "strftime", lambda fmt: "20260101-000000")
    first = run_dirs.new_run_dir(tmp_path, "hovership")
    (first / "results.json").write_text("{}")
    second = run_dirs.new_run_dir(tmp_path, "hovership")
    assert second != first and second.name == "hovership-20260101-000000-1"
    assert (first / "results.json").read_text() == "{}"


def test_no_pickle_anywhere():
    sources = [*ROOT.glob("safevf_jax/**/*.py"), *ROOT.glob("experiments/**/*.py")]
    assert ROOT / "safevf_jax" / "study" / "metrics_file.py" in sources
    for path in sources:
        text = path.read_text()
        assert not re.search(r"import pickle|pickle\.|allow_pickle=True", text), path
        # np.load only with pickles refused explicitly.
        for call in re.findall(r"np\.load\([^)]*\)", text):
            assert "allow_pickle=False" in call, (path, call)
