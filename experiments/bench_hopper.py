"""Benchmarks of Brax's hopper: its step on each physics backend, how closely
each backend's falls follow MuJoCo's own (MJX), and the study's training
throughput in seed-updates per second."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.hopper import SafeHopper
from envs.safe_env import BACKENDS
from experiments.bench_rollout import random_rollout
from experiments.bench_timing import timed
from safevf_jax import SeedRunner, make_train
from safevf_jax.studies import hopper


def bench_hopper_env(repeats: int, n: int = 10, steps: int = 250, fidelity_n: int = 200):
    """Per backend: ms per step of ``n`` hoppers stepped together under random
    actions (after compiling, at most three timed calls as four compiles fill
    most of the section); and the falls of ``fidelity_n`` hoppers, under
    random actions and under none, beside MJX's. The same keys give every
    backend the same starts and actions, so MJX's fall steps are the
    reference each is compared with."""
    repeats = min(repeats, 3)
    key = jax.random.PRNGKey(0)
    out, falls = {}, {}
    for backend in BACKENDS:
        env = SafeHopper(backend)
        roll = random_rollout(env, n, steps, True)
        t = timed(lambda roll=roll: roll(key), repeats)
        fell_random, _ = random_rollout(env, fidelity_n, steps, True)(key)
        fell_still, _ = random_rollout(env, 1, steps, False)(key)
        falls[backend] = np.asarray(fell_random)
        out[backend] = {
            "seconds": t,
            "ms_per_batched_step": 1e3 * t["median"] / steps,
            "steps_per_s": n * steps / t["median"],
            "dt": float(env.dt),
            "random_actions_median_fall_step": float(np.median(falls[backend])),
            "random_actions_fell_share": float(np.mean(falls[backend] < steps)),
            "no_action_fall_step": int(np.asarray(fell_still)[0]),
        }
    reference = falls["mjx"]
    for backend in BACKENDS:
        gap = np.abs(falls[backend] - reference)
        out[backend]["fall_step_gap_vs_mjx_median"] = float(np.median(gap))
        out[backend]["fall_step_gap_vs_mjx_mean"] = float(np.mean(gap))
    return {"hoppers": n, "steps": steps, "fidelity_hoppers": fidelity_n, "by_backend": out}


def bench_hopper_updates(repeats: int, seeds=(1, 10, 50), periods: int = 2):
    """Seed-updates per second of the full preset's LSS on the study's
    backend: ``periods`` update periods (env steps, then that many SAC
    updates) after a first period fills the buffer, every seed at once."""
    repeats = min(repeats, 3)
    cfg = hopper.FULL.lss.replace(start_steps=hopper.FULL.lss.sac.update_every, update_after=0)
    trainer = make_train(cfg, SafeHopper(hopper.FULL.task.backend, random_start=True))
    out = {"hidden": list(cfg.sac.hidden), "updates_per_period": cfg.sac.update_every}
    for s in seeds:
        runner = SeedRunner(s)
        keys = runner.shard(jax.random.split(jax.random.PRNGKey(0), s))
        chunk = runner.map(trainer.run_chunk, in_axes=(0, None))
        filled, _ = chunk(runner.map(trainer.init)(keys), jnp.arange(1))
        later = jnp.arange(1, 1 + periods)
        t = timed(lambda c=chunk, f=filled, p=later: c(f, p), repeats)
        updates = s * periods * cfg.sac.update_every
        out[str(s)] = {
            "seconds": t,
            "seed_updates_per_s": updates / t["median"],
            "ms_per_seed_update": 1e3 * t["median"] / updates,
        }
    return out
