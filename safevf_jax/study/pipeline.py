"""A study end to end: LSS (unless a safety checkpoint is given), then TL-SS
and SAC-PA, into a run folder, resumable after an interruption.

A study module (``experiments.hovership``, ``experiments.cartpole``,
``experiments.pendulum``) is a ``StudySpec``: its presets, its task settings
and how to build its envs; ``run_study(spec, argv)`` is its command line.
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from safevf_jax import checkpoint, sharding
from safevf_jax.study import cli, metrics_file, plots, report, run_dir
from safevf_jax.study.cli import Options, UsageError
from safevf_jax.study.config import PHASE_LABELS, PHASES, StudyConfig
from safevf_jax.study.live_log import LiveLog
from safevf_jax.study.phases import GroundTruth, PhaseRun, phase_keys, train_lss, train_task
from safevf_jax.supervisor import checkpoint_path, load_learner


@dataclasses.dataclass(frozen=True)
class StudyEnvs:
    """The four envs of a study, each a safe env (``info["failed"]``,
    ``failure_obs``); one env may fill several roles."""

    safety: object  # LSS learns on it (r = 0)
    lss_eval: object  # the empty-set / misjudgment run starts from its reset
    task: object  # TL-SS and SAC-PA learn on it
    start: object  # TL-SS's viable starts are screened from its resets
    # The test episodes run on it; None: on ``task``.
    test: object | None = None
    # Further empty-set / misjudgment runs, name -> env: ``empty_set_rate_NAME``, ...
    lss_eval_extra: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """What makes a study of one env: its presets (the first is the default),
    its task settings' dataclass, how to build its envs from a config, and
    optional extras for the outputs (a ground truth, Q̂_V arrays, the paper's
    figures). ``module`` is the module that runs it, for ``--help`` and the
    resume command (default ``experiments.<env_name>``)."""

    env_name: str
    description: str
    presets: dict[str, StudyConfig]
    task_cls: type
    make_envs: Callable[[StudyConfig], StudyEnvs]
    reward_title: Callable[[StudyConfig], str]
    ground_truth: Callable[[], GroundTruth] | None = None
    # Whether the task has an episode-ending goal (goal_fraction.png).
    task_has_goal: bool = False
    # Arrays for metrics.npz made from every seed's trained LSS critic (Q̂_V maps).
    lss_arrays: Callable[[object, StudyConfig], dict] | None = None
    # The paper's and the original code's figures for table.md, keyed "phase/figure".
    reference: dict = dataclasses.field(default_factory=dict)
    module: str | None = None

    @property
    def command(self) -> str:
        return f"python -m {self.module or 'experiments.' + self.env_name}"


def say(text: str) -> None:
    """Prints on the primary process only, so a multi-host run reports once."""
    if sharding.is_primary():
        print(text, flush=True)


def run_study(spec: StudySpec, argv=None) -> int:
    """The study's command line: parses ``argv`` (``sys.argv[1:]`` when None)
    into a config, runs every phase into a run folder and returns the exit
    status; bad input is one line on stderr and status 2."""
    return cli.cli(lambda a: main(spec, a), argv)


def main(spec: StudySpec, argv=None) -> int:
    config, options = cli.parse(spec, argv)
    if options.print_config:
        cli.print_config(config)
        return 0
    started = {}
    try:
        return _run(spec, config, options, started)
    except KeyboardInterrupt:
        if "run_dir" not in started:
            print("\ninterrupted before the run folder was made", file=sys.stderr)
            return 130
        command = f"{spec.command} --resume {shlex.quote(str(started['run_dir']))}"
        print(f"\ninterrupted; go on with:\n  {command}", file=sys.stderr, flush=True)
        return 130
    except (checkpoint.CheckpointError, run_dir.RunDirError) as err:
        prefix = "--resume: " if options.resume is not None else ""
        raise UsageError(f"{prefix}{err}") from err


def _run(spec: StudySpec, config: StudyConfig, options: Options, started: dict) -> int:
    try:
        sharding.use_cpu_devices(config.run.cpu_devices)
    except ValueError as err:
        raise UsageError(str(err)) from err
    padded = sharding.padded_count(config.run.seeds)
    if padded != config.run.seeds:
        say(
            f"{config.run.seeds} seeds over {jax.device_count()} devices: computing "
            f"{padded - config.run.seeds} padding seeds, left out of every output"
        )
    envs = spec.make_envs(config)
    learner = None
    if options.resume is not None:
        path = options.resume.absolute()
        say(f"resuming run folder: {path}")
        results = run_dir.read_results(path)
    else:
        results = {
            "complete": False,
            "config": config.to_dict(),
            "task_title": spec.reward_title(config),
            "task_has_goal": spec.task_has_goal,
            "reference": spec.reference,
            "wall_time_s": {},
            "curves": {},
        }
        if config.run.safety_checkpoint is not None:
            learner = load_lss(config.run.safety_checkpoint, spec, config, "--safety-checkpoint")
            results["safety_checkpoint"] = config.run.safety_checkpoint
            results["supervisor_diverged"] = _nonfinite_seeds(learner.critic)
        path = run_dir.start(options.out, config, results)
        say(f"run folder: {path}")
    started["run_dir"] = path
    t_start = time.perf_counter()

    def checkpoints(key):
        return checkpoint.ChunkCheckpoints(
            path / "progress" / key,
            every_steps=config.checkpoint_every,
            keep=config.run.keep_checkpoints,
        )

    runs = config.phases_to_run
    if learner is None and "lss" in results:
        learner = load_lss(path, spec, config, "--resume")
    elif learner is None and config.run.safety_checkpoint is not None:
        learner = load_lss(config.run.safety_checkpoint, spec, config, "--safety-checkpoint")
    elif learner is None and "lss" in runs:
        learner = _lss_phase(spec, config, envs, path, results, checkpoints("lss"), options)
    _release_memory()
    _task_phase(spec, config, envs, path, results, "tlss", checkpoints, options, learner)
    # SAC-PA needs nothing of LSS: its learner goes before SAC-PA's state comes.
    del learner
    _release_memory()
    _task_phase(spec, config, envs, path, results, "sacpa", checkpoints, options)
    # A resumed run's total counts only the session that finished it.
    results["wall_time_s"]["total"] = time.perf_counter() - t_start
    results["resumed"] = options.resume is not None
    results["devices"] = [str(d) for d in jax.devices()]
    results["complete"] = True
    if sharding.is_primary():
        shutil.rmtree(path / "progress", ignore_errors=True)
        (path / "table.md").write_text(report.table(results))
        plots.draw_run(path)
    run_dir.write_json(path / run_dir.RESULTS_FILE, results)
    say(report.table(results))
    say(f"results saved in {path}")
    return 0


def load_lss(path, spec: StudySpec, config: StudyConfig, flag: str):
    """The LSS learner of a checkpoint or run folder, checked against this run."""
    path = checkpoint_path(Path(path))
    try:
        meta = checkpoint.read_meta(path, verify=False)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"{flag}: {err}") from err
    if meta["env"] != spec.env_name:
        raise UsageError(
            f"{flag} {str(path)!r} is for env {meta['env']!r}; this study needs {spec.env_name!r}"
        )
    if meta["seeds"] != config.run.seeds:
        raise UsageError(
            f"{flag} {str(path)!r} has {meta['seeds']} seeds; --seeds is {config.run.seeds}"
        )
    hidden = list(meta["config"]["hidden"])
    if hidden != list(config.tlss.hidden):
        raise UsageError(
            f"{flag} {str(path)!r} has hidden sizes {hidden}; this run needs "
            f"{list(config.tlss.hidden)}"
        )
    try:
        return load_learner(path).learner
    except checkpoint.CheckpointError as err:
        raise UsageError(f"{flag}: {err}") from err


def _nonfinite_seeds(tree) -> list[bool]:
    leaves = jax.tree.leaves(sharding.to_host(tree))
    flat = [x.reshape(x.shape[0], -1) for x in leaves]
    return (~np.concatenate([np.isfinite(x) for x in flat], axis=1).all(axis=1)).tolist()


def _save(path: Path, key: str, run: PhaseRun, config: StudyConfig) -> None:
    target = path / "checkpoints" / key
    # Only a run killed after this save and before its results were written
    # leaves one behind; the resumed phase rewrites it identically.
    if sharding.is_primary():
        shutil.rmtree(target, ignore_errors=True)
    sharding.barrier(f"cleared {target}")
    checkpoint.save_learner(
        target,
        run.learner,
        cfg=config.phase(key),
        env_name=config.env,
        extra={"preset": config.preset, "task": dataclasses.asdict(config.task)},
    )


def _finish_phase(path: Path, results: dict, key: str, run: PhaseRun, arrays: dict) -> None:
    """Records a finished phase, its metrics.npz arrays first; from then on a
    resume skips it. Then draws the figures so far."""
    metrics_file.write_phase(path, key, arrays)
    results[key], results["curves"][key] = run.results, run.curves
    results["wall_time_s"][key] = run.wall_s
    diverged = [i for i, d in enumerate(run.results["diverged"]) if d]
    if diverged:
        say(
            f"{PHASE_LABELS[key]}: seeds {diverged} diverged (non-finite parameters, Q values or "
            "penalty); they are left out of the means"
        )
    results["diverged_seeds"] = {k: v for k, v in report.excluded_seeds(results).items() if v}
    run_dir.write_json(path / run_dir.RESULTS_FILE, results)
    if sharding.is_primary():
        shutil.rmtree(path / "progress" / key, ignore_errors=True)
        plots.draw_run(path)


def _live_log(path: Path, key: str, config: StudyConfig, checkpoints) -> LiveLog:
    return LiveLog(
        path, key, tensorboard=config.run.tensorboard, first_step=checkpoints.latest_step() or 0
    )


def _lss_phase(spec, config: StudyConfig, envs: StudyEnvs, path, results, checkpoints, options):
    truth = spec.ground_truth() if spec.ground_truth is not None else None
    with _live_log(path, "lss", config, checkpoints) as log:
        run = train_lss(
            config.lss,
            envs.safety,
            phase_keys(config.run.base_seed, PHASES.index("lss"), config.run.seeds),
            hp=config.hparams("lss"),
            eval_env=envs.lss_eval,
            eval_every=config.eval.eval_every,
            eval_steps=config.eval.eval_steps,
            extra_eval_envs=envs.lss_eval_extra,
            truth=truth,
            progress=options.progress,
            checkpoints=checkpoints,
            on_log=log,
        )
    _save(path, "lss", run, config)
    arrays = dict(run.arrays)
    if spec.lss_arrays is not None:
        arrays |= spec.lss_arrays(run.learner.critic, config)
    _finish_phase(path, results, "lss", run, arrays)
    return run.learner


def _task_phase(spec, config: StudyConfig, envs: StudyEnvs, path, results, key, checkpoints,
                options, learner=None):  # fmt: skip
    """Trains TL-SS (from the LSS ``learner``) or SAC-PA, unless it is done or not asked for."""
    if key in results or key not in config.phases_to_run:
        return
    starts = dict(learner=learner, supervisor=learner.critic) if key == "tlss" else {}
    phase_checkpoints = checkpoints(key)
    with _live_log(path, key, config, phase_checkpoints) as log:
        run = train_task(
            config.phase(key),
            envs.task,
            phase_keys(config.run.base_seed, PHASES.index(key), config.run.seeds),
            hp=config.hparams(key),
            eval_env=envs.task if envs.test is None else envs.test,
            eval_every=config.eval.eval_every,
            test_len=config.eval.test_len,
            start_env=envs.start,
            progress=options.progress,
            checkpoints=phase_checkpoints,
            on_log=log,
            desc=f"{PHASE_LABELS[key]} ",
            **starts,
        )
    _save(path, key, run, config)
    _finish_phase(path, results, key, run, run.arrays)


def _release_memory() -> None:
    """Hands a finished phase's freed heap back to the OS. glibc keeps it
    otherwise, and each phase's peak then stacks on the last one's."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
