"""A study end to end: LSS (unless a safety checkpoint is given), then TL-SS
and SAC-PA, into a run folder, resumable after an interruption.

A study is a ``StudySpec`` (the built-in ones are in ``safevf_jax.studies``):
its presets, its task settings and how to build its envs;
``run_study(spec, argv)`` is its command line (``experiments.ENV``).
"""

from __future__ import annotations

import dataclasses
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from safevf_jax import checkpoint, loading, provenance, sac, sharding
from safevf_jax.config import TrainConfig
from safevf_jax.study import cli, metrics_file, plots, report, run_dir
from safevf_jax.study.cli import Options, UsageError
from safevf_jax.study.config import PHASE_LABELS, PHASES, StudyConfig, start_mismatch
from safevf_jax.study.live_log import LiveLog
from safevf_jax.study.memory import release_freed_memory
from safevf_jax.study.phases import GroundTruth, PhaseRun, phase_keys, train_lss, train_task
from safevf_jax.study.records import record_of
from safevf_jax.supervisor import Supervisor
from safevf_jax.trees import all_finite
from safevf_jax.truth.bracket import Bracket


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
    # Q_V to score Q̂_V against, for a config; None: the study has none.
    ground_truth: Callable[[StudyConfig], GroundTruth] | None = None
    # The certified bracket's labelled sample for a config (None: none).
    bracket: Callable[[StudyConfig], Bracket | None] | None = None
    # Whether the task has an episode-ending goal (goal_fraction.png).
    task_has_goal: bool = False
    # Arrays for metrics.npz made from every seed's trained LSS critic (Q̂_V maps).
    lss_arrays: Callable[[object, StudyConfig], dict] | None = None
    # The paper's and the original code's figures for table.md, keyed "phase/figure".
    reference: dict = dataclasses.field(default_factory=dict)
    # The targets its docs judge a run on (``targets.Target``), for a rerun's verdicts.
    targets: tuple = ()
    module: str | None = None

    @property
    def command(self) -> str:
        return f"python -m {self.module or 'experiments.' + self.env_name}"


def say(text: str) -> None:
    """Prints on the primary process only, so a multi-host run reports once."""
    if sharding.is_primary():
        print(text, flush=True)


@dataclasses.dataclass(frozen=True)
class RunFolder:
    """A run folder to go on in: its path, what its ``results.json`` holds
    beside the phases (``header``), and the phases it has finished, as records
    (without their learners, which are in its checkpoints)."""

    path: Path
    header: dict
    done: dict


def run_study(spec: StudySpec, argv=None) -> int:
    """The study's command line: parses ``argv`` (``sys.argv[1:]`` when None)
    into a config, runs every phase into a run folder and returns the exit
    status. Bad input is one line on stderr and status 2; an interruption is
    status 130, with the command that goes on."""
    joined = sharding.initialize_distributed()
    folder, prefix = None, ""
    try:
        config, options = cli.parse(spec, argv)
        if options.print_config:
            cli.print_config(config)
            return 0
        prefix = "--resume: " if options.resume is not None else ""
        folder, lss = _open(spec, config, options)
        _run(spec, config, options, folder, lss)
        return 0
    except KeyboardInterrupt:
        if folder is None:
            print("\ninterrupted before the run folder was made", file=sys.stderr)
        else:
            command = f"{spec.command} --resume {shlex.quote(str(folder.path))}"
            print(f"\ninterrupted; go on with:\n  {command}", file=sys.stderr, flush=True)
        return 130
    except (checkpoint.CheckpointError, run_dir.RunDirError) as err:
        return cli.failed(UsageError(f"{prefix}{err}"), joined)
    except Exception as err:
        return cli.failed(err, joined)


