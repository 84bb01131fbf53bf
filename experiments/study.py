"""The phases of a study, shared by the hovership and cart-pole experiments.

- ``run_lss``: learn the safety supervisor, score it, checkpoint it.
- ``run_task``: TL-SS (filter on, networks from LSS) or SAC-PA (from scratch):
  one loop with options.
"""

from __future__ import annotations

import argparse
import json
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


def new_run_dir(root: Path, prefix: str) -> Path:
    """A fresh folder under ``root``; an existing name gets a numbered suffix."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{prefix}-{stamp}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path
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


def run_lss(phase: Phase, keys, *, grid=None, esm_steps: int, progress: bool = True):
    """Trains LSS for every seed; ``grid = (obs_grid, action_grid, q_v)``
    scores Q̂_V against a ground truth after every chunk when given.

    Returns ``(learner, results, curves, wall_s)``.
    """
    trainer = make_train(phase.cfg, phase.env)
    keys = sharding.shard_seeds(keys, len(keys))
    states = jax.jit(jax.vmap(trainer.init))(keys)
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
            return (step, *jax.device_get(score(states.learner.critic)))

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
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
    empty, misjudged = jax.device_get(esm(esm_keys, states.learner.critic))
    results = {
        "empty_set_rate": empty.tolist(),
        "misjudgment_rate": misjudged.tolist(),
        "final_penalty": metrics["penalty"][:, -1].tolist(),
        "failures": metrics["failures"].sum(1).tolist(),
    }
    curves = {}
    q_hat_mean = None
    if grid is not None:
        # The last chunk ends at total_steps: its scores are the final ones.
        _, errors, q_hat_mean = evals[-1]
        for k, v in errors.items():
            results[k] = np.asarray(v).tolist()
        q_hat_mean = np.asarray(q_hat_mean)
        curves = {
            "steps": [s for s, _, _ in evals],
            **{k: np.stack([e[k] for _, e, _ in evals], axis=1).tolist() for k in errors},
        }
    return states.learner, results, curves, q_hat_mean, wall + (time.perf_counter() - t0)


def run_task(phase: Phase, keys, *, learner=None, supervisor=None, progress: bool = True):
    """TL-SS when ``learner`` and ``supervisor`` are given (and the config's
    filter is on), else SAC-PA. Returns ``(learner, results, curves, wall_s)``."""
    trainer = make_train(phase.cfg, phase.env, start_env=phase.start_env)
    keys = sharding.shard_seeds(keys, len(keys))
    if learner is None:
        states = jax.jit(jax.vmap(trainer.init))(keys)
    else:
        states = jax.jit(jax.vmap(lambda k, lr, sv: trainer.init(k, learner=lr, supervisor=sv)))(
            keys, learner, supervisor
        )
    dtype, gamma = phase.cfg.dtype, phase.cfg.gamma
    eval_env, eval_len = phase.eval_env, phase.eval_len
    test = jax.jit(
        jax.vmap(lambda a, k: evaluation.test_return(a, eval_env, k, eval_len, gamma, dtype))
    )
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys)

    def on_chunk(states, step):
        ret, disc, failed = jax.device_get(test(states.learner.actor, eval_keys))
        return step, ret, disc

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
    )
    steps = np.array([s for s, _, _ in evals])
    returns = np.stack([r for _, r, _ in evals], axis=1)
    disc = np.stack([d for _, _, d in evals], axis=1)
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
    }
    curves = {
        "steps": steps.tolist(),
        "test_return": returns.tolist(),
        "test_discounted_return": disc.tolist(),
    }
    return states.learner, results, curves, wall


def save_checkpoint(run_dir: Path, name: str, learner, phase: Phase, n_seeds: int) -> Path:
    return checkpoint.save_learner(
        run_dir / "checkpoints" / name,
        learner,
        cfg=phase.cfg,
        env_name=phase.env_name,
        n_seeds=n_seeds,
        extra=phase.extra,
    )


def load_safety_checkpoint(path: Path, *, env_name: str, n_seeds: int, task_cfg: TrainConfig, env):
    """The LSS learner of an earlier run, checked against this run."""
    path = Path(path)
    if (path / "checkpoints" / "lss").is_dir():
        path = path / "checkpoints" / "lss"
    try:
        meta = checkpoint.read_meta(path)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"--safety-checkpoint: {err}") from err
    if meta["env"] != env_name:
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} is for env {meta['env']!r}; "
            f"this study needs {env_name!r}"
        )
    if int(meta["seeds"]) != n_seeds:
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} has {meta['seeds']} seeds; --seeds is {n_seeds}"
        )
    lss_cfg = TrainConfig.from_dict(meta["config"])
    if tuple(lss_cfg.hidden) != tuple(task_cfg.hidden):
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} has hidden sizes "
            f"{list(lss_cfg.hidden)}; this run needs {list(task_cfg.hidden)}"
        )
    trainer = make_train(lss_cfg, env)
    abstract = jax.eval_shape(jax.vmap(trainer.init), jnp.zeros((n_seeds, 2), jnp.uint32))
    try:
        learner = checkpoint.load_learner(path, abstract.learner)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"--safety-checkpoint: {err}") from err
    return sharding.shard_seeds(learner, n_seeds)


def write_json(path: Path, obj):
    path.write_text(json.dumps(obj, indent=2))


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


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
    p.add_argument("--compute-dtype", default="float32", help="matmul dtype: float32 or bfloat16")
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
    if args.phase not in PHASES:
        raise UsageError(f"--phase {args.phase!r}: allowed {', '.join(PHASES)}")
    if args.phase == "transfer" and args.safety_checkpoint is None:
        raise UsageError("--phase transfer needs --safety-checkpoint")
    if args.phase == "lss" and args.safety_checkpoint is not None:
        raise UsageError("--phase lss trains LSS; it takes no --safety-checkpoint")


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


def table(results: dict) -> str:
    """Tables 5.3 / 5.4: failure rates of TL-SS and SAC-PA, LSS's Q̂_V metrics."""
    has_error = "misclassified" in results.get("lss", {})
    head = "| Algorithm | Failure Rate | Empty Set Rate | Misjudgement Rate |"
    rows = [
        head + (" Q̂_V misclassified |" if has_error else ""),
        "|---|---|---|---|" + ("---|" if has_error else ""),
    ]
    blank = " |" if has_error else ""
    for key, label in (("tlss", "TL-SS"), ("sacpa", "SAC-PA")):
        if key in results:
            rows.append(f"| {label} | {mean_std(results[key]['failure_rate'])} | | |{blank}")
    if "lss" in results:
        lss = results["lss"]
        row = f"| LSS | | {mean_std(lss['empty_set_rate'])} | {mean_std(lss['misjudgment_rate'])} |"
        rows.append(row + (f" {mean_std(lss['misclassified'])} |" if has_error else ""))
    notes = ["", "Mean ± std over seeds. Failure rate: real failures per env step during learning."]
    for key, label in (("tlss", "TL-SS"), ("sacpa", "SAC-PA")):
        if key in results:
            r = results[key]
            notes.append(
                f"{label}: failures per episode {mean_std(r['failure_rate_per_episode'])}; "
                f"seeds with 0 failures {sum(f == 0 for f in r['failures'])}/{len(r['failures'])}"
                f"; virtual steps {mean_std(r['virtual_steps'])}; final test return "
                f"{mean_std(r['final_return'])}; steps to 90 % of final "
                f"{mean_std(r['steps_to_90pct'])}."
            )
    return "\n".join(rows + notes) + "\n"


