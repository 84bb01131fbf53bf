"""The checks of a viability kernel: its convergence, its difference from
another resolution, and simulations in its env.

From states the kernel calls viable, from states it calls non-viable and from
its shell, a controller of V (``controllers``) runs for 10 s in the env; a
saturated LQR controller, and optionally a finer kernel's controller, are
witnesses: a state that any controller keeps alive is viable for 10 s,
whatever V says.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.truth import controllers
from safevf_jax.truth.kernel import Kernel
from safevf_jax.truth.sampling import kernel_states, uniform_rounds

# How long the simulation checks run.
CHECK_SECONDS = 10.0
# The LQR witness runs from this many uniform states per check sample: all of
# them would cost an MJX env far more than the checks themselves.
WITNESS_DRAWS = 4


@functools.partial(jax.jit, static_argnames=("truth", "controller", "hold", "steps"))
def _alive(truth, kernel, states, controller: str, *, hold: int, steps: int):
    def run(state):
        def body(carry, _):
            env, alive = carry
            act = controllers.action(controller, truth, kernel, truth.state(env), hold)
            nxt, failed = truth.step(env, act)
            return (nxt, alive & ~failed), None

        (_, alive), _ = jax.lax.scan(
            body, (truth.reset(state), jnp.bool_(True)), None, length=steps
        )
        return alive

    return jax.vmap(run)(states)


def survival(
    truth, states, controller: str, kernel: Kernel | None = None, *, hold: int = 1, steps=None
) -> np.ndarray:
    """Whether each of ``states`` is still alive after ``steps`` env steps
    (``CHECK_SECONDS`` if None) under the controller called ``controller``
    (``controllers.action``) of ``kernel``'s V."""
    steps = round(CHECK_SECONDS / truth.dt) if steps is None else steps
    states = jnp.asarray(states, jnp.float32)
    return np.asarray(_alive(truth, kernel, states, controller, hold=hold, steps=steps))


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


def uniform_draws(truth, kernel: Kernel, rng, n: int):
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
    truth,
    kernel: Kernel,
    samples: int,
    *,
    report=print,
    hold: int = 1,
    controller_name: str = "greedy",
    witness: Kernel | None = None,
) -> dict:
    """The simulation checks, each rate with its interval: of ``samples``
    uniform states the kernel calls viable, how many the controller
    (``controllers.action(controller_name)``, the greedy one looking
    ``hold`` steps ahead) keeps alive for 10 s, and of those it loses, how
    many LQR keeps: the controller's fault, not the kernel's; of as many
    called non-viable, and of as many in the shell, how many fail under it;
    of the LQR controller's survivors from the first ``WITNESS_DRAWS *
    samples`` uniform states, how many the kernel calls viable. With a
    ``witness`` kernel, the same kind of controller of its V runs from the
    same viable and non-viable states, and what any controller keeps alive
    bounds the kernel's errors. ``report(dict)`` sees each figure as it
    comes."""
    out = {"controller": controller_name}

    def add(**figures):
        out.update(figures)
        report(figures)

    def kept_rate(alive):
        return rate_interval(int(alive.sum()), len(alive))

    def alive_under(states, of=kernel):
        return survival(truth, states, controller_name, of, hold=hold)

    def alive_under_lqr(states):
        return survival(truth, states, "lqr")

    rng = np.random.default_rng(1)
    draws, called = uniform_draws(truth, kernel, rng, samples)
    witnessed = slice(0, WITNESS_DRAWS * samples)
    kept = alive_under_lqr(draws[witnessed])
    add(lqr_alive_called_viable=rate_interval(int((kept & called[witnessed]).sum()),
                                              int(kept.sum())),
        lqr_alive_fraction_of_limits=float(kept.mean()))  # fmt: skip
    viable, nonviable = draws[called][:samples], draws[~called][:samples]
    alive = np.array(alive_under(viable))
    add(viable_kept_alive=kept_rate(alive))
    any_viable = alive.copy()
    if not alive.all():
        rescued = alive_under_lqr(viable[~alive])
        any_viable[~alive] = rescued
        add(lost_lqr_kept=kept_rate(rescued))
    alive_nonviable = alive_under(nonviable)
    add(nonviable_failed=kept_rate(~alive_nonviable))
    shell = kernel_states(truth, kernel, rng, samples, False)
    add(shell_failed=kept_rate(~alive_under(shell)))
    if witness is not None:
        by_witness = alive_under(viable, witness)
        by_witness_nonviable = alive_under(nonviable, witness)
        add(witness_kept_viable=kept_rate(by_witness),
            witness_kept_nonviable=kept_rate(by_witness_nonviable),
            viable_kept_by_any=kept_rate(any_viable | by_witness),
            nonviable_kept_by_any=kept_rate(alive_nonviable | by_witness_nonviable
                                            | alive_under_lqr(nonviable)))  # fmt: skip
    return out
