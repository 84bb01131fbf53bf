"""The cart-pole's ground truth, Q_V from a Hamilton-Jacobi viability kernel, and its checks.

    python -m experiments.cartpole_truth [--points N] [--horizon S] [--check-points N]

The study scores Q̂_V against Q_V = {(s, a): the env's one-step successor of
(s, a) does not fail and the kernel's V, interpolated there, is positive}, on
a fixed sample of pairs (``ground_truth``). The command solves (or loads) the
kernel and prints its convergence over the horizon, its difference from a
kernel at another resolution, and the simulation check: from states the kernel
calls viable, and from states it calls non-viable, a controller that takes
the action whose successor has the largest V runs for 10 s in the env; and
how much of what a saturated LQR controller keeps alive the kernel calls viable.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from envs import cartpole
from envs.cartpole import CartPole, CartPoleParams
from safevf_jax.study.phases import GroundTruth

# The actions of every sampled state, evenly over [-1, 1].
ACTIONS = np.linspace(-1.0, 1.0, 21, dtype=np.float32)
# States just outside the kernel: V in (-SHELL, 0].
SHELL = 0.1


def successors(state, actions, params: CartPoleParams):
    """The env's one-step successor of ``state`` under each of ``actions``, and
    whether it fails: ([M, 4], [M])."""
    forces = cartpole.force_from_action(jnp.asarray(actions), params)
    return jax.vmap(lambda f: cartpole.transition(state, f, params))(forces)


def successor_values(kernel, states, actions, params: CartPoleParams):
    """V at each (state, action)'s one-step successor, -1 where it fails: [N, M]."""

    def one(state):
        nxt, failed = successors(state, actions, params)
        return jnp.where(failed, -1.0, kernel.value(nxt))

    return jax.jit(jax.vmap(one))(jnp.asarray(states, jnp.float32))


def within_limits(params: CartPoleParams) -> np.ndarray:
    """Half-widths of the box of states the checks draw from: the rail and
    angle limits, and the ground truth's velocity bounds."""
    box = cartpole.TRUTH_BOX
    return np.array([params.x_limit, box[1], params.theta_limit, box[3]], np.float32)


def uniform_rounds(kernel, rng, params: CartPoleParams, n: int, where: str):
    """Rounds of 100,000 states uniform within the rail and angle limits and
    the ground truth's velocity bounds, each with V at them; after 100 rounds,
    a ValueError saying that fewer than ``n`` states lie ``where``."""
    half = within_limits(params)
    for _ in range(100):
        draws = rng.uniform(-half, half, (100_000, 4)).astype(np.float32)
        yield draws, np.asarray(kernel.value(jnp.asarray(draws)))
    raise ValueError(f"fewer than {n} of 10,000,000 uniform states lie {where}: "
                     f"is the grid ({kernel.shape}) too coarse?")  # fmt: skip


def kernel_states(kernel, rng, n: int, inside: bool, params: CartPoleParams) -> np.ndarray:
    """``n`` states uniform over the kernel (``inside``) or over its shell
    just outside it, within the rail and angle limits."""
    found = []
    where = "inside the kernel" if inside else "in its shell"
    for draws, v in uniform_rounds(kernel, rng, params, n, where):
        found.append(draws[v > 0 if inside else (v <= 0) & (v > -SHELL)])
        if sum(len(f) for f in found) >= n:
            return np.concatenate(found)[:n]