def run_study(args, spec: StudySpec) -> int:
    """LSS (unless ``--safety-checkpoint``), then TL-SS and SAC-PA, into a new run folder."""
    sharding.initialize_distributed()
    try:
        sharding.seed_sharding(args.seeds)
    except ValueError as err:
        raise UsageError(str(err)) from err
    learner = None
    if args.safety_checkpoint is not None:
        learner = load_safety_checkpoint(
            args.safety_checkpoint,
            env_name=spec.env_name,
            n_seeds=args.seeds,
            task_cfg=spec.tlss_cfg,
            env=spec.safety_env,
        )
    run_dir = new_run_dir(args.out, spec.env_name)
    print(f"run folder: {run_dir}", flush=True)
    progress = not args.no_progress
    results = {
        "config": {
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "lss": spec.lss_cfg.to_dict(),
            "tlss": spec.tlss_cfg.to_dict(),
            "sacpa": spec.sacpa_cfg.to_dict(),
            **spec.extra,
        },
        "wall_time_s": {},
        "curves": {},
    }
    t_start = time.perf_counter()

    if learner is None:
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
        )
        learner, res, curves, q_hat_mean, wall = run_lss(
            lss,
            phase_keys(args.base_seed, 0, args.seeds),
            grid=None if truth is None else truth[3],
            esm_steps=args.eval_steps,
            progress=progress,
        )
        results["lss"], results["curves"]["lss"] = res, curves
        results["wall_time_s"]["lss"] = wall
        save_checkpoint(run_dir, "lss", learner, lss, args.seeds)
        if truth is not None:
            s_grid, a_grid, q_v, _ = truth
            plots.viable_set_error(
                run_dir / "viable_set_error.png",
                curves["steps"],
                {k: curves[k] for k in ("misclassified", "false_safe", "false_unsafe")},
            )
            plots.viable_set_maps(run_dir / "viable_set.png", s_grid, a_grid, q_v, q_hat_mean)
    else:
        results["safety_checkpoint"] = str(args.safety_checkpoint)

    if args.phase in ("all", "transfer"):
        curves = results["curves"]
        for index, (key, label, cfg) in enumerate(
            (("tlss", "TL-SS", spec.tlss_cfg), ("sacpa", "SAC-PA", spec.sacpa_cfg)), start=1
        ):
            phase = Phase(
                label,
                cfg,
                spec.task_env,
                spec.env_name,
                spec.task_env,
                args.eval_every,
                args.test_len,
                spec.extra,
                start_env=spec.start_env,
            )
            keys = phase_keys(args.base_seed, index, args.seeds)
            init = dict(learner=learner, supervisor=learner.critic) if key == "tlss" else {}
            trained, res, cur, wall = run_task(phase, keys, progress=progress, **init)
            results[key], curves[key] = res, cur
            results["wall_time_s"][key] = wall
            save_checkpoint(run_dir, key, trained, phase, args.seeds)
        plots.reward_curves(
            run_dir / "reward.png",
            curves["tlss"]["steps"],
            {"TL-SS": curves["tlss"]["test_return"], "SAC-PA": curves["sacpa"]["test_return"]},
            spec.reward_title,
        )
    results["wall_time_s"]["total"] = time.perf_counter() - t_start
    results["devices"] = [str(d) for d in jax.devices()]
    write_json(run_dir / "results.json", results)
    (run_dir / "table.md").write_text(table(results))
    print((run_dir / "table.md").read_text())
    print(f"results saved in {run_dir}", flush=True)
    return 0


def cli(main: Callable, argv=None) -> int:
    """Runs ``main(argv)``; bad input becomes one line on stderr and exit status 2."""
    try:
        return main(argv)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