def _open(spec: StudySpec, config: StudyConfig, options: Options):
    """The devices set, then the run folder: a new one, or the one to resume.
    Returns it and, for a run from ``--safety-checkpoint``, that LSS learner."""
    try:
        sharding.use_cpu_devices(config.run.cpu_devices)
    except ValueError as err:
        raise UsageError(str(err)) from err
    # The envs are built once jax has its devices, and before any run folder exists.
    cli.check_envs(spec, config)
    padded = sharding.padded_count(config.run.seeds)
    if padded != config.run.seeds:
        say(
            f"{config.run.seeds} seeds over {jax.device_count()} devices: computing "
            f"{padded - config.run.seeds} padding seeds, left out of every output"
        )
    if options.resume is not None:
        path = options.resume.absolute()
        say(f"resuming run folder: {path}")
        folder = _resumed(path)
        # The start's provenance stays; the latest resume's goes beside it.
        folder.header["resumed_provenance"] = provenance.record()
        return folder, None
    header = {
        "config": config.to_dict(),
        "task_title": spec.reward_title(config),
        "task_has_goal": spec.task_has_goal,
        "reference": spec.reference,
        "provenance": provenance.record(),
    }
    lss = None
    if config.run.safety_checkpoint is not None:
        lss = load_lss(config.run.safety_checkpoint, spec, config, "--safety-checkpoint")
        header["safety_checkpoint"] = config.run.safety_checkpoint
        finite = jax.vmap(all_finite)(sharding.to_host(lss.learner.critic))
        header["supervisor_diverged"] = (~np.asarray(finite)).tolist()
    path = run_dir.start(options.out, config, _results(header, {}))
    say(f"run folder: {path}")
    return RunFolder(path, header, {}), lss


def _resumed(path: Path) -> RunFolder:
    """The run folder ``path`` as ``results.json`` and ``metrics.npz`` left it."""
    results = run_dir.read_results(path)
    arrays = metrics_file.read(path)
    done = {
        key: PhaseRun(
            learner=None,
            results=record_of(results, key),
            curves=results["curves"][key],
            wall_s=results["wall_time_s"][key],
            arrays=metrics_file.phase(arrays, key),
        )
        for key in PHASES
        if key in results
    }
    header = {k: v for k, v in results.items() if k not in (*PHASES, *RESULTS_FROM_RECORDS)}
    return RunFolder(path, header, done)


# What ``_results`` makes from the phase records, beside each phase's own entry.
RESULTS_FROM_RECORDS = ("complete", "wall_time_s", "curves", "diverged_seeds")


def _results(header: dict, records: dict, finish: dict | None = None) -> dict:
    """``results.json``: the header, every finished phase's results and curves,
    their wall times and the seeds left out of the means; with ``finish``
    (``total_s``, ``resumed``, ``devices``), the run is complete."""
    results = {"complete": finish is not None, **header}
    results |= {key: run.results.to_json() for key, run in records.items()}
    results["wall_time_s"] = {key: run.wall_s for key, run in records.items()}
    results["curves"] = {key: run.curves for key, run in records.items()}
    results["diverged_seeds"] = {k: v for k, v in report.excluded_seeds(results).items() if v}
    if finish is not None:
        results["wall_time_s"]["total"] = finish["total_s"]
        results |= {"resumed": finish["resumed"], "devices": finish["devices"]}
    return results


def _write(path: Path, header: dict, records: dict, finish: dict | None = None) -> dict:
    """Every output of the run so far, from the phase records, in one place:
    ``metrics.npz``, ``results.json`` and the figures; a complete run also
    gets ``table.md`` and loses its ``progress/`` folder. Returns the results."""
    results = _results(header, records, finish)
    if sharding.is_primary():
        metrics_file.write(path, {key: run.arrays for key, run in records.items()})
    run_dir.write_json(path / run_dir.RESULTS_FILE, results)
    if sharding.is_primary():
        for key in records:
            shutil.rmtree(path / "progress" / key, ignore_errors=True)
        if finish is not None:
            shutil.rmtree(path / "progress", ignore_errors=True)
            (path / "table.md").write_text(report.table(results))
        plots.draw_run(path)
    return results


