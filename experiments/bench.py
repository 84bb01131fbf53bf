"""Benchmarks: prints one table and writes ``bench.json``.

    python -m experiments.bench [--only SECTION ...]   (sections: SECTIONS below)

The default runs every section but ``truth``, which solves the 21- and
31-point cart-pole kernels anew (over 20 minutes on 2 cores): ``--only
truth`` runs it.

With ``--cpu-devices N`` (or ``XLA_FLAGS=--xla_force_host_platform_device_count=N``)
the update benchmark shards the seeds over N host devices.

Every figure is a median over repeats with its min and max, measured in this
one run, so ratios between them are fair. Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.cartpole import CartPole
from envs.hovership import Hovership, HovershipParams
from envs.pendulum import SafePendulum
from envs.safe_env import BACKENDS
from experiments.bench_hopper import bench_hopper_env, bench_hopper_updates
from experiments.bench_report import report
from experiments.bench_rollout import random_rollout
from experiments.bench_search import bench_search
from experiments.bench_timing import first_call_s, timed
from experiments.bench_update import bench_ensemble, bench_update
from safevf_jax import SeedRunner, TrainConfig, make_train, sharding
from safevf_jax.arguments import ArgumentParser
from safevf_jax.study.cli import positive_int
from safevf_jax.truth import cartpole, grid, hj, hovership

# vibly's own timings on this machine, measured once and kept as constants because
# vibly is not a dependency: the transition map takes 5.5-10 s and the fixed point 0.7 s.
VIBLY_MAP_S = (5.5, 10.0)
VIBLY_FIXED_POINT_S = 0.7
SECTIONS = (
    "sgemm", "viability", "env", "pendulum", "hopper", "update", "hopper_updates", "ensemble",
    "search", "gemm", "compile", "memory", "truth",
)  # fmt: skip
# What runs without --only: every section but the kernel solves.
DEFAULT_SECTIONS = tuple(s for s in SECTIONS if s != "truth")
# A hidden 256x256 layer's three matmuls in one SAC step, per (seed, twin):
# (lhs shape, rhs shape, lhs contracting dim, rhs contracting dim).
LAYER_GEMMS = {
    "forward x·W": ((100, 256), (256, 256), 1, 0),
    "input grad g·Wᵀ": ((100, 256), (256, 256), 1, 1),
    "weight grad xᵀ·g": ((100, 256), (100, 256), 0, 0),
}


def bench_sgemm(repeats: int):
    """The f32 matmul peak of this machine through jnp, at 2048³."""
    n = 2048
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n))
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n))
    out = {}
    for dtype in ("float32", "bfloat16"):
        mm = jax.jit(
            lambda x, y, d=dtype: jnp.dot(
                x.astype(d), y.astype(d), preferred_element_type=jnp.float32
            )
        )
        t = timed(lambda mm=mm: mm(a, b), repeats)
        out[dtype] = {"seconds": t, "gflops": 2 * n**3 / t["median"] / 1e9}
    return out


def bench_viability(repeats: int):
    s_grid, a_grid = hovership.grids()
    step = hovership.grid_step(HovershipParams())
    tmap = jax.jit(lambda s, a: grid.transition_map(step, [s], [a]))
    s, a = jnp.asarray(s_grid), jnp.asarray(a_grid)
    t_map = timed(lambda: tmap(s, a), repeats)
    s_next, failed = tmap(s, a)
    t_fix = timed(
        lambda: grid.viability_kernel_fixed_point(s_next, failed, (s,), n_action_dims=1),
        repeats,
    )
    total = t_map["median"] + t_fix["median"]
    return {
        "transition_map_s": t_map,
        "fixed_point_s": t_fix,
        "speedup_transition_map": [v / t_map["median"] for v in VIBLY_MAP_S],
        "speedup_fixed_point": VIBLY_FIXED_POINT_S / t_fix["median"],
        "speedup_total": [(v + VIBLY_FIXED_POINT_S) / total for v in VIBLY_MAP_S],
    }


def bench_env(repeats: int, batches=(1, 1_000, 100_000), steps: int = 100):
    out = {}
    for name, env in (("hovership", Hovership()), ("cartpole", CartPole())):
        out[name] = {}
        for n in batches:
            states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
            actions = jnp.zeros((n, env.action_size))

            @jax.jit
            def roll(s, env=env, actions=actions):
                def body(s, _):
                    return jax.vmap(env.step)(s, actions), None

                return jax.lax.scan(body, s, None, length=steps)[0].obs

            t = timed(lambda roll=roll, states=states: roll(states), repeats)
            out[name][str(n)] = {"seconds": t, "steps_per_s": n * steps / t["median"]}
    return out


def bench_pendulum(repeats: int, batches=(10, 1_000), steps: int = 200):
    """Brax's inverted pendulum on each physics backend under uniformly random
    actions (the LSS's): steps/s, whether every state stayed finite, and how
    far past the rail's end stop (x = 1) the cart got; at most three timed
    calls per program, as eight compiles already fill most of the section."""
    repeats = min(repeats, 3)
    out = {}
    for backend in BACKENDS:
        env = SafePendulum(backend)
        out[backend] = {}
        for n in batches:
            roll = random_rollout(env, n, steps)
            key = jax.random.PRNGKey(0)
            t, (_, obs) = timed(lambda roll=roll, key=key: roll(key), repeats, keep=True)
            obs = np.asarray(obs)
            finite = bool(np.isfinite(obs).all())
            out[backend][str(n)] = {
                "seconds": t,
                "steps_per_s": n * steps / t["median"],
                "finite": finite,
                "max_abs_x": float(np.nanmax(np.abs(obs[..., 0]))) if finite else None,
            }
    return out


def bench_gemm(repeats: int, n_seeds: int = 50):
    """The hidden layer's three matmuls alone, batched over ``n_seeds`` seeds
    and the twin critics as in the update (sharded as its seeds are), and the
    library XLA gave each.

    Their combined rate bounds what the update's matmuls can reach here: the
    weight gradient contracts over the batch of 100, a transposed operand that
    XLA's YNNPACK fusion does not take, so it runs as a plain (Eigen) dot.
    """
    key = jax.random.PRNGKey(0)
    batch = (n_seeds, 2)
    flops = 2 * np.prod(batch) * 100 * 256 * 256
    out = {}
    for dtype in ("float32", "bfloat16"):
        out[dtype] = {}
        seconds = []
        for name, (lhs, rhs, lc, rc) in LAYER_GEMMS.items():
            a, b = SeedRunner(n_seeds).shard(
                (
                    jax.random.normal(key, batch + lhs).astype(dtype),
                    jax.random.normal(key, batch + rhs).astype(dtype),
                )
            )
            dims = (((2 + lc,), (2 + rc,)), ((0, 1), (0, 1)))
            mm = jax.jit(
                lambda x, y, dims=dims: jax.lax.dot_general(
                    x, y, dims, preferred_element_type=jnp.float32
                )
            )
            hlo = mm.lower(a, b).compile().as_text()
            t = timed(lambda mm=mm, a=a, b=b: mm(a, b), repeats)
            seconds.append(t["median"])
            out[dtype][name] = {
                "seconds": t,
                "gflops": flops / t["median"] / 1e9,
                "library": "ynnpack" if "__ynn_fusion" in hlo else "eigen",
            }
        out[dtype]["all three"] = {"gflops": 3 * flops / sum(seconds) / 1e9}
    return out


def bench_compile():
    """Compile time of each jitted entry point (the first call of each, less
    its second call's run time)."""
    out = {}
    cfg = TrainConfig()
    tr = make_train(cfg, Hovership())
    keys = jax.random.split(jax.random.PRNGKey(0), 50)
    runner = SeedRunner(50)
    init = runner.map(tr.init)
    out["init_50_seeds_s"] = first_call_s(lambda: init(keys))
    states = init(keys)
    chunk = runner.map(tr.run_chunk, in_axes=(0, None))
    out["run_chunk_50_seeds_s"] = first_call_s(lambda: chunk(states, jnp.arange(5)))
    s_grid, a_grid = hovership.grids()
    t = time.perf_counter()
    grid.viability_kernel_fixed_point.lower(
        jnp.zeros((201, 161, 1)),
        jnp.zeros((201, 161), bool),
        (jnp.asarray(s_grid),),
        n_action_dims=1,
    ).compile()
    out["viability_fixed_point_s"] = time.perf_counter() - t
    return out


# A short LSS at the study's sizes: one update period and two Q̂_V scorings,
# which is all the peak memory depends on (the replay buffer is a few MiB);
# the empty-set evaluations, a scan, add time but no memory.
MEMORY_RUN = [
    "--phase", "lss", "--set", "lss.total_steps=1000", "--set", "lss.update_after=950",
    "--eval-every", "500", "--eval-steps", "50", "--no-progress", "--no-tensorboard",
]  # fmt: skip
# The child's own peak: VmHWM starts afresh at exec, where ru_maxrss keeps
# the parent's size at the fork (a false floor once earlier sections grew it).
_PEAK_CHILD = (
    "import sys\nfrom experiments import hovership\ncode = hovership.main(sys.argv[1:])\n"
    "hwm = next(line for line in open('/proc/self/status') if line.startswith('VmHWM'))\n"
    "print('peak_kib', hwm.split()[1])\nsys.exit(code)\n"
)


def bench_memory(seeds=(10, 50)):
    """Peak resident memory of an LSS run at each seed count, each in a fresh
    process, with its least-squares slope per seed; and the train state's own
    size per seed, from its shapes."""
    cfg = TrainConfig()
    tr = make_train(cfg, Hovership())
    out = {"buffer_rows": cfg.sac.buffer_capacity, "peak_rss_mib": {}}
    for s in seeds:
        states = SeedRunner(s).abstract(tr.init, jnp.zeros((s, 2), jnp.uint32))
        nbytes = sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(states))
        out[str(s)] = {"state_mib": nbytes / 2**20, "state_mib_per_seed": nbytes / 2**20 / s}
    # The children run at once: each one's peak is its own, and their wall
    # time is not what this section measures.
    with tempfile.TemporaryDirectory() as tmp:
        argv = {s: ["--seeds", str(s), *MEMORY_RUN, "--out", f"{tmp}/{s}"] for s in seeds}
        children = {
            s: subprocess.Popen(
                [sys.executable, "-c", _PEAK_CHILD, *args],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for s, args in argv.items()
        }
        for s, child in children.items():
            stdout, stderr = child.communicate()
            if child.returncode != 0:
                raise RuntimeError(f"the {s}-seed memory run failed:\n{stderr}")
            out["peak_rss_mib"][str(s)] = int(stdout.split("peak_kib")[-1].split()[0]) / 1024
    peaks = [out["peak_rss_mib"][str(s)] for s in seeds]
    slope, intercept = np.polyfit(seeds, peaks, 1)
    out["peak_rss_mib_per_seed"], out["peak_rss_mib_at_0_seeds"] = float(slope), float(intercept)
    return out


def truth_solve_times(points=(21, cartpole.TRUTH_POINTS), horizon=cartpole.TRUTH_HORIZON):
    """Each resolution's cart-pole ground truth solved anew (not from the
    cache): its wall time, kernel volume and last second's shrinkage."""
    out = {}
    for n in points:
        kernel = hj.solve_box(cartpole.truth_problem(), n, horizon)
        out[str(n)] = {
            "solve_s": float(kernel.wall_s),
            "horizon_s": horizon,
            "volume": float(kernel.volumes[-1]),
            "shrink_last_second": kernel.shrink_per_second(),
        }
    return out


def main(argv=None) -> int:
    p = ArgumentParser(
        prog="python -m experiments.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--only", nargs="+", choices=SECTIONS, default=list(DEFAULT_SECTIONS))
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 10, 50])
    p.add_argument("--out", type=Path, default=Path("bench.json"))
    p.add_argument(
        "--trace",
        type=Path,
        default=None,
        metavar="DIR",
        help="write a jax.profiler trace of the update benchmark into DIR (TensorBoard's "
        "profile plugin or Perfetto reads it)",
    )
    p.add_argument(
        "--cpu-devices",
        type=positive_int,
        default=None,
        metavar="N",
        help="split the CPU into N devices; the update benchmark shards its seeds over them",
    )
    args = p.parse_args(argv)
    sharding.use_cpu_devices(args.cpu_devices)
    res = {
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "devices": [str(d) for d in jax.devices()],
    }
    sections = {
        "sgemm": lambda: bench_sgemm(args.repeats),
        "viability": lambda: bench_viability(max(args.repeats, 20)),
        "env": lambda: bench_env(args.repeats),
        "pendulum": lambda: bench_pendulum(args.repeats),
        "hopper": lambda: bench_hopper_env(args.repeats),
        "update": lambda: bench_update(args.repeats, tuple(args.seeds)),
        "hopper_updates": lambda: bench_hopper_updates(args.repeats, tuple(args.seeds)),
        "ensemble": lambda: bench_ensemble(args.repeats),
        "search": lambda: bench_search(args.repeats),
        "gemm": lambda: bench_gemm(args.repeats),
        "compile": bench_compile,
        "memory": bench_memory,
        "truth": truth_solve_times,
    }
    for name in (s for s in SECTIONS if s in args.only):
        t = time.perf_counter()
        traced = name == "update" and args.trace
        with jax.profiler.trace(str(args.trace)) if traced else contextlib.nullcontext():
            res[name] = sections[name]()
        # Progress on stderr, so that the table on stdout stays whole.
        print(f"bench: {name} took {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
    print(report(res))
    args.out.write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
