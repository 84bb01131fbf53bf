"""The phases of a study: each trains every seed, evaluates it and returns a named record.

- ``train_lss``: learn the safety supervisor and score Q̂_V (against a
  ground-truth Q_V when the study has one).
- ``train_task``: TL-SS (``supervisor`` given: the filter on, networks from
  LSS) or SAC-PA (from scratch); one loop with options.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax import evaluation, sharding
from safevf_jax.config import HParams, TrainConfig
from safevf_jax.env_contract import check_env
from safevf_jax.runner import SeedRunner
from safevf_jax.study import failure_causes, metric_names
from safevf_jax.study.records import LSSRecord, TaskRecord
from safevf_jax.supervisor import SupervisorRule
from safevf_jax.train import make_train
from safevf_jax.trees import diverged
from safevf_jax.truth import bracket as truth_bracket
from safevf_jax.truth import certify
from safevf_jax.truth.bracket import Bracket
from safevf_jax.truth.sampling import GroundTruth


@dataclasses.dataclass(frozen=True)
class PhaseRun:
    """A trained phase: its ``results`` (an ``LSSRecord`` or a ``TaskRecord``,
    per seed), its ``curves`` (lists, as they go into ``results.json``), the
    learner of every seed, its wall time, and ``arrays`` for ``metrics.npz``:
    ``metric_names.PERIOD`` [seed, period] with ``env_steps`` [period], the
    evaluations [seed, evaluation] with ``eval_steps`` [evaluation], and what
    the phase adds (LSS: Q̂_V maps)."""

    learner: object
    results: LSSRecord | TaskRecord
    curves: dict
    wall_s: float
    arrays: dict


def _period_arrays(cfg: TrainConfig, metrics: dict) -> dict:
    n_periods = metrics["penalty"].shape[1]
    env_steps = (np.arange(n_periods) + 1) * cfg.sac.update_every
    return {"env_steps": env_steps} | {k: metrics[k] for k in metric_names.PERIOD}


class PhaseKeys(NamedTuple):
    """A phase's per-seed keys: ``train`` for its training runs, ``eval`` for
    its evaluations (the empty-set run, the test episodes)."""

    train: jax.Array
    eval: jax.Array


# Training keys descend from fold_in(root, phase index), evaluation keys from
# fold_in(root, EVAL_STREAM). Two subtrees, since under partitionable
# threefry split(k, n)[i] equals fold_in(k, i): keys folded out of a training
# key would be the very keys its own splits hand to the learner and the env.
EVAL_STREAM = 1 << 20


def phase_keys(base_seed: int, phase_index: int, n_seeds: int) -> PhaseKeys:
    root = jax.random.PRNGKey(base_seed)
    train_root = jax.random.fold_in(root, phase_index)
    eval_root = jax.random.fold_in(jax.random.fold_in(root, EVAL_STREAM), phase_index)
    return PhaseKeys(jax.random.split(train_root, n_seeds), jax.random.split(eval_root, n_seeds))


def failure_counts(cfg: TrainConfig, metrics) -> dict:
    """Per seed: real failures while learning, per env step and per episode, and episodes."""
    failures = metrics["failures"].sum(1)
    episodes = metrics["episodes"].sum(1)
    return {
        "failures": failures.tolist(),
        "failure_rate": (failures / cfg.sac.total_steps).tolist(),
        "failure_rate_per_episode": (failures / np.maximum(episodes, 1)).tolist(),
        "episodes": episodes.tolist(),
    }


def train_lss(
    cfg: TrainConfig,
    env,
    keys: PhaseKeys,
    *,
    hp: HParams,
    eval_env,
    eval_every: int,
    eval_steps: int,
    extra_eval_envs: Mapping[str, object] | None = None,
    truth: GroundTruth | None = None,
    bracket: Bracket | None = None,
    progress: bool = True,
    checkpoints=None,
    on_log=None,
) -> PhaseRun:
    """Trains LSS for every seed, then measures each supervisor's empty-set and
    misjudgment rates over ``eval_steps`` steps of ``eval_env``, and again on
    each of ``extra_eval_envs`` (results ``empty_set_rate_NAME``, ...). With
    ``truth``, Q̂_V is scored against it after every chunk; with ``bracket``,
    the final Q̂_V gets its certified bounds (``bracket_STRATUM_BOUND``)."""
    runner = SeedRunner(len(keys.train))
    # The supervisor LSS makes is read by its own rule, here as in TL-SS.
    rule = SupervisorRule.of(cfg, env.observation_size, env.action_size)
    q = rule.q
    on_chunk = None
    if truth is not None:
        q_v = jnp.asarray(truth.q_v)

        def estimate(critic):
            return evaluation.viable_set_estimate(critic, truth.obs, truth.actions, q)

        errors_of = runner.map(lambda critic: evaluation.viable_set_errors(estimate(critic), q_v))

        def on_chunk(states, step):
            return errors_of(states.learner.critic)

    run = runner.train(
        make_train(cfg, env),
        keys.train,
        hp=hp,
        chunk_periods=_chunk_periods(cfg, eval_every),
        on_chunk=on_chunk,
        on_log=on_log,
        checkpoints=checkpoints,
        progress=progress,
        desc="LSS ",
    )
    t0 = time.perf_counter()
    eval_envs = {"": eval_env} | dict(extra_eval_envs or {})
    critic = run.states.learner.critic
    results = _supervisor_rates(
        runner, critic, search=rule.search, q=q, eval_envs=eval_envs, eval_steps=eval_steps,
        eval_keys=keys.eval,
    )  # fmt: skip
    if bracket is not None:
        score = runner.map(truth_bracket.scorer(bracket, q))
        bounds = sharding.to_host(score(critic))
        results["bracket"] = {k: np.asarray(v).tolist() for k, v in bounds.items()}
    results |= {
        "final_penalty": run.metrics["penalty"][:, -1].tolist(),
        **failure_counts(cfg, run.metrics),
        "diverged": diverged(run.metrics).tolist(),
    }
    curves, arrays = {}, _period_arrays(cfg, run.metrics)
    if truth is not None:
        # The last chunk ends at total_steps: its scores are the final ones.
        errors = {k: v for k, v in run.evals.items() if k != "step"}
        results |= {k: v[-1].tolist() for k, v in errors.items()}
        curves = {"steps": run.evals["step"].tolist()} | {
            k: v.T.tolist() for k, v in errors.items()
        }
        arrays |= {"eval_steps": run.evals["step"]} | {k: v.T for k, v in errors.items()}
        if truth.s_grid is not None:
            q_hat = sharding.to_host(runner.map(estimate)(critic))
            arrays |= {"q_hat_mean": q_hat.mean(axis=0), "q_v": truth.q_v}
            arrays |= {"s_grid": truth.s_grid, "a_grid": truth.a_grid}
    wall = run.wall_s + time.perf_counter() - t0
    return PhaseRun(run.states.learner, LSSRecord(**results), curves, wall, arrays)


def _supervisor_rates(runner, critic, *, search, q, eval_envs, eval_steps, eval_keys) -> dict:
    """Every seed's empty-set and misjudgment rates over ``eval_steps`` steps
    of each of ``eval_envs``, each env on its own key stream: the
    ``LSSRecord`` fields, the unnamed env's and the others' by name."""
    results = {"empty_set_rate_by_env": {}, "misjudgment_rate_by_env": {}}
    streams = jax.vmap(lambda k: jax.random.split(k, len(eval_envs)))(eval_keys)
    for i, (name, one_env) in enumerate(eval_envs.items()):

        def esm_one(key, critic, one_env=one_env):
            return evaluation.empty_set_and_misjudgment(
                key, critic, one_env, search, eval_steps, q=q
            )

        rates = sharding.to_host(runner.map(esm_one)(streams[:, i], critic))
        empty, misjudged = rates.empty_set.tolist(), rates.misjudgment.tolist()
        if name:
            results["empty_set_rate_by_env"][name] = empty
            results["misjudgment_rate_by_env"][name] = misjudged
        else:
            results |= {"empty_set_rate": empty, "misjudgment_rate": misjudged}
    return results


def train_task(
    cfg: TrainConfig,
    env,
    keys: PhaseKeys,
    *,
    hp: HParams,
    eval_env,
    eval_every: int,
    test_len: int,
    start_env=None,
    learner=None,
    supervisor=None,
    progress: bool = True,
    checkpoints=None,
    on_log=None,
    desc: str = "",
) -> PhaseRun:
    """Trains the task for every seed: TL-SS when ``learner`` (LSS's networks)
    and ``supervisor`` (a ``Supervisor`` of them) are given, else SAC-PA. After every chunk,
    one deterministic test episode of at most ``test_len`` steps per seed, its
    return discounted with the seed's own γ."""
    runner = SeedRunner(len(keys.train))
    dtype = cfg.dtype
    check_env(eval_env, needs_goal=True)

    def test_one(actor, key, gamma):
        return evaluation.deterministic_episode(
            actor, eval_env, key, test_len, gamma, compute_dtype=dtype
        )

    test = runner.map(test_one)

    def on_chunk(states, step):
        episode = test(states.learner.actor, keys.eval, states.hp.gamma)
        return {metric_names.TEST[k]: v for k, v in episode._asdict().items()}

    run = runner.train(
        make_train(cfg, env, start_env=start_env, supervisor=supervisor),
        keys.train,
        hp=hp,
        learner=learner,
        supervisor=supervisor,
        chunk_periods=_chunk_periods(cfg, eval_every),
        on_chunk=on_chunk,
        on_log=on_log,
        checkpoints=checkpoints,
        progress=progress,
        desc=desc,
    )
    steps = run.evals["step"]
    tests = {name: run.evals[name].T for name in metric_names.TEST.values()}
    results = _task_results(cfg, run.metrics, tests, steps)
    exact = callable(getattr(env, "viable_pair", None))
    log = sharding.to_host(run.states.failure_log)
    results = dataclasses.replace(results, **failure_causes.results(cfg, run.metrics, log, exact))
    if cfg.filter.enabled and learner is not None and certify.can_certify(env):
        actors = sharding.to_host(learner.actor)
        eval_keys = sharding.to_host(keys.eval)
        judged = failure_causes.certify_log(
            results.failure_log, env, actors, log, eval_keys, progress=progress
        )
        results = dataclasses.replace(results, **judged)
    curves = {"steps": steps.tolist()} | {k: v.tolist() for k, v in tests.items()}
    arrays = _period_arrays(cfg, run.metrics) | {"eval_steps": steps} | tests
    return PhaseRun(run.states.learner, results, curves, run.wall_s, arrays)


def _task_results(cfg: TrainConfig, metrics, tests: dict, steps) -> TaskRecord:
    """A task phase's per-seed figures from its period ``metrics`` and its
    ``tests`` after every chunk ([seed, test] each, at env ``steps``)."""
    returns, disc = tests["test_return"], tests["test_discounted_return"]
    test_failed, test_goal = tests["test_failed"], tests["test_reached_goal"]
    final = returns[:, -1]
    # A seed whose final return is 0 never learned the task: no step counts.
    reached = returns >= 0.9 * final[:, None]
    steps_to_90 = np.where(final > 0, steps[reached.argmax(axis=1)], np.nan)
    return TaskRecord(
        **failure_counts(cfg, metrics),
        virtual_steps=metrics["virtual_steps"].sum(1).tolist(),
        empty_set_events=metrics["empty_sets"].sum(1).tolist(),
        interventions=metrics["interventions"].sum(1).tolist(),
        final_return=final.tolist(),
        final_discounted_return=disc[:, -1].tolist(),
        final_reached_goal=test_goal[:, -1].tolist(),
        test_failures=test_failed.sum(1).tolist(),
        steps_to_90pct=[None if np.isnan(v) else float(v) for v in steps_to_90],
        # Every seed counts: one that never learned is censored at the budget.
        steps_to_90pct_censored=np.where(np.isnan(steps_to_90), cfg.sac.total_steps, steps_to_90)
        .astype(float)
        .tolist(),
        final_penalty=metrics["penalty"][:, -1].tolist(),
        diverged=diverged(metrics).tolist(),
    )


def _chunk_periods(cfg: TrainConfig, eval_every: int) -> int:
    return max(1, eval_every // cfg.sac.update_every)
