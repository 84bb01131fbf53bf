"""Ground-truth Q_V from a Hamilton-Jacobi viability kernel, and the checks of
that kernel in its env.

A ``KernelTruth`` is what an env offers: its cached kernel, the box that the
checks draw states from, its one-step successors and a way to run it. From
it, ``sample_ground_truth`` gives a study's fixed sample of Q_V = {(s, a): the env's
one-step successor of (s, a) does not fail and the kernel's V, interpolated
there, is positive}, and ``check_command`` the command line that solves the
kernel and checks it: its convergence over the horizon, its difference from a
kernel at another resolution, and simulations from states it calls viable and
non-viable under a controller of V (``check_controllers``), with a saturated
LQR controller, and optionally a finer kernel's, as witnesses.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.reachability import Kernel
from safevf_jax.study import check_controllers
from safevf_jax.study.check_controllers import ACTIONS, CONTROLLERS
from safevf_jax.study.phases import GroundTruth

# States just outside the kernel: V in (-SHELL, 0].
SHELL = 0.1
# How long the simulation checks run.
CHECK_SECONDS = 10.0
# The LQR witness runs from this many uniform states per check sample: all of
# them would cost an MJX env far more than the checks themselves.
WITNESS_DRAWS = 4


@dataclasses.dataclass(frozen=True)
class KernelTruth:
    """An env with a viability kernel, for its ground truth and checks.

    States are the kernel's coordinates; an env "carry" is whatever the env
    steps (the state itself, or a Brax ``State``).

    Attributes:
      name: the env, for messages.
      kernel: ``(points, horizon) -> Kernel``, solved once and cached.
      limits: half-widths of the box the checks draw states from: the failure
        limits and the kernel's velocity bounds.
      successors: ``(state, actions [M]) -> (next [M, d], failed [M])``, the
        env's one-step successors of one state: Q_V's.
      predict: the same, for the greedy controller's choice at every step of
        a simulation (a faster copy of the env's step; ``successors`` if None).
      reset: ``state -> carry``, the env at a state.
      step: ``(carry, action) -> (carry, failed)``, one env step.
      state: ``carry -> state``.
      start: ``key -> carry``, LSS's random start.
      lqr: ``state -> action``, a saturated LQR controller of the upright
        linearisation, which knows nothing of V.
      observe: ``state -> obs``, the env's observation of a state.
      at_rest: ``(x, theta, theta_dot) -> state`` arrays, the cart at rest, for
        the (θ, θ̇) slices.
      dt: seconds per env step.
      points, horizon: the default grid's points per axis and seconds solved.
      rate: ``(state, action) -> ds/dt``, the kernel's continuous-time
        dynamics, for the synthesis controller (none without it).
    """

    name: str
    kernel: Callable[[int, float], Kernel]
    limits: np.ndarray
    successors: Callable
    reset: Callable
    step: Callable
    state: Callable
    start: Callable
    lqr: Callable
    observe: Callable
    at_rest: Callable
    dt: float
    points: int
    horizon: float
    predict: Callable | None = None
    rate: Callable | None = None

    @property
    def check_steps(self) -> int:
        return round(CHECK_SECONDS / self.dt)


def validate_truth_settings(points, horizon) -> None:
    """A ValueError naming ``--truth-points`` or ``--truth-horizon`` unless
    ``points`` is 0 (no ground truth) or an integer >= 5 and ``horizon`` at
    least a second."""
    if isinstance(points, bool) or not isinstance(points, int) or not (points == 0 or points >= 5):
        raise ValueError(f"--truth-points {points!r}: must be 0 (none) or an integer >= 5")
    if not horizon >= 1.0:
        raise ValueError(f"--truth-horizon {horizon!r}: must be >= 1 second")


def successor_values(truth: KernelTruth, kernel: Kernel, states, actions=ACTIONS):
    """V at each (state, action)'s one-step successor in the env, -1 where it
    fails: [N, M]."""

    def one(state):
        nxt, failed = truth.successors(state, jnp.asarray(actions))
        return jnp.where(failed, -1.0, kernel.value(nxt))

    return jax.jit(jax.vmap(one))(jnp.asarray(states, jnp.float32))


def uniform_rounds(truth: KernelTruth, kernel: Kernel, rng, n: int, where: str):
    """Rounds of 100,000 states uniform over ``truth.limits``, each with V at
    them; after 100 rounds, a ValueError saying that fewer than ``n`` states
    lie ``where``."""
    half = np.asarray(truth.limits, np.float32)
    for _ in range(100):
        draws = rng.uniform(-half, half, (100_000, len(half))).astype(np.float32)
        yield draws, np.asarray(kernel.value(jnp.asarray(draws)))
    raise ValueError(f"fewer than {n} of 10,000,000 uniform {truth.name} states lie {where}: "
                     f"is the grid ({kernel.shape}) too coarse?")  # fmt: skip


def kernel_states(truth: KernelTruth, kernel: Kernel, rng, n: int, inside: bool) -> np.ndarray:
    """``n`` states uniform over the kernel (``inside``) or over its shell
    just outside it, within ``truth.limits``."""
    found = []
    where = "inside the kernel" if inside else "in its shell"
    for draws, v in uniform_rounds(truth, kernel, rng, n, where):
        found.append(draws[v > 0 if inside else (v <= 0) & (v > -SHELL)])
        if sum(len(f) for f in found) >= n:
            return np.concatenate(found)[:n]


def visited_states(truth: KernelTruth, rng, n: int, length: int = 1_000) -> np.ndarray:
    """``n`` states that LSS's first, uniformly random steps visit: episodes of
    random actions from its random starts, each until it fails."""
    episodes = max(n // 20, 1)
    keys = jax.random.split(jax.random.PRNGKey(int(rng.integers(2**31))), episodes)

    def episode(key):
        k_start, k_actions = jax.random.split(key)
        actions = jax.random.uniform(k_actions, (length,), minval=-1.0, maxval=1.0)

        def step(carry, action):
            env, alive = carry
            nxt, failed = truth.step(env, action)
            return (nxt, alive & ~failed), (truth.state(env), alive)

        _, (states, alive) = jax.lax.scan(step, (truth.start(k_start), jnp.bool_(True)), actions)
        return states, alive

    states, alive = jax.jit(jax.vmap(episode))(keys)
    pool = np.asarray(states)[np.asarray(alive)]
    return pool[rng.choice(len(pool), size=n, replace=len(pool) < n)]


def sample_ground_truth(truth: KernelTruth, points: int, horizon: float):
    """Q_V on a study's fixed sample of pairs: the 21 ``ACTIONS`` at each of
    1,000 states inside the kernel, 1,000 in the shell just outside it, where
    Q̂_V's errors lie, and 2,000 that LSS's random first steps visit; seeded,
    so every run scores the same pairs."""
    kernel = truth.kernel(points, horizon)
    rng = np.random.default_rng(0)
    states = np.concatenate([
        kernel_states(truth, kernel, rng, 1_000, True),
        kernel_states(truth, kernel, rng, 1_000, False),
        visited_states(truth, rng, 2_000),
    ])  # fmt: skip
    q_v = np.asarray(successor_values(truth, kernel, states) > 0)
    obs = jax.vmap(truth.observe)(jnp.asarray(states))
    return GroundTruth(q_v, obs, jnp.asarray(ACTIONS)[:, None])


def slice_kernel(truth: KernelTruth, kernel: Kernel, slice_x, theta, theta_dot) -> np.ndarray:
    """S_V on (θ, θ̇) slices, the cart at rest at each of ``slice_x``: bool
    [len(slice_x), θ, θ̇]."""
    th, th_dot = np.meshgrid(theta, theta_dot, indexing="ij")
    out = []
    for x in slice_x:
        states = truth.at_rest(np.full_like(th, x), th, th_dot)
        out.append(np.asarray(kernel.value(jnp.asarray(states, jnp.float32))) > 0)
    return np.stack(out)


def survival(truth: KernelTruth, states, controller, steps: int | None = None) -> np.ndarray:
    """Whether each of ``states`` is still alive after ``steps`` env steps
    (``truth.check_steps`` if None) under ``controller(state) -> action``."""
    steps = truth.check_steps if steps is None else steps

    def run(state):
        def body(carry, _):
            env, alive = carry
            nxt, failed = truth.step(env, controller(truth.state(env)))
            return (nxt, alive & ~failed), None

        (_, alive), _ = jax.lax.scan(
            body, (truth.reset(state), jnp.bool_(True)), None, length=steps
        )
        return alive

    return np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(states, jnp.float32)))


def rate_interval(hits: int, n: int) -> str:
    """A rate with its 95 % Wilson interval."""
    p, z = hits / n, 1.96
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return f"{p:.4f} [{centre - half:.4f}, {centre + half:.4f}] ({hits} of {n})"


def kernel_value_in_chunks(kernel: Kernel, states, chunk: int = 200_000):
    flat = states.reshape(-1, states.shape[-1])
    parts = [np.asarray(kernel.value(jnp.asarray(flat[i : i + chunk])))
             for i in range(0, len(flat), chunk)]  # fmt: skip
    return np.concatenate(parts).reshape(states.shape[:-1])


def symmetric_difference(kernel: Kernel, other: Kernel) -> float:
    """The volume where two kernels disagree, as a fraction of ``kernel``'s,
    on ``kernel``'s grid nodes (``other``'s V interpolated there)."""
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(kernel.lo, kernel.hi, kernel.shape,
                                                        strict=True)]  # fmt: skip
    states = np.stack(np.meshgrid(*axes, indexing="ij"), -1).astype(np.float32)
    mine = kernel.values > 0
    theirs = np.asarray(kernel_value_in_chunks(other, states)) > 0
    return float((mine != theirs).sum() / max(mine.sum(), 1))


def uniform_draws(truth: KernelTruth, kernel: Kernel, rng, n: int):
    """States uniform over ``truth.limits`` until at least ``n`` lie on each
    side of the kernel's boundary; and whether the kernel calls each viable."""
    draws, called = [], []
    for d, v in uniform_rounds(truth, kernel, rng, n, "on each side of the kernel"):
        draws.append(d)
        called.append(v > 0)
        viable = np.concatenate(called)
        if min(viable.sum(), (~viable).sum()) >= n:
            return np.concatenate(draws), viable


