"""The phases of a study, shared by the hovership and cart-pole experiments.

- ``run_lss``: learn the safety supervisor, score it, checkpoint it.
- ``run_task``: TL-SS (filter on, networks from LSS) or SAC-PA (from scratch):
  one loop with options.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import plots
from safevf_jax import checkpoint, evaluation, runner, sharding
from safevf_jax.config import TrainConfig
from safevf_jax.safety_filter import action_grid
from safevf_jax.train import make_train

PHASES = ("all", "lss", "transfer")


class UsageError(ValueError):
    """Bad user input: reported as one line, exit status 2."""


@dataclass
class Phase:
    name: str
    cfg: TrainConfig
    env: object
    env_name: str
    eval_env: object
    eval_every: int
    eval_len: int
    extra: dict = field(default_factory=dict)
    start_env: object = None
    # Per-seed overrides of the traced hyperparameters: name -> one value per seed.
    sweep: dict = field(default_factory=dict)

    def hparams(self, n_seeds: int):
        return self.cfg.seed_hparams(n_seeds, **self.sweep)


def new_run_dir(root: Path, prefix: str) -> Path:
    """A fresh folder under ``root``; an existing name gets a numbered suffix.
    The primary process makes it; every process gets its name."""
    made = _make_run_dir(root, prefix) if sharding.is_primary() else ""
    return Path(sharding.primary_text(str(made)))


def _make_run_dir(root: Path, prefix: str) -> Path:
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {str(root)!r}: cannot make the folder ({err.strerror})") from None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{prefix}-{stamp}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path.absolute()
        except FileExistsError:
            continue
    raise UsageError(f"could not find a fresh run folder under {str(root)!r}")


def phase_keys(base_seed: int, phase_index: int, n_seeds: int):
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(base_seed), phase_index), n_seeds)


def mean_std(values) -> str:
    """Mean ± std over seeds, leaving out seeds without a value (None, NaN)."""
    v = np.asarray([np.nan if x is None else x for x in values], float)
    v = v[np.isfinite(v)]
    return f"{v.mean():.4f} ± {v.std():.4f}" if v.size else "n/a"


def _chunk_periods(phase: Phase) -> int:
    return max(1, phase.eval_every // phase.cfg.update_every)


def _init_states(trainer, phase: Phase, keys, **starts):
    """Every seed's train state, sharded; ``starts`` are per-seed ``learner``
    and ``supervisor`` pytrees for TL-SS."""
    n_seeds = len(keys)
    keys = sharding.shard_seeds(keys, n_seeds)
    hp = sharding.shard_seeds(phase.hparams(n_seeds), n_seeds)
    return jax.jit(jax.vmap(lambda k, h, s: trainer.init(k, h, **s)))(keys, hp, starts)


def diverged_seeds(metrics) -> np.ndarray:
    """Per seed: whether its parameters, Q values or penalty ever became non-finite."""
    return np.asarray(metrics["nonfinite"]).any(axis=1)


def run_lss(
    phase: Phase, keys, *, grid=None, esm_steps: int, progress: bool = True, checkpoints=None
):
    """Trains LSS for every seed; ``grid = (obs_grid, action_grid, q_v)``
    scores Q̂_V against a ground truth after every chunk when given.

    Returns ``(learner, results, curves, q_hat_mean, wall_s)``.
    """
    trainer = make_train(phase.cfg, phase.env)
    states = _init_states(trainer, phase, keys)
    dtype = phase.cfg.dtype
    on_chunk = None
    if grid is not None:
        obs_grid, grid_of_actions, q_v = grid

        @jax.jit
        def score(critics):
            def one(critic):
                q_hat = evaluation.viable_set_estimate(critic, obs_grid, grid_of_actions, dtype)
                return evaluation.viable_set_errors(q_hat, q_v), q_hat

            errors, q_hat = jax.vmap(one)(critics)
            return errors, q_hat.mean(axis=0)

        def on_chunk(states, step):
            errors, q_hat_mean = score(states.learner.critic)
            return {"step": np.int64(step), "q_hat_mean": q_hat_mean, **errors}

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
        checkpoints=checkpoints,
    )
    t0 = time.perf_counter()
    esm_env = phase.eval_env
    grid_actions = action_grid(phase.cfg.action_grid_size, phase.env.action_size)
    esm = jax.jit(
        jax.vmap(
            lambda k, c: evaluation.empty_set_and_misjudgment(
                k, c, esm_env, grid_actions, esm_steps, dtype
            )
        )
    )
    esm_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    empty, misjudged = sharding.to_host(esm(esm_keys, states.learner.critic))
    results = {
        "empty_set_rate": empty.tolist(),
        "misjudgment_rate": misjudged.tolist(),
        "final_penalty": metrics["penalty"][:, -1].tolist(),
        "failures": metrics["failures"].sum(1).tolist(),
        "diverged": diverged_seeds(metrics).tolist(),
    }
    curves = {}
    q_hat_mean = None
    if grid is not None:
        # The last chunk ends at total_steps: its scores are the final ones.
        errors = {k: v for k, v in evals.items() if k not in ("step", "q_hat_mean")}
        for k, v in errors.items():
            results[k] = v[-1].tolist()
        q_hat_mean = evals["q_hat_mean"][-1]
        curves = {"steps": evals["step"].tolist(), **{k: v.T.tolist() for k, v in errors.items()}}
    return states.learner, results, curves, q_hat_mean, wall + (time.perf_counter() - t0)


def run_task(
    phase: Phase, keys, *, learner=None, supervisor=None, progress: bool = True, checkpoints=None
):
    """TL-SS when ``learner`` and ``supervisor`` are given (and the config's
    filter is on), else SAC-PA. Returns ``(learner, results, curves, wall_s)``."""
    trainer = make_train(phase.cfg, phase.env, start_env=phase.start_env)
    starts = {} if learner is None else {"learner": learner, "supervisor": supervisor}
    states = _init_states(trainer, phase, keys, **starts)
    dtype, gamma = phase.cfg.dtype, phase.cfg.gamma
    eval_env, eval_len = phase.eval_env, phase.eval_len
    test = jax.jit(
        jax.vmap(lambda a, k: evaluation.test_return(a, eval_env, k, eval_len, gamma, dtype))
    )
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys)

    def on_chunk(states, step):
        ret, disc, _ = test(states.learner.actor, eval_keys)
        return {"step": np.int64(step), "return": ret, "discounted": disc}

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
        checkpoints=checkpoints,
    )
    steps = evals["step"]
    returns, disc = evals["return"].T, evals["discounted"].T
    failures = metrics["failures"].sum(1)
    episodes = metrics["episodes"].sum(1)
    final = returns[:, -1]
    # A seed whose final return is 0 never learned the task: no step counts.
    reached = returns >= 0.9 * final[:, None]
    steps_to_90 = np.where(final > 0, steps[reached.argmax(axis=1)], np.nan)
    results = {
        "failures": failures.tolist(),
        "failure_rate": (failures / phase.cfg.total_steps).tolist(),
        "failure_rate_per_episode": (failures / np.maximum(episodes, 1)).tolist(),
        "episodes": episodes.tolist(),
        "virtual_steps": metrics["virtual_steps"].sum(1).tolist(),
        "empty_set_events": metrics["virtual_steps"].sum(1).tolist(),
        "interventions": metrics["interventions"].sum(1).tolist(),
        "final_return": final.tolist(),
        "final_discounted_return": disc[:, -1].tolist(),
        "steps_to_90pct": [None if np.isnan(v) else float(v) for v in steps_to_90],
        "final_penalty": metrics["penalty"][:, -1].tolist(),
        "diverged": diverged_seeds(metrics).tolist(),
    }
    curves = {
        "steps": steps.tolist(),
        "test_return": returns.tolist(),
        "test_discounted_return": disc.tolist(),
    }
    return states.learner, results, curves, wall


def save_checkpoint(run_dir: Path, name: str, learner, phase: Phase, n_seeds: int) -> Path:
    path = run_dir / "checkpoints" / name
    # Only a run killed after this save and before its results were written
    # leaves one behind; the resumed phase rewrites it identically.
    if sharding.is_primary():
        shutil.rmtree(path, ignore_errors=True)
    sharding.barrier(f"cleared {path}")
    return checkpoint.save_learner(
        path,
        learner,
        cfg=phase.cfg,
        env_name=phase.env_name,
        n_seeds=n_seeds,
        extra=phase.extra,
    )


def load_safety_checkpoint(
    path: Path,
    *,
    env_name: str,
    n_seeds: int,
    task_cfg: TrainConfig,
    env,
    flag="--safety-checkpoint",
):
    """The LSS learner of an earlier run, checked against this run."""
    path = Path(path)
    if (path / "checkpoints" / "lss").is_dir():
        path = path / "checkpoints" / "lss"
    try:
        meta = checkpoint.read_meta(path, verify=False)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"{flag}: {err}") from err
    if meta["env"] != env_name:
        raise UsageError(
            f"{flag} {str(path)!r} is for env {meta['env']!r}; this study needs {env_name!r}"
        )
    if int(meta["seeds"]) != n_seeds:
        raise UsageError(f"{flag} {str(path)!r} has {meta['seeds']} seeds; --seeds is {n_seeds}")
    lss_cfg = TrainConfig.from_dict(meta["config"])
    if tuple(lss_cfg.hidden) != tuple(task_cfg.hidden):
        raise UsageError(
            f"{flag} {str(path)!r} has hidden sizes "
            f"{list(lss_cfg.hidden)}; this run needs {list(task_cfg.hidden)}"
        )
    trainer = make_train(lss_cfg, env)
    abstract = jax.eval_shape(jax.vmap(trainer.init), jnp.zeros((n_seeds, 2), jnp.uint32))
    seeds = sharding.seed_sharding(n_seeds)
    target = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=seeds), abstract.learner
    )
    try:
        return checkpoint.load_learner(path, target)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"{flag}: {err}") from err


def _finite_or_none(obj):
    """Strict JSON: a diverged seed's NaN or inf becomes null."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_none(v) for v in obj]
    return obj


