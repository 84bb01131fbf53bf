"""Evaluation keys come from a stream of their own, apart from every training key."""

import jax
import numpy as np
import pytest

from envs.hovership import Hovership
from safevf_jax import evaluation
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.study.phases import phase_keys, train_lss


def as_tuples(keys) -> set:
    return {tuple(k) for k in np.asarray(keys).reshape(-1, 2).tolist()}


def descendants(keys, depth: int = 2) -> set:
    """Every key within ``depth`` splits (into up to 4) or folds (by 0..7) of ``keys``."""
    found, frontier = as_tuples(keys), np.asarray(keys).reshape(-1, 2)
    for _ in range(depth):
        children = [jax.vmap(lambda k, n=n: jax.random.split(k, n))(frontier) for n in (2, 3, 4)]
        children += [jax.vmap(lambda k, i=i: jax.random.fold_in(k, i))(frontier) for i in range(8)]
        frontier = np.concatenate([np.asarray(c).reshape(-1, 2) for c in children])
        found |= as_tuples(frontier)
    return found


def test_no_evaluation_key_is_a_training_key():
    for base_seed in (0, 1):
        root = jax.random.PRNGKey(base_seed)
        keys = [phase_keys(base_seed, phase, 4) for phase in range(3)]
        training = as_tuples(root) | descendants(np.stack([k.train for k in keys]))
        training |= as_tuples(jax.vmap(lambda i, r=root: jax.random.fold_in(r, i))(np.arange(3)))
        evaluation_keys = as_tuples(np.stack([k.eval for k in keys]))
        assert len(evaluation_keys) == 12 and not evaluation_keys & training
        # The set has teeth: a key folded out of a training key, as an
        # evaluation would take it, is one of the keys training hands out.
        folded = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys[0].train)
        assert as_tuples(folded) <= training


@pytest.mark.slow
def test_lss_evaluation_runs_on_the_evaluation_keys():
    cfg = TrainConfig.of(total_steps=300, update_after=250, hidden=(16, 16), batch_size=16)
    keys = phase_keys(0, 0, 2)
    # Random starts make the rates depend on the key.
    env = Hovership(random_start=True)
    run = train_lss(
        cfg, env, keys, hp=cfg.seed_hparams(2), eval_env=env, eval_every=100, eval_steps=200,
        progress=False,
    )  # fmt: skip
    grid = ActionSearch.of(cfg.search, 1)
    moved = False
    for seed in range(2):
        critic = jax.tree.map(lambda x, s=seed: x[s], run.learner.critic)
        # The phase splits each seed's evaluation key once per evaluation env.
        (key,) = jax.random.split(keys.eval[seed], 1)
        direct = evaluation.empty_set_and_misjudgment(key, critic, env, grid, 200)
        assert run.results.empty_set_rate[seed] == float(direct.empty_set)
        assert run.results.misjudgment_rate[seed] == float(direct.misjudgment)
        other = evaluation.empty_set_and_misjudgment(keys.train[seed], critic, env, grid, 200)
        moved |= float(other.empty_set) != float(direct.empty_set)
    assert moved