def convergence(kernel: Kernel, points: int, horizon: float) -> dict:
    return {
        "points": points,
        "horizon_s": horizon,
        "solve_s": float(kernel.wall_s),
        "volume_over_horizon": dict(
            zip(kernel.times.tolist(), kernel.volumes.tolist(), strict=True)
        ),
        "shrink_last_second": kernel.shrink_per_second(),
        "value_change_last_second": float(kernel.change[-1]),
    }


def simulation_checks(
    truth: KernelTruth,
    kernel: Kernel,
    samples: int,
    report=print,
    hold: int = 1,
    controller_name: str = "greedy",
    witness: Kernel | None = None,
) -> dict:
    """The simulation checks, each rate with its interval: of ``samples``
    uniform states the kernel calls viable, how many the controller
    (``check_controllers.controller(controller_name)``, the greedy one
    looking ``hold`` steps ahead) keeps alive for 10 s, and of those it
    loses, how many LQR keeps: the controller's fault, not the kernel's; of
    as many called non-viable, and of as many in the shell, how many fail
    under it; of the LQR controller's survivors from the first
    ``WITNESS_DRAWS * samples`` uniform states, how many the kernel calls
    viable. With a ``witness`` kernel, the same kind of controller of its V
    runs from the same viable and non-viable states, and what any controller
    keeps alive bounds the kernel's errors: a state kept alive is viable for
    10 s, whatever V says. ``report(dict)`` sees each figure as it comes."""
    out = {"controller": controller_name}

    def add(**figures):
        out.update(figures)
        report(figures)

    def kept_rate(alive):
        return rate_interval(int(alive.sum()), len(alive))

    rng = np.random.default_rng(1)
    draws, called = uniform_draws(truth, kernel, rng, samples)
    witnessed = slice(0, WITNESS_DRAWS * samples)
    kept = survival(truth, draws[witnessed], truth.lqr)
    add(lqr_alive_called_viable=rate_interval(int((kept & called[witnessed]).sum()),
                                              int(kept.sum())),
        lqr_alive_fraction_of_limits=float(kept.mean()))  # fmt: skip
    act = check_controllers.controller(controller_name, truth, kernel, hold)
    viable, nonviable = draws[called][:samples], draws[~called][:samples]
    alive = np.array(survival(truth, viable, act))
    add(viable_kept_alive=kept_rate(alive))
    any_viable = alive.copy()
    if not alive.all():
        rescued = survival(truth, viable[~alive], truth.lqr)
        any_viable[~alive] = rescued
        add(lost_lqr_kept=kept_rate(rescued))
    alive_nonviable = survival(truth, nonviable, act)
    add(nonviable_failed=kept_rate(~alive_nonviable))
    shell = kernel_states(truth, kernel, rng, samples, False)
    add(shell_failed=kept_rate(~survival(truth, shell, act)))
    if witness is not None:
        witness_act = check_controllers.controller(controller_name, truth, witness, hold)
        by_witness = survival(truth, viable, witness_act)
        by_witness_nonviable = survival(truth, nonviable, witness_act)
        add(witness_kept_viable=kept_rate(by_witness),
            witness_kept_nonviable=kept_rate(by_witness_nonviable),
            viable_kept_by_any=kept_rate(any_viable | by_witness),
            nonviable_kept_by_any=kept_rate(alive_nonviable | by_witness_nonviable
                                            | survival(truth, nonviable, truth.lqr)))  # fmt: skip
    return out