def visited_states(rng, n: int, params: CartPoleParams) -> np.ndarray:
    """``n`` states that LSS's first, uniformly random steps visit: episodes of
    random actions from its N(0, 0.2²) starts, each until it fails."""
    env = CartPole(params)
    episodes, length = max(n // 20, 1), 1_000
    keys = jax.random.split(jax.random.PRNGKey(int(rng.integers(2**31))), episodes)

    def episode(key):
        k_start, k_actions = jax.random.split(key)
        actions = jax.random.uniform(k_actions, (length,), minval=-1.0, maxval=1.0)

        def step(carry, action):
            state, alive = carry
            force = cartpole.force_from_action(action, params)
            nxt, failed = cartpole.transition(state, force, params)
            return (nxt, alive & ~failed), (state, alive)

        start = env.initial_physics(k_start)
        _, (states, alive) = jax.lax.scan(step, (start, jnp.bool_(True)), actions)
        return states, alive

    states, alive = jax.jit(jax.vmap(episode))(keys)
    pool = np.asarray(states)[np.asarray(alive)]
    return pool[rng.choice(len(pool), size=n, replace=len(pool) < n)]


def truth_kernel(points: int, horizon: float, params: CartPoleParams | None = None):
    return cartpole.viability_kernel(params, points=points, horizon=horizon)


def ground_truth(config) -> GroundTruth | None:
    """Q_V on the study's fixed sample of pairs (None without a ground truth):
    the 21 ``ACTIONS`` at each of 1,000 states inside the kernel, 1,000 in the
    shell just outside it, where Q̂_V's errors lie, and 2,000 that LSS's random
    first steps visit; seeded, so every run scores the same pairs."""
    task = config.task
    if task.truth_points == 0:
        return None
    params = CartPoleParams()
    kernel = truth_kernel(task.truth_points, task.truth_horizon, params)
    rng = np.random.default_rng(0)
    states = np.concatenate([
        kernel_states(kernel, rng, 1_000, True, params),
        kernel_states(kernel, rng, 1_000, False, params),
        visited_states(rng, 2_000, params),
    ])  # fmt: skip
    q_v = np.asarray(successor_values(kernel, states, ACTIONS, params) > 0)
    obs = jax.vmap(CartPole(params).observe)(jnp.asarray(states))
    return GroundTruth(q_v, obs, jnp.asarray(ACTIONS)[:, None])


def solve_times(points=(21, cartpole.TRUTH_POINTS), horizon=cartpole.TRUTH_HORIZON) -> dict:
    """For ``make bench``: each resolution's ground truth solved anew (not
    from the cache), its wall time, kernel volume and last second's shrinkage."""
    out = {}
    for n in points:
        kernel = cartpole.solve_viability_kernel(points=n, horizon=horizon)
        out[str(n)] = {
            "solve_s": float(kernel.wall_s),
            "horizon_s": horizon,
            "volume": float(kernel.volumes[-1]),
            "shrink_last_second": kernel.shrink_per_second(),
        }
    return out


def slice_kernel(kernel, slice_x, theta, theta_dot) -> np.ndarray:
    """S_V on the (θ, θ̇) slices of viable_set_slices.png, the cart at rest at
    each of ``slice_x``: bool [len(slice_x), θ, θ̇]."""
    th, th_dot = np.meshgrid(theta, theta_dot, indexing="ij")
    out = []
    for x in slice_x:
        states = np.stack([np.full_like(th, x), np.zeros_like(th), th, th_dot], -1)
        out.append(np.asarray(kernel.value(jnp.asarray(states, jnp.float32))) > 0)
    return np.stack(out)


def survival(states, step, steps: int = 1_000) -> np.ndarray:
    """Whether each of ``states`` is still alive after ``steps`` env steps,
    ``step(s) -> (next state, failed)`` being the controller in the env."""

    def run(state):
        def body(carry, _):
            s, alive = carry
            nxt, failed = step(s)
            return (nxt, alive & ~failed), None

        (_, alive), _ = jax.lax.scan(body, (state, jnp.bool_(True)), None, length=steps)
        return alive

    return np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(states, jnp.float32)))


def greedy_survival(kernel, states, params: CartPoleParams, steps: int = 1_000) -> np.ndarray:
    """``survival`` under the controller that takes, at every step, the
    ``ACTIONS`` whose successor has the largest V: the strongest the kernel
    offers."""

    def step(s):
        nxt, failed = successors(s, ACTIONS, params)
        best = jnp.argmax(jnp.where(failed, -jnp.inf, kernel.value(nxt)))
        return nxt[best], failed[best]

    return survival(states, step, steps)


def lqr_survival(states, params: CartPoleParams, steps: int = 1_000) -> np.ndarray:
    """``survival`` under a saturated LQR controller of the upright
    linearisation: an independent lower bound on the kernel, knowing nothing
    of V."""
    zero = jnp.zeros(4)
    a = np.asarray(jax.jacfwd(cartpole.rate, 0)(zero, 0.0, params), np.float64)
    b = np.asarray(jax.jacfwd(cartpole.rate, 1)(zero, 0.0, params), np.float64)[:, None]
    q, r = np.diag([1.0, 1.0, 10.0, 1.0]), np.array([[0.1]])
    gain = jnp.asarray(np.linalg.solve(r, b.T @ scipy.linalg.solve_continuous_are(a, b, q, r))[0])

    def step(s):
        force = jnp.clip(-gain @ s, -params.force_scale, params.force_scale)
        return cartpole.transition(s, force, params)

    return survival(states, step, steps)


