"""Q̂_V's errors as certified brackets on one fixed, stratified sample of pairs.

The sample: ``per_stratum`` states in each of ``STRATA``, uniform over the
truth's box (the headline: its fraction means the same in every env), inside
the kernel, in its shell just outside, and where LSS's first random steps go;
the truth's ``actions`` at each. Its states are drawn once per env and kernel
setting from a seeded generator, and stay fixed whatever grid labels them.

A pair's label comes from its one-step successor s' in the env:

- **certified viable**: s' does not fail, and some controller keeps it alive
  for ``checks.CHECK_SECONDS``: LQR, which knows nothing of V, or the
  synthesis or greedy controller of the labelling kernel or of a finer one;
- **probably non-viable**: not certified, and the labelling kernel calls s'
  non-viable (or s' fails);
- neither: uncertain.

So, as fractions of a stratum's pairs, Q̂_V's false-unsafe lies between the
pairs it refuses that are certified (a lower bound, whatever the kernel
misses) and those it refuses that are not probably non-viable; its false-safe
between the pairs it accepts that are probably non-viable and those it
accepts that are not certified (an upper bound).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax import evaluation
from safevf_jax.truth import hj
from safevf_jax.truth.checks import survival
from safevf_jax.truth.kernel import Kernel
from safevf_jax.truth.sampling import env_actions, kernel_states, visited_states

STRATA = ("uniform", "kernel", "shell", "visited")
BRACKET_STATES = 250
# The bounds of ``scores``, per stratum.
BOUNDS = ("false_unsafe_lo", "false_unsafe_hi", "false_safe_lo", "false_safe_hi")
# What defines a labelled sample beyond its kernels: a change must change every cache key.
SCHEME = "successor of each ACTION; certified by lqr, then synthesis and greedy of each kernel"


@dataclasses.dataclass(frozen=True)
class Bracket:
    """A labelled fixed sample: ``states`` [N, d] (physical) in ``strata``
    [N] (indices into ``STRATA``), each with the truth's ``actions``; ``certified``
    and ``nonviable`` (probably non-viable) [N, M]; ``obs`` [N, obs] and
    ``actions`` [M, A] as the env's critic reads them; the grids that drew
    (``points``) and labelled (``label_points``) it."""

    states: np.ndarray
    strata: np.ndarray
    certified: np.ndarray
    nonviable: np.ndarray
    obs: jax.Array
    actions: jax.Array
    points: int = 0
    label_points: int = 0

    def about(self) -> dict:
        """What ``results.json`` records of the sample beside the bounds: its
        grids, its size and each stratum's share of uncertain pairs."""
        uncertain = ~self.certified & ~self.nonviable
        return {
            "points": self.points,
            "label_points": self.label_points,
            "per_stratum": int(np.sum(self.strata == 0)),
            "actions": int(self.actions.shape[0]),
            "uncertain": {
                s: float(uncertain[self.strata == i].mean()) for i, s in enumerate(STRATA)
            },
        }


def draw_states(truth, kernel: Kernel, per_stratum: int) -> tuple[np.ndarray, np.ndarray]:
    """``per_stratum`` states of each of ``STRATA`` (seeded, so every call
    draws the same) and each state's stratum."""
    rng = np.random.default_rng(2)
    half = np.asarray(truth.limits, np.float32)
    states = np.concatenate([
        rng.uniform(-half, half, (per_stratum, len(half))).astype(np.float32),
        kernel_states(truth, kernel, rng, per_stratum, True),
        kernel_states(truth, kernel, rng, per_stratum, False),
        visited_states(truth, rng, per_stratum),
    ])  # fmt: skip
    return states, np.repeat(np.arange(len(STRATA)), per_stratum)


@functools.partial(jax.jit, static_argnames="truth")
def _successors(truth, states):
    return jax.vmap(lambda s: truth.successors(s, jnp.asarray(truth.actions)))(states)


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def label(
    truth, states, kernel: Kernel, witnesses=(), steps: int | None = None, *, report=_to_stderr
) -> tuple[np.ndarray, np.ndarray]:
    """``(certified, nonviable)`` [N, M] of every state's pairs with the
    ``actions``, by ``kernel`` and the controllers of it and of
    ``witnesses`` (finer kernels), each run ``steps`` env steps
    (``checks.CHECK_SECONDS`` if None). Each controller's simulations take
    seconds to minutes: ``report(line)`` hears, after each, how many
    successors are certified so far."""
    nxt, failed = _successors(truth, jnp.asarray(states, jnp.float32))
    flat = np.asarray(nxt).reshape(-1, states.shape[-1])
    alive = ~np.asarray(failed).reshape(-1)
    certified = alive.copy()
    start = time.perf_counter()

    def done(stage: str) -> None:
        seconds = time.perf_counter() - start
        report(f"  labelling: {stage}: {certified.sum()} of {alive.sum()} live successors "
               f"certified ({seconds:.0f} s)")  # fmt: skip

    certified[alive] = survival(truth, flat[alive], "lqr", steps=steps)
    done("lqr")
    for of in (kernel, *witnesses):
        for controller in ("synthesis", "greedy"):
            todo = alive & ~certified
            if todo.any():
                certified[todo] = survival(truth, flat[todo], controller, of, steps=steps)
            done(f"{controller} of the {of.shape[0]}-point kernel")
    called = alive & (np.asarray(kernel.value(jnp.asarray(flat))) > 0)
    shape = np.asarray(failed).shape
    return certified.reshape(shape), (~certified & ~called).reshape(shape)