def check_command(truth: KernelTruth, argv=None, *, prog: str, description: str) -> int:
    """The command line that solves (or loads) ``truth``'s kernel, prints its
    convergence, optionally its difference from another resolution, and the
    simulation checks, as JSON."""
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=truth.points, help="grid points per axis")
    parser.add_argument(
        "--horizon", type=float, default=truth.horizon, help="seconds solved backwards"
    )
    parser.add_argument(
        "--check-points", type=int, default=0, help="also solve this resolution, compare (0: no)"
    )
    parser.add_argument("--samples", type=int, default=10_000, help="states per simulation check")
    parser.add_argument(
        "--controller", choices=CONTROLLERS, default="greedy", help="the checks' controller"
    )
    parser.add_argument(
        "--hold", type=int, default=1, help="steps the greedy controller looks ahead"
    )
    parser.add_argument(
        "--witness-points", type=int, default=0,
        help="also run this resolution's controller from the same states (0: no)",
    )  # fmt: skip
    parser.add_argument(
        "--witness-horizon", type=float, default=None, help="its horizon (default: --horizon)"
    )
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    args = parser.parse_args(argv)
    for flag, value, least in (
        ("--points", args.points, 5), ("--samples", args.samples, 1), ("--hold", args.hold, 1)
    ):  # fmt: skip
        if value < least:
            parser.error(f"{flag} {value}: must be at least {least}")
    for flag, value in (("--check-points", args.check_points),
                        ("--witness-points", args.witness_points)):  # fmt: skip
        if value and value < 5:
            parser.error(f"{flag} {value}: must be 0 (none) or at least 5")
    if args.hold != 1 and args.controller != "greedy":
        parser.error(f"--hold {args.hold}: only the greedy controller holds actions")
    if args.controller == "synthesis" and truth.rate is None:
        parser.error(f"the {truth.name} truth has no rate: no synthesis controller")
    witness_horizon = args.horizon if args.witness_horizon is None else args.witness_horizon
    for flag, value in (("--horizon", args.horizon), ("--witness-horizon", witness_horizon)):
        if not value >= 1.0:
            parser.error(f"{flag} {value}: must be at least 1 second")
    kernel = truth.kernel(args.points, args.horizon)
    report = convergence(kernel, args.points, args.horizon)
    if args.check_points:
        other = truth.kernel(args.check_points, args.horizon)
        report["check_points"] = args.check_points
        report["check_volume"] = float(other.volumes[-1])
        report["symmetric_difference"] = symmetric_difference(kernel, other)
    report["hold"] = args.hold
    witness = None
    if args.witness_points:
        witness = truth.kernel(args.witness_points, witness_horizon)
        report["witness"] = {"points": args.witness_points, "horizon_s": witness_horizon}
    print(json.dumps(report, indent=2), flush=True)
    report |= simulation_checks(
        truth, kernel, args.samples, report=lambda f: print(json.dumps(f), flush=True),
        hold=args.hold, controller_name=args.controller, witness=witness,
    )  # fmt: skip
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)
    return 0