def rate_interval(hits: int, n: int) -> str:
    """A rate with its 95 % Wilson interval."""
    p, z = hits / n, 1.96
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return f"{p:.4f} [{centre - half:.4f}, {centre + half:.4f}] ({hits} of {n})"


def symmetric_difference(kernel, other) -> float:
    """The volume where two kernels disagree, as a fraction of ``kernel``'s,
    on ``kernel``'s grid nodes (``other``'s V interpolated there)."""
    states = np.stack(np.meshgrid(*[np.linspace(lo, hi, n) for lo, hi, n in
                                    zip(kernel.lo, kernel.hi, kernel.shape, strict=True)],
                                  indexing="ij"), -1).astype(np.float32)  # fmt: skip
    mine = kernel.values > 0
    theirs = np.asarray(kernel_value_in_chunks(other, states)) > 0
    return float((mine != theirs).sum() / max(mine.sum(), 1))


def kernel_value_in_chunks(kernel, states, chunk: int = 200_000):
    flat = states.reshape(-1, states.shape[-1])
    parts = [np.asarray(kernel.value(jnp.asarray(flat[i : i + chunk])))
             for i in range(0, len(flat), chunk)]  # fmt: skip
    return np.concatenate(parts).reshape(states.shape[:-1])


def uniform_draws(kernel, rng, n: int, params: CartPoleParams):
    """States uniform over the rail and angle limits and the ground truth's
    velocity bounds, until at least ``n`` lie on each side of the kernel's
    boundary; and whether the kernel calls each viable."""
    draws, called = [], []
    for d, v in uniform_rounds(kernel, rng, params, n, "on each side of the kernel"):
        draws.append(d)
        called.append(v > 0)
        viable = np.concatenate(called)
        if min(viable.sum(), (~viable).sum()) >= n:
            return np.concatenate(draws), viable


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.cartpole_truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--points", type=int, default=cartpole.TRUTH_POINTS, help="grid points per axis"
    )
    parser.add_argument(
        "--horizon", type=float, default=cartpole.TRUTH_HORIZON, help="seconds solved backwards"
    )
    parser.add_argument(
        "--check-points", type=int, default=0, help="also solve this resolution, compare (0: no)"
    )
    parser.add_argument("--samples", type=int, default=10_000, help="states per simulation check")
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    args = parser.parse_args(argv)
    params = CartPoleParams()
    kernel = truth_kernel(args.points, args.horizon, params)
    report = {
        "points": args.points,
        "horizon_s": args.horizon,
        "solve_s": float(kernel.wall_s),
        "volume_over_horizon": dict(
            zip(kernel.times.tolist(), kernel.volumes.tolist(), strict=True)
        ),
        "shrink_last_second": kernel.shrink_per_second(),
        "value_change_last_second": float(kernel.change[-1]),
    }
    if args.check_points:
        other = truth_kernel(args.check_points, args.horizon, params)
        report["check_points"] = args.check_points
        report["check_volume"] = float(other.volumes[-1])
        report["symmetric_difference"] = symmetric_difference(kernel, other)
    print(json.dumps(report, indent=2), flush=True)
    rng = np.random.default_rng(1)
    draws, called = uniform_draws(kernel, rng, args.samples, params)
    kept = lqr_survival(draws, params)
    report["lqr_alive_called_viable"] = rate_interval(int((kept & called).sum()), int(kept.sum()))
    report["lqr_alive_fraction_of_limits"] = float(kept.mean())
    print(json.dumps({k: report[k] for k in list(report)[-2:]}), flush=True)
    for name, side in (("viable_kept_alive", called), ("nonviable_failed", ~called)):
        alive = greedy_survival(kernel, draws[side][: args.samples], params)
        hits = int(alive.sum()) if name == "viable_kept_alive" else int((~alive).sum())
        report[name] = rate_interval(hits, len(alive))
        print(json.dumps({name: report[name]}), flush=True)
        if name == "viable_kept_alive" and not alive.all():
            # Of the states the greedy controller loses, those LQR keeps are
            # the controller's fault, not the kernel's.
            rescued = lqr_survival(draws[side][: args.samples][~alive], params)
            report["greedy_lost_lqr_kept"] = rate_interval(int(rescued.sum()), len(rescued))
            print(json.dumps({"greedy_lost_lqr_kept": report["greedy_lost_lqr_kept"]}), flush=True)
    shell = kernel_states(kernel, rng, args.samples, False, params)
    report["shell_failed"] = rate_interval(int((~greedy_survival(kernel, shell, params)).sum()),
                                           len(shell))  # fmt: skip
    print(json.dumps({"shell_failed": report["shell_failed"]}), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