@dataclasses.dataclass(frozen=True)
class _Phases:
    """What every phase of one run trains with: the study, its config and
    envs, the run folder and the command's options."""

    spec: StudySpec
    config: StudyConfig
    envs: StudyEnvs
    path: Path
    options: Options

    def _keys(self, key: str):
        return phase_keys(self.config.run.base_seed, PHASES.index(key), self.config.run.seeds)

    def _progress(self, key: str):
        """The phase's chunk checkpoints and live log (from where they left off)."""
        config = self.config
        checkpoints = checkpoint.ChunkCheckpoints(
            self.path / "progress" / key,
            every_steps=config.checkpoint_every,
            keep=config.run.keep_checkpoints,
        )
        first_step = checkpoints.latest_step() or 0
        log = LiveLog(self.path, key, tensorboard=config.run.tensorboard, first_step=first_step)
        return checkpoints, log

    def lss(self, bracket: Bracket | None = None) -> PhaseRun:
        """LSS, its Q̂_V scored on the ground truth and on ``bracket``."""
        spec, config, envs = self.spec, self.config, self.envs
        truth = spec.ground_truth(config) if spec.ground_truth is not None else None
        checkpoints, log = self._progress("lss")
        with log:
            run = train_lss(
                config.lss,
                envs.safety,
                self._keys("lss"),
                hp=config.hparams("lss"),
                eval_env=envs.lss_eval,
                eval_every=config.eval.eval_every,
                eval_steps=config.eval.eval_steps,
                extra_eval_envs=envs.lss_eval_extra,
                truth=truth,
                bracket=bracket,
                progress=self.options.progress,
                checkpoints=checkpoints,
                on_log=log,
            )
        if spec.lss_arrays is None:
            return run
        arrays = run.arrays | spec.lss_arrays(run.learner.critic, config)
        return dataclasses.replace(run, arrays=arrays)

    def task(self, key: str, lss: LSSRun | None = None) -> PhaseRun:
        """TL-SS from ``lss`` (its networks, and the supervisor they are), or
        SAC-PA from scratch."""
        config, envs = self.config, self.envs
        starts = {}
        if lss is not None:
            sizes = envs.task.observation_size, envs.task.action_size
            starts = dict(learner=lss.learner, supervisor=Supervisor.of(*lss, *sizes))
        checkpoints, log = self._progress(key)
        with log:
            return train_task(
                config.phase(key),
                envs.task,
                self._keys(key),
                hp=config.hparams(key),
                eval_env=envs.task if envs.test is None else envs.test,
                eval_every=config.eval.eval_every,
                test_len=config.eval.test_len,
                start_env=envs.start,
                progress=self.options.progress,
                checkpoints=checkpoints,
                on_log=log,
                desc=f"{PHASE_LABELS[key]} ",
                **starts,
            )


def _run(spec: StudySpec, config: StudyConfig, options: Options, folder: RunFolder, lss):
    """Trains every phase still to do, writing the outputs after each."""
    phases = _Phases(spec, config, spec.make_envs(config), folder.path, options)
    records, runs = dict(folder.done), config.phases_to_run
    header = dict(folder.header)
    t_start = time.perf_counter()

    def finished(key: str, run: PhaseRun) -> dict:
        _save(folder.path, key, run, config)
        diverged = [i for i, d in enumerate(run.results.diverged) if d]
        if diverged:
            say(
                f"{PHASE_LABELS[key]}: seeds {diverged} diverged (non-finite parameters, Q "
                "values or penalty); they are left out of the means"
            )
        done = {**records, key: dataclasses.replace(run, learner=None)}
        _write(folder.path, header, done)
        return done

    if "lss" in runs and "lss" not in records:
        bracket = spec.bracket(config) if spec.bracket is not None else None
        if bracket is not None:
            header["bracket"] = bracket.about()
        run = phases.lss(bracket)
        records, lss = finished("lss", run), LSSRun(run.learner, config.lss)
    if "tlss" in runs and "tlss" not in records:
        if lss is None:
            resumed = "lss" in records
            source = folder.path if resumed else config.run.safety_checkpoint
            lss = load_lss(source, spec, config, "--resume" if resumed else "--safety-checkpoint")
        release_freed_memory()
        records = finished("tlss", phases.task("tlss", lss))
    # SAC-PA needs nothing of LSS: its networks go before SAC-PA's state comes.
    lss = None
    release_freed_memory()
    if "sacpa" in runs and "sacpa" not in records:
        records = finished("sacpa", phases.task("sacpa"))
    # A resumed run's total counts only the session that finished it.
    finish = {
        "total_s": time.perf_counter() - t_start,
        "resumed": options.resume is not None,
        "devices": [str(d) for d in jax.devices()],
    }
    results = _write(folder.path, header, records, finish)
    say(report.table(results))
    say(f"results saved in {folder.path}")


class LSSRun(NamedTuple):
    """A trained LSS: its learner, every seed's networks, and its config."""

    learner: sac.Learner
    cfg: TrainConfig


def load_lss(path, spec: StudySpec, config: StudyConfig, flag: str) -> LSSRun:
    """The LSS of a checkpoint or run folder, checked against this run."""
    path = loading.checkpoint_path(Path(path))
    try:
        meta = checkpoint.read_meta(path)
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
    lss = TrainConfig.from_dict(meta["config"])
    mismatch = start_mismatch(lss, config.tlss)
    if mismatch is not None:
        raise UsageError(f"{flag} {str(path)!r} cannot be this run's supervisor: {mismatch}")
    try:
        return LSSRun(loading.load_checkpoint(path, meta).learner, lss)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"{flag}: {err}") from err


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
