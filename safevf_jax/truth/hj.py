"""Viability kernels by Hamilton-Jacobi reachability, solved once and cached.

``viability_kernel`` solves the avoid problem of a continuous-time system
whose rate is affine in its control, with ``hj_reachability``: the value
V(s) = max over controls of min over time of the failure margin, whose
positive set is the viability kernel S_V. A ``BoxProblem`` is an env's such
problem with one bounded force on a box centred on the origin, and
``box_kernel`` its kernel at a resolution, from the cache (``cached``) when
solved before.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.truth.kernel import Kernel

ACCURACIES = ("low", "medium", "high", "very_high")


class _ControlAffine(hj.ControlAndDisturbanceAffineDynamics):
    """``rate(state, control)``, affine in the control, as hj_reachability
    dynamics: the drift is the rate at zero control and the control Jacobian
    its derivative, both exact for an affine rate. The control maximises the
    value (it avoids failure); there is no disturbance."""

    def __init__(self, rate: Callable, control_lo, control_hi):
        lo, hi = jnp.asarray(control_lo, jnp.float32), jnp.asarray(control_hi, jnp.float32)
        super().__init__("max", "min", hj.sets.Box(lo, hi), hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))
        self.rate = rate
        self._zero = jnp.zeros_like(lo)

    def open_loop_dynamics(self, state, time):
        return self.rate(state, self._zero)

    def control_jacobian(self, state, time):
        return jax.jacfwd(self.rate, argnums=1)(state, self._zero)

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((state.shape[0], 1))


def viability_kernel(
    rate: Callable,
    margin: Callable,
    *,
    control_lo,
    control_hi,
    lo,
    hi,
    shape,
    horizon: float,
    step: float = 0.5,
    accuracy: str = "medium",
) -> Kernel:
    """The viability kernel of ``ds/dt = rate(s, u)``, u in [control_lo,
    control_hi], whose failure set is {margin(s) <= 0}, on a grid of ``shape``
    points over the box [lo, hi], solved backwards for ``horizon`` seconds.

    The box must contain the failure boundary and the whole kernel with room
    to spare: its faces extrapolate the value."""
    if accuracy not in ACCURACIES:
        raise ValueError(f"accuracy={accuracy!r}: allowed {', '.join(ACCURACIES)}")
    if horizon < 1.0 or step <= 0:
        raise ValueError(f"horizon={horizon!r}, step={step!r}: need horizon >= 1 s and step > 0")
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.asarray(lo), jnp.asarray(hi)), tuple(shape)
    )
    initial = jax.vmap(margin)(grid.states.reshape(-1, len(lo))).reshape(grid.shape)
    # V = min over time of the margin only falls, and where trajectories leave
    # the box, whose faces extrapolate, it falls without bound; the steep
    # fronts that makes let the scheme's dissipation eat the kernel (at 31
    # points per axis the cart-pole's kept 5 % of what a saturated LQR
    # controller proves viable). A floor at minus the margin's largest value
    # solves the same problem in exact arithmetic, max(floor, min_t margin) =
    # min_t max(floor, margin) having the same sign, with fronts no steeper
    # than the margin's own. A floor near 0 smears the kernel outwards instead.
    floor = -jnp.max(initial)
    settings = hj.SolverSettings.with_accuracy(
        accuracy,
        hamiltonian_postprocessor=hj.solver.backwards_reachable_tube,
        value_postprocessor=lambda t, v: jnp.maximum(v, floor),
    )
    times = -np.arange(0.0, horizon + step / 2, step, dtype=np.float32)
    dynamics = _ControlAffine(rate, control_lo, control_hi)
    start = time.perf_counter()
    values = np.asarray(
        hj.solve(settings, dynamics, grid, jnp.asarray(times), initial, progress_bar=False)
    )
    wall = time.perf_counter() - start
    cell = float(np.prod((hi - lo) / (np.asarray(shape) - 1)))
    volumes = (values > 0).reshape(len(times), -1).sum(1) * cell
    per_second = round(1.0 / step)
    change = np.full(len(times), np.nan, np.float32)
    for i in range(per_second, len(times)):
        # Outside the kernel V keeps falling as long as trajectories fall
        # further into failure; only its values where it is viable settle.
        now, before = values[i], values[i - per_second]
        kept = (now > 0) | (before > 0)
        change[i] = np.abs(now - before)[kept].max() if kept.any() else 0.0
    return Kernel(lo, hi, values[-1], times, volumes, change, wall)


@dataclasses.dataclass(frozen=True)
class BoxProblem:
    """An env's avoid problem: ``ds/dt = rate(s, force, params)`` with
    ``forces`` forces in [-force_scale, force_scale] (a scalar force for one,
    [forces] beyond), failure where ``margin(s, params) <= 0``, on a box of
    half-widths ``box`` centred on the origin, solved with hj_reachability's
    ``accuracy``. ``name`` prefixes its cache files; ``params``, a dataclass
    of float constants, is part of their key."""

    name: str
    params: object
    rate: Callable
    margin: Callable
    force_scale: float
    box: tuple[float, ...]
    accuracy: str
    forces: int = 1


def solve_box(problem: BoxProblem, points: int, horizon: float) -> Kernel:
    """``problem``'s kernel on ``points`` per axis, solved for ``horizon``
    seconds, anew."""
    half = np.asarray(problem.box, np.float32)
    one = problem.forces == 1
    return viability_kernel(
        lambda s, u: problem.rate(s, u[0] if one else u, problem.params),
        lambda s: problem.margin(s, problem.params),
        control_lo=[-problem.force_scale] * problem.forces,
        control_hi=[problem.force_scale] * problem.forces,
        lo=-half,
        hi=half,
        shape=(points,) * len(half),
        horizon=horizon,
        accuracy=problem.accuracy,
    )


def box_kernel(problem: BoxProblem, points: int, horizon: float) -> Kernel:
    """``solve_box``'s kernel, solved once per description and kept in the
    cache (``cache_dir()``)."""
    key = description(problem.params, problem.box, points, horizon, problem.accuracy)
    # A one-force problem keeps the key it had, so its cached kernels still load.
    if problem.forces != 1:
        key["forces"] = problem.forces
    return cached(problem.name, key, lambda: solve_box(problem, points, horizon))


def description(params, box, points: int, horizon: float, accuracy: str) -> dict:
    """What defines an env's kernel, for ``cached``: its dataclass of
    physical constants ``params``, the box, the grid and the scheme."""
    return {
        "params": {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)},
        "box": tuple(box),
        "points": points,
        "horizon": horizon,
        "accuracy": accuracy,
    }


def cache_dir() -> Path:
    """``$SAFEVF_CACHE``, else ``~/.cache/safevf-jax``."""
    return Path(os.environ.get("SAFEVF_CACHE", Path.home() / ".cache" / "safevf-jax"))


# What ``viability_kernel`` solves, beyond its arguments: a change of the
# scheme must change every cache key.
SCHEME = "avoid, backwards tube, V floored at -max(margin), multilinear V"


def cache_key(description: dict) -> str:
    """A digest of everything that defines a kernel (JSON-serialisable), with
    the scheme and hj_reachability's version, so that any change solves anew."""
    versions = {"hj_reachability": hj.__version__, "scheme": SCHEME}
    text = json.dumps({**description, **versions}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cached_arrays(name: str, description: dict, compute: Callable[[], dict]) -> dict:
    """The arrays ``compute()`` gives for ``description``, from the cache when a
    file for it is there, else computed and saved (compressed) for next time."""
    path = cache_dir() / f"{name}-{cache_key(description)}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files if k != "description"}
    # A solve or a labelling takes seconds to many minutes, once: say so on stderr,
    # which keeps a command's printed output its own.
    print(f"computing {name} once (then cached in {path.parent}) ...", file=sys.stderr, flush=True)
    start = time.perf_counter()
    arrays = compute()
    print(f"{name}: done in {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        np.savez_compressed(f, **arrays, description=json.dumps(description))
    os.replace(tmp, path)
    return arrays


def cached(name: str, description: dict, solve: Callable[[], Kernel]) -> Kernel:
    """The kernel ``solve()`` gives for ``description``, through ``cached_arrays``."""
    arrays = cached_arrays(name, description, lambda: dataclasses.asdict(solve()))
    return Kernel(**{f.name: arrays[f.name] for f in dataclasses.fields(Kernel)})