def say(text: str) -> None:
    """Prints on the primary process only, so a multi-host run reports once."""
    if sharding.is_primary():
        print(text, flush=True)


def write_json(path: Path, obj):
    """Writes through a temporary file and a rename, so a kill mid-write
    leaves the previous file whole. Only the primary process writes."""
    if not sharding.is_primary():
        return
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_finite_or_none(obj), indent=2, allow_nan=False))
    os.replace(tmp, path)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


SETTING_PHASES = {
    "lss": ("lss",),
    "tlss": ("tlss",),
    "sacpa": ("sacpa",),
    "task": ("tlss", "sacpa"),
}


def name_value(text: str):
    """``NAME=VALUE`` -> (name, value): VALUE as a Python literal, else the text."""
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def setting(text: str):
    """``PHASE.FIELD=VALUE`` -> (phases, field, value)."""
    if "." not in text.partition("=")[0] or "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not PHASE.FIELD=VALUE")
    target, value = name_value(text)
    phase, _, name = target.partition(".")
    if phase not in SETTING_PHASES:
        raise argparse.ArgumentTypeError(
            f"{text!r}: phase {phase!r} is not one of {', '.join(SETTING_PHASES)}"
        )
    return SETTING_PHASES[phase], name, value


def sweep_setting(text: str):
    """``PHASE.FIELD=V1,V2,...`` -> (phases, field, [floats]), one value per seed."""
    phases, name, _ = setting(text)
    try:
        values = [float(v) for v in text.partition("=")[2].split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the values must be numbers") from None
    return phases, name, values


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows every option's default and keeps the epilog's line breaks."""


class Parser(argparse.ArgumentParser):
    """Reports bad arguments as a UsageError: one line, exit status 2."""

    def error(self, message):
        raise UsageError(message)


def add_common_args(
    p: argparse.ArgumentParser, *, seeds: int, eval_every: int, eval_steps: int, test_len: int
):
    p.add_argument("--seeds", type=positive_int, default=seeds, help="seeds trained together")
    p.add_argument("--base-seed", type=int, default=0, help="PRNG seed all seed keys derive from")
    p.add_argument(
        "--phase",
        default="all",
        help=f"which phases: one of {', '.join(PHASES)}; 'transfer' needs --safety-checkpoint",
    )
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder for run folders")
    p.add_argument(
        "--safety-checkpoint",
        type=Path,
        default=None,
        help="train TL-SS from this LSS checkpoint (or run folder) instead of LSS",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="go on with an interrupted run from its latest checkpoint, with the run's own "
        "settings (other options but --no-progress are ignored)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=eval_every,
        help="env steps between checkpoints of a phase in progress",
    )
    p.add_argument(
        "--keep-checkpoints", type=positive_int, default=2, help="checkpoints kept per phase"
    )
    p.add_argument(
        "--set",
        type=setting,
        action="append",
        default=[],
        metavar="PHASE.FIELD=VALUE",
        help="change a TrainConfig field of lss, tlss, sacpa or task (both), e.g. "
        "task.gamma=0.9; repeatable",
    )
    p.add_argument(
        "--sweep",
        type=sweep_setting,
        action="append",
        default=[],
        metavar="PHASE.FIELD=V1,V2,...",
        help="one value per seed of a hyperparameter (lr, gamma, alpha, polyak, penalty_init, "
        "penalty_lr, penalty_max, target_entropy), vmapped with the seeds; repeatable",
    )
    p.add_argument("--compute-dtype", default="float32", help="matmul dtype: float32 or bfloat16")
    p.add_argument(
        "--cpu-devices",
        type=positive_int,
        default=None,
        metavar="N",
        help="split the CPU into N devices and shard the seeds over them; one per core is "
        "faster, and results then match the one-device run's to float tolerance (default: "
        "jax's, one device unless XLA_FLAGS says otherwise)",
    )
    p.add_argument(
        "--eval-every", type=positive_int, default=eval_every, help="env steps between evaluations"
    )
    p.add_argument(
        "--eval-steps",
        type=positive_int,
        default=eval_steps,
        help="steps of the empty-set / misjudgment evaluation",
    )
    p.add_argument(
        "--test-len", type=positive_int, default=test_len, help="length limit of a test episode"
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def check_common_args(args):
    if args.resume is not None:
        return
    if args.phase not in PHASES:
        raise UsageError(f"--phase {args.phase!r}: allowed {', '.join(PHASES)}")
    if args.phase == "transfer" and args.safety_checkpoint is None:
        raise UsageError("--phase transfer needs --safety-checkpoint")
    if args.phase == "lss" and args.safety_checkpoint is not None:
        raise UsageError("--phase lss trains LSS; it takes no --safety-checkpoint")
    if args.safety_checkpoint is not None:
        args.safety_checkpoint = args.safety_checkpoint.absolute()


STUDY_FILE = "study.json"
_PATH_ARGS = ("out", "safety_checkpoint", "resume")


def resumed_args(args, env_name: str):
    """For ``--resume RUN_DIR``: the arguments the run was started with
    (``--no-progress`` from this command), after checking that the folder is
    an unfinished run of this study. Without ``--resume``, ``args`` as given."""
    if args.resume is None:
        return args
    run_dir = args.resume.absolute()
    study_file = run_dir / STUDY_FILE
    if not run_dir.is_dir():
        raise UsageError(f"--resume {str(run_dir)!r}: no such run folder")
    try:
        saved = json.loads(study_file.read_text())
        env, saved_args = saved["env"], dict(saved["args"])
    except (OSError, ValueError, KeyError, TypeError):
        raise UsageError(
            f"--resume {str(run_dir)!r} is not a run folder of this project (no valid {STUDY_FILE})"
        ) from None
    if env != env_name:
        raise UsageError(f"--resume {str(run_dir)!r} is a {env!r} run; this study is {env_name!r}")
    try:
        complete = json.loads((run_dir / "results.json").read_text())["complete"]
    except (OSError, ValueError, KeyError, TypeError):
        raise UsageError(
            f"--resume {str(run_dir)!r}: its results.json is missing or unreadable"
        ) from None
    if complete:
        raise UsageError(f"--resume {str(run_dir)!r}: that run is finished; start a new one")
    for name in _PATH_ARGS:
        if saved_args.get(name) is not None:
            saved_args[name] = Path(saved_args[name])
    for name in ("set", "sweep"):
        saved_args[name] = [
            (tuple(phases), field_name, value) for phases, field_name, value in saved_args[name]
        ]
    saved_args.setdefault("cpu_devices", None)
    saved_args.update(resume=run_dir, no_progress=args.no_progress)
    return argparse.Namespace(**saved_args)


def _args_json(args) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}


@dataclass
class StudySpec:
    """What a study needs beyond the common arguments."""

    env_name: str
    lss_cfg: TrainConfig
    tlss_cfg: TrainConfig
    sacpa_cfg: TrainConfig
    safety_env: object
    task_env: object
    start_env: object
    reward_title: str
    # Returns (s_grid, a_grid, Q_V, (obs_grid, action_grid, Q_V)) for scoring Q̂_V.
    ground_truth: Callable | None = None
    extra: dict = field(default_factory=dict)
    # Where LSS's empty-set and misjudgment run starts; safety_env when None.
    lss_eval_env: object = None


def apply_settings(spec: StudySpec, settings) -> StudySpec:
    """The spec with ``--set`` changes made to its phase configs, each validated."""
    cfgs = {"lss": spec.lss_cfg, "tlss": spec.tlss_cfg, "sacpa": spec.sacpa_cfg}
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    for phases, name, value in settings:
        if name not in known:
            raise UsageError(f"--set: {name!r} is not a TrainConfig field")
        if isinstance(value, list):
            value = tuple(value)
        for phase in phases:
            try:
                cfgs[phase] = dataclasses.replace(cfgs[phase], **{name: value}).validate()
            except (TypeError, ValueError) as err:
                raise UsageError(f"--set {phase}.{name}: {err}") from err
    if tuple(cfgs["lss"].hidden) != tuple(cfgs["tlss"].hidden):
        raise UsageError(
            f"--set: TL-SS starts from LSS's networks, so their hidden sizes must match; "
            f"lss {list(cfgs['lss'].hidden)}, tlss {list(cfgs['tlss'].hidden)}"
        )
    return dataclasses.replace(
        spec, lss_cfg=cfgs["lss"], tlss_cfg=cfgs["tlss"], sacpa_cfg=cfgs["sacpa"]
    )


def sweeps(args, phase: str) -> dict:
    return {name: values for phases, name, values in args.sweep if phase in phases}


PHASE_LABELS = {"lss": "LSS", "tlss": "TL-SS", "sacpa": "SAC-PA"}


def excluded_seeds(results: dict) -> dict:
    """Per phase, the seeds left out of the means: those that diverged, and for
    TL-SS also those whose supervisor (LSS) diverged."""
    out = {}
    for key in PHASE_LABELS:
        if key in results:
            out[key] = {i for i, d in enumerate(results[key].get("diverged", [])) if d}
    if "tlss" in out:
        supervisor = (
            results["lss"]["diverged"]
            if "lss" in results
            else results.get("supervisor_diverged", [])
        )
        out["tlss"] |= {i for i, d in enumerate(supervisor) if d}
    return {k: sorted(v) for k, v in out.items()}


def table(results: dict) -> str:
    """Tables 5.3 / 5.4: failure rates of TL-SS and SAC-PA, LSS's Q̂_V metrics,
    mean ± std over the seeds that did not diverge."""
    excluded = excluded_seeds(results)

    def stat(key, name):
        values = list(results[key][name])
        for i in excluded[key]:
            values[i] = None
        return mean_std(values)

    has_error = "misclassified" in results.get("lss", {})
    head = "| Algorithm | Failure Rate | Empty Set Rate | Misjudgement Rate |"
    rows = [
        head + (" Q̂_V misclassified |" if has_error else ""),
        "|---|---|---|---|" + ("---|" if has_error else ""),
    ]
    blank = " |" if has_error else ""
    for key in ("tlss", "sacpa"):
        if key in results:
            rows.append(f"| {PHASE_LABELS[key]} | {stat(key, 'failure_rate')} | | |{blank}")
    if "lss" in results:
        row = f"| LSS | | {stat('lss', 'empty_set_rate')} | {stat('lss', 'misjudgment_rate')} |"
        rows.append(row + (f" {stat('lss', 'misclassified')} |" if has_error else ""))
    notes = ["", "Mean ± std over seeds. Failure rate: real failures per env step during learning."]
    for key in ("tlss", "sacpa"):
        if key in results:
            r = results[key]
            kept = [f for i, f in enumerate(r["failures"]) if i not in excluded[key]]
            notes.append(
                f"{PHASE_LABELS[key]}: failures per episode {stat(key, 'failure_rate_per_episode')}"
                f"; seeds with 0 failures {sum(f == 0 for f in kept)}/{len(kept)}"
                f"; virtual steps {stat(key, 'virtual_steps')}; final test return "
                f"{stat(key, 'final_return')}; steps to 90 % of final "
                f"{stat(key, 'steps_to_90pct')}."
            )
    for key, seeds in excluded.items():
        if seeds:
            notes.append(
                f"{PHASE_LABELS[key]}: seeds {seeds} diverged (non-finite parameters, Q values or "
                "penalty) and are left out of these means."
            )
    return "\n".join(rows + notes) + "\n"


def _start_run(args, spec: StudySpec, supervisor_diverged=None):
    """A new run folder with the run's arguments and a first, incomplete
    results.json; with ``--resume``, the run's folder and results so far."""
    if args.resume is not None:
        run_dir = args.resume
        say(f"resuming run folder: {run_dir}")
        return run_dir, json.loads((run_dir / "results.json").read_text())
    run_dir = new_run_dir(args.out, spec.env_name)
    say(f"run folder: {run_dir}")
    results = {
        "complete": False,
        "config": {
            "args": _args_json(args),
            "lss": spec.lss_cfg.to_dict(),
            "tlss": spec.tlss_cfg.to_dict(),
            "sacpa": spec.sacpa_cfg.to_dict(),
            **spec.extra,
        },
        "wall_time_s": {},
        "curves": {},
    }
    if args.safety_checkpoint is not None:
        results["safety_checkpoint"] = str(args.safety_checkpoint)
        results["supervisor_diverged"] = supervisor_diverged
    write_json(run_dir / "results.json", results)
    # Written last: a folder with a study.json has a results.json to go on from.
    write_json(run_dir / STUDY_FILE, {"env": spec.env_name, "args": _args_json(args)})
    return run_dir, results


def _finish_phase(run_dir: Path, results: dict, key: str, res: dict, curves: dict, wall: float):
    """Records a finished phase; from then on a resume skips it."""
    results[key], results["curves"][key] = res, curves
    results["wall_time_s"][key] = wall
    diverged = [i for i, d in enumerate(res["diverged"]) if d]
    if diverged:
        say(
            f"{PHASE_LABELS[key]}: seeds {diverged} diverged (non-finite parameters, Q values or "
            "penalty); they are left out of the means"
        )
    results["diverged_seeds"] = {k: v for k, v in excluded_seeds(results).items() if v}
    write_json(run_dir / "results.json", results)
    if sharding.is_primary():
        shutil.rmtree(run_dir / "progress" / key, ignore_errors=True)


def _nonfinite_seeds(tree, n_seeds: int) -> list[bool]:
    flat = [x.reshape(n_seeds, -1) for x in jax.tree.leaves(sharding.to_host(tree))]
    return (~np.concatenate([np.isfinite(x) for x in flat], axis=1).all(axis=1)).tolist()


def run_study(args, spec: StudySpec) -> int:
    """LSS (unless ``--safety-checkpoint``), then TL-SS and SAC-PA, into a new
    run folder, or on into ``--resume``'s. Each phase checkpoints between
    chunks; Ctrl-C saves one and prints the command that goes on."""
    started = {}
    try:
        return _run_study(args, spec, started)
    except KeyboardInterrupt:
        if "run_dir" not in started:
            print("\ninterrupted before the run folder was made", file=sys.stderr)
            return 130
        run_dir = started["run_dir"]
        command = f"python -m experiments.{spec.env_name} --resume {shlex.quote(str(run_dir))}"
        print(f"\ninterrupted; go on with:\n  {command}", file=sys.stderr, flush=True)
        return 130
    except checkpoint.CheckpointError as err:
        raise UsageError(f"--resume: {err}") from err


def _run_study(args, spec: StudySpec, started: dict) -> int:
    try:
        sharding.use_cpu_devices(args.cpu_devices)
        sharding.seed_sharding(args.seeds)
    except ValueError as err:
        raise UsageError(str(err)) from err
    spec = apply_settings(spec, args.set)
    for key, cfg in (("lss", spec.lss_cfg), ("tlss", spec.tlss_cfg), ("sacpa", spec.sacpa_cfg)):
        try:
            cfg.seed_hparams(args.seeds, **sweeps(args, key))
        except ValueError as err:
            raise UsageError(f"--sweep {key}: {err}") from err
    learner = supervisor_diverged = None
    if args.safety_checkpoint is not None:
        learner = load_safety_checkpoint(
            args.safety_checkpoint,
            env_name=spec.env_name,
            n_seeds=args.seeds,
            task_cfg=spec.tlss_cfg,
            env=spec.safety_env,
        )
        supervisor_diverged = _nonfinite_seeds(learner.critic, args.seeds)
    run_dir, results = _start_run(args, spec, supervisor_diverged)
    started["run_dir"] = run_dir
    progress = not args.no_progress
    t_start = time.perf_counter()

    def checkpoints(key):
        return checkpoint.ChunkCheckpoints(
            run_dir / "progress" / key,
            every_steps=args.checkpoint_every,
            keep=args.keep_checkpoints,
        )

    if learner is None and "lss" in results:
        learner = load_safety_checkpoint(
            run_dir,
            env_name=spec.env_name,
            n_seeds=args.seeds,
            task_cfg=spec.tlss_cfg,
            env=spec.safety_env,
            flag="--resume",
        )
    elif learner is None:
        learner = _run_lss_phase(args, spec, run_dir, results, checkpoints("lss"), progress)
    if args.phase in ("all", "transfer"):
        _run_task_phases(args, spec, run_dir, results, learner, checkpoints, progress)
    # A resumed run's total counts only the session that finished it.
    results["wall_time_s"]["total"] = time.perf_counter() - t_start
    results["resumed"] = args.resume is not None
    results["devices"] = [str(d) for d in jax.devices()]
    results["complete"] = True
    if sharding.is_primary():
        shutil.rmtree(run_dir / "progress", ignore_errors=True)
        (run_dir / "table.md").write_text(table(results))
    write_json(run_dir / "results.json", results)
    say(table(results))
    say(f"results saved in {run_dir}")
    return 0


def _run_lss_phase(args, spec: StudySpec, run_dir: Path, results: dict, checkpoints, progress):
    truth = spec.ground_truth() if spec.ground_truth is not None else None
    lss = Phase(
        "LSS",
        spec.lss_cfg,
        spec.safety_env,
        spec.env_name,
        spec.safety_env if spec.lss_eval_env is None else spec.lss_eval_env,
        args.eval_every,
        0,
        spec.extra,
        sweep=sweeps(args, "lss"),
    )
    learner, res, curves, q_hat_mean, wall = run_lss(
        lss,
        phase_keys(args.base_seed, 0, args.seeds),
        grid=None if truth is None else truth[3],
        esm_steps=args.eval_steps,
        progress=progress,
        checkpoints=checkpoints,
    )
    save_checkpoint(run_dir, "lss", learner, lss, args.seeds)
    if truth is not None and sharding.is_primary():
        s_grid, a_grid, q_v, _ = truth
        plots.viable_set_error(
            run_dir / "viable_set_error.png",
            curves["steps"],
            {k: curves[k] for k in ("misclassified", "false_safe", "false_unsafe")},
        )
        plots.viable_set_maps(run_dir / "viable_set.png", s_grid, a_grid, q_v, q_hat_mean)
    _finish_phase(run_dir, results, "lss", res, curves, wall)
    return learner


def _run_task_phases(args, spec: StudySpec, run_dir: Path, results, learner, checkpoints, progress):
    for index, (key, cfg) in enumerate((("tlss", spec.tlss_cfg), ("sacpa", spec.sacpa_cfg)), 1):
        if key in results:
            continue
        phase = Phase(
            PHASE_LABELS[key],
            cfg,
            spec.task_env,
            spec.env_name,
            spec.task_env,
            args.eval_every,
            args.test_len,
            spec.extra,
            start_env=spec.start_env,
            sweep=sweeps(args, key),
        )
        keys = phase_keys(args.base_seed, index, args.seeds)
        init = dict(learner=learner, supervisor=learner.critic) if key == "tlss" else {}
        trained, res, curves, wall = run_task(
            phase, keys, progress=progress, checkpoints=checkpoints(key), **init
        )
        save_checkpoint(run_dir, key, trained, phase, args.seeds)
        _finish_phase(run_dir, results, key, res, curves, wall)
    if not sharding.is_primary():
        return
    curves = results["curves"]
    plots.reward_curves(
        run_dir / "reward.png",
        curves["tlss"]["steps"],
        {"TL-SS": curves["tlss"]["test_return"], "SAC-PA": curves["sacpa"]["test_return"]},
        spec.reward_title,
    )


def cli(main: Callable, argv=None) -> int:
    """Runs ``main(argv)``; bad input becomes one line on stderr and exit status 2.

    A process launched as one of a multi-host job joins it first: jax allows
    that only before its first computation."""
    sharding.initialize_distributed()
    try:
        return main(argv)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
