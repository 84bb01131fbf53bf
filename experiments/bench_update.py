"""Benchmarks of the SAC gradient step: its FLOPs, its throughput over seeds and
dtypes, and the cost of an ensemble of E critics against the twin pair."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.hovership import Hovership
from experiments.bench_timing import timed
from safevf_jax import SeedRunner, TrainConfig, buffer, sac
from safevf_jax.sac import update_flops


def make_update_bench(cfg: TrainConfig, n_seeds: int, n_steps: int):
    """``n_steps`` SAC gradient steps for ``n_seeds`` seeds in one jitted scan."""
    env = Hovership()
    update = sac.make_update(cfg)
    hp = cfg.hparams()
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    learners = SeedRunner(n_seeds).map(lambda k: sac.learner_init(k, 1, 1, cfg, hp))(keys)
    buf = buffer.init(1000, env.observation_size, env.action_size)
    rows = jax.tree.map(lambda x: jax.random.uniform(jax.random.PRNGKey(2), x.shape), buf.data)
    buf = buf.replace(data=rows, size=jnp.int32(1000))

    def one_seed(learner, key):
        def body(carry, k):
            learner = carry
            for j in range(cfg.sac.pi_update_every):
                k, kb, ku = jax.random.split(k, 3)
                batch = buffer.sample(buf, kb, cfg.sac.batch_size)
                last = j == cfg.sac.pi_update_every - 1
                learner, _ = update(learner, batch=batch, hp=hp, key=ku, update_actor=last)
            return learner, None

        steps = jax.random.split(key, n_steps // cfg.sac.pi_update_every)
        return jax.lax.scan(body, learner, steps)[0]

    # Over several devices (--cpu-devices 2, or the same through XLA_FLAGS),
    # the seeds are sharded as the studies shard them.
    runner = SeedRunner(n_seeds)
    return runner.map(one_seed), runner.shard(learners), runner.shard(keys)


def bench_update(
    repeats: int, seeds=(1, 10, 50), n_steps: int = 30, dtypes=("float32", "bfloat16")
):
    out = {}
    for dtype in dtypes:
        cfg = TrainConfig.of(compute_dtype=dtype)
        flops = update_flops(cfg, 1, 1)
        out[dtype] = {"flops_per_update": flops}
        for s in seeds:
            run, learners, keys = make_update_bench(cfg, s, n_steps)
            t = timed(lambda run=run, learners=learners, keys=keys: run(learners, keys), repeats)
            ups = s * n_steps / t["median"]
            out[dtype][str(s)] = {
                "seconds": t,
                "updates_per_s": ups,
                "gflops": ups * flops / 1e9,
                "ms_per_seed_update": 1e3 / ups,
            }
    return out


def bench_ensemble(
    repeats: int,
    members=(2, 5, 10),
    explorations=("none", "disagreement"),
    n_seeds: int = 10,
    n_steps: int = 20,
):
    """Seed-updates/s of LSS's gradient step with E critics per seed, and each
    E's cost against the twin pair's, measured in this one run."""
    out = {}
    for form in explorations:
        per = {}
        for e in members:
            cfg = TrainConfig.of(critic_ensemble=e, exploration=form)
            run, learners, keys = make_update_bench(cfg, n_seeds, n_steps)
            t = timed(lambda run=run, learners=learners, keys=keys: run(learners, keys), repeats)
            per[str(e)] = {"seconds": t, "updates_per_s": n_seeds * n_steps / t["median"]}
        twins = per[str(members[0])]["updates_per_s"]
        for v in per.values():
            v["cost_vs_first"] = twins / v["updates_per_s"]
        out[form] = per
    return {"seeds": n_seeds, "by_exploration": out}
