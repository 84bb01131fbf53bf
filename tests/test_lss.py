"""A tiny LSS on the hovership learns which heights are safe."""

import jax
import jax.numpy as jnp
import numpy as np

from envs.hovership import Hovership, HovershipParams, action_from_thrust, ground_truth
from safevf_jax import evaluation
from safevf_jax.config import TrainConfig
from safevf_jax.train import make_train


def test_tiny_lss_separates_safe_from_doomed_heights():
    cfg = TrainConfig(
        total_steps=2000, hidden=(64, 64), update_after=200, lr=3e-3, batch_size=64, max_ep_len=50
    )
    trainer = make_train(cfg, Hovership(random_start=True))
    state, _ = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    truth = ground_truth()
    s_grid, a_grid, q_v = truth.s_grid, truth.a_grid, truth.q_v
    obs = jnp.asarray(s_grid)[:, None]
    actions = action_from_thrust(jnp.asarray(a_grid), HovershipParams())[:, None]
    q_hat = np.asarray(evaluation.viable_set_estimate(state.learner.critic, obs, actions))
    safe_rows, doomed_rows = s_grid >= 1.6, s_grid <= 0.5
    # Every clearly safe height keeps some safe action; most of its pairs are called safe.
    assert q_hat[safe_rows].any(axis=1).all()
    assert q_hat[safe_rows].mean() > 0.9
    # No doomed height has any action called safe.
    assert not q_hat[doomed_rows].any()
    assert q_v[safe_rows].all() and not q_v[doomed_rows].any()