def bracket(truth, points: int, horizon: float, label_points: int | None = None, *,
            witness_points: int = 0, per_stratum: int = BRACKET_STATES) -> Bracket:  # fmt: skip
    """The fixed sample drawn with ``truth``'s kernel at ``points``, labelled
    by its kernel at ``label_points`` (default ``points``), with the
    controllers of the kernel at ``witness_points`` too where given; cached."""
    label_points = points if label_points is None else label_points
    problem = truth.problem
    description = {
        "drawn": hj.description(problem.params, problem.box, points, horizon, problem.accuracy),
        "label_points": label_points,
        "witness_points": witness_points,
        "per_stratum": per_stratum,
        "scheme": SCHEME,
    }

    def compute():
        states, strata = draw_states(truth, truth.kernel(points, horizon), per_stratum)
        witnesses = [truth.kernel(witness_points, horizon)] if witness_points else []
        labeller = truth.kernel(label_points, horizon)
        certified, nonviable = label(truth, states, labeller, witnesses)
        return {"states": states, "strata": strata, "certified": certified,
                "nonviable": nonviable}  # fmt: skip

    arrays = hj.cached_arrays(f"{problem.name}-bracket", description, compute)
    states, strata = arrays["states"], arrays["strata"]
    certified, nonviable = arrays["certified"], arrays["nonviable"]
    obs = jax.vmap(truth.observe)(jnp.asarray(states))
    actions = env_actions(truth)
    return Bracket(states, strata, certified, nonviable, obs, actions, points, label_points)


def recheck(truth, sample: Bracket, kernel, seconds: float) -> dict:
    """How many of ``sample``'s certificates (each a controller keeping a
    successor alive for ``checks.CHECK_SECONDS``, ``kernel`` the one it was
    labelled by) still hold when the same controllers must keep it alive for
    ``seconds``: per stratum, the certified pairs and those that lose their
    certificate."""
    steps = round(seconds / truth.dt)
    longer, _ = label(truth, sample.states, kernel, steps=steps)
    lost = sample.certified & ~longer
    out = {}
    for i, stratum in enumerate(STRATA):
        rows = sample.strata == i
        certified, lost_here = int(sample.certified[rows].sum()), int(lost[rows].sum())
        out[stratum] = {
            "certified": certified,
            "lost": lost_here,
            "lost_share": lost_here / certified if certified else None,
        }
    per_stratum = int((sample.strata == 0).sum())
    points = int(kernel.values.shape[0])
    return {"points": points, "per_stratum": per_stratum, "seconds": seconds, "strata": out}


def validate_bracket_states(states) -> None:
    """A ValueError naming ``--bracket-states`` unless it is 0 (no bracket)
    or a positive integer."""
    if isinstance(states, bool) or not isinstance(states, int) or states < 0:
        raise ValueError(f"--bracket-states {states!r}: must be 0 (none) or a positive integer")


def study_bracket(truth, task) -> Bracket | None:
    """A study's sample, from its task settings ``truth_points``,
    ``truth_horizon`` and ``bracket_states``; None where either is 0."""
    if not task.truth_points or not task.bracket_states:
        return None
    return bracket(truth, task.truth_points, task.truth_horizon, per_stratum=task.bracket_states)


def scorer(sample: Bracket, q_hat):
    """``score(critic) -> scores``: one critic's bounds on ``sample``, with
    Q̂ = ``q_hat``; map it over the seeds."""

    def score(critic):
        return scores(
            evaluation.viable_set_estimate(critic, sample.obs, sample.actions, q_hat), sample
        )

    return score


def scores(accepted, sample: Bracket) -> dict:
    """Each stratum's bounds (``BOUNDS``) on Q̂_V's errors, from whether it
    accepts each pair (``accepted`` [N, M] bool): ``{f"{stratum}_{bound}"}``."""
    certified, nonviable = jnp.asarray(sample.certified), jnp.asarray(sample.nonviable)
    refused = ~accepted
    bounds = {
        "false_unsafe_lo": refused & certified,
        "false_unsafe_hi": refused & ~nonviable,
        "false_safe_lo": accepted & nonviable,
        "false_safe_hi": accepted & ~certified,
    }
    out = {}
    for i, stratum in enumerate(STRATA):
        rows = jnp.asarray(sample.strata == i)
        for name in BOUNDS:
            out[f"{stratum}_{name}"] = jnp.sum(bounds[name] * rows[:, None]) / (
                jnp.sum(rows) * accepted.shape[1]
            )
    return out


def label_change(a: Bracket, b: Bracket) -> dict:
    """Per stratum, the fraction of pairs whose certified or probably
    non-viable label differs between two labellings of one sample: no bound of
    ``scores`` moves by more, for any Q̂_V."""
    if not np.array_equal(a.states, b.states):
        raise ValueError("the two brackets label different samples")
    changed = (a.certified != b.certified) | (a.nonviable != b.nonviable)
    return {
        s: float(changed[a.strata == i].mean())
        for i, s in enumerate(STRATA)
        if (a.strata == i).any()
    }
