"""The FLOP count behind the benchmark's GFLOP/s figures agrees with XLA's own
cost analysis of the update (timings themselves live in the benchmark)."""

import jax
import pytest

from safevf_jax import buffer, sac
from safevf_jax.config import TrainConfig
from safevf_jax.sac import update_flops


def xla_flops(cfg: TrainConfig, update_actor: bool) -> float:
    hp = cfg.hparams()
    update = sac.make_update(cfg)
    learner = sac.learner_init(jax.random.PRNGKey(0), 1, 1, cfg, hp)
    batch = buffer.sample(buffer.init(1000, 1, 1), jax.random.PRNGKey(1), cfg.sac.batch_size)
    step = jax.jit(
        lambda learner, batch, key: update(
            learner, batch=batch, hp=hp, key=key, update_actor=update_actor
        )
    )
    cost = step.lower(learner, batch, jax.random.PRNGKey(2)).compile().cost_analysis()
    return (cost[0] if isinstance(cost, list) else cost)["flops"]


@pytest.mark.parametrize("pi_update_every", [1, 2])
def test_update_flops_match_xla_cost_analysis(pi_update_every):
    cfg = TrainConfig().replace(pi_update_every=pi_update_every)
    critic_only, with_actor = xla_flops(cfg, False), xla_flops(cfg, True)
    xla = (critic_only * (pi_update_every - 1) + with_actor) / pi_update_every
    # XLA also counts the elementwise ops, which update_flops leaves out.
    assert 0.95 * xla <= update_flops(cfg, 1, 1) <= xla
