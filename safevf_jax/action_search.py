"""Where the supervisor looks for a safe action: the candidates Q̂_V scores at a state.

``grid``: the product grid of ``action_grid_size`` points per action
dimension over [-1, 1]. Exact enough for one actuator, but n ** A actions for
A of them, so a grid over ``MAX_GRID_ACTIONS`` is refused.

``sample``: ``search_candidates`` actions per state, whatever A is. Most are
uniform draws over [-1, 1]^A; the rest come from ``search_steps`` steps of
projected gradient ascent on Q̂, started from the best few draws (and the
policy's proposals, where there are some), so that a safe region too thin
for the draws to hit is still reached from the draw nearest to it.

``auto`` (the default) is the grid for one action dimension and the sampled
search beyond it. One search serves the filter, the virtual step (no safe
candidate: no safe action), the empty-set and misjudgment rates, and the
screening of starts.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

KINDS = ("auto", "grid", "sample")
# 4,096 grid actions cost a state about what 4,096 critic rows cost; past that
# the sampled search's fixed budget is the cheaper way to cover the box.
MAX_GRID_ACTIONS = 4_096
# Ascent starts from this many of the best candidates; each step halves its length.
ASCENT_STARTS = 4
FIRST_STEP = 0.5


def _grid_1d(n: int):
    return jnp.linspace(-1.0, 1.0, n, dtype=jnp.float32)


def action_grid(n: int, action_size: int = 1):
    """The product grid of ``n`` evenly spaced actions over [-1, 1] per action
    dimension: [n ** action_size, action_size]."""
    axes = jnp.meshgrid(*([_grid_1d(n)] * action_size), indexing="ij")
    return jnp.stack([a.reshape(-1) for a in axes], axis=-1)


def policy_grid_logits(mu, log_std, n: int):
    """Log of the policy's probability mass in each cell of ``action_grid(n, A)``.

    A cell spans half-way to its neighbours (the end cells reach ±1). Masses,
    not densities at the points: the tanh-squashed density diverges at ±1, so
    the end points would otherwise take nearly every draw. ``mu`` and
    ``log_std`` are the pre-squash Gaussian's, shape [A].
    """
    grid = _grid_1d(n)
    edges = jnp.concatenate([jnp.array([-1.0]), 0.5 * (grid[1:] + grid[:-1]), jnp.array([1.0])])
    u_edges = jnp.arctanh(edges)
    z = (u_edges[None, :] - mu[:, None]) * jnp.exp(-log_std)[:, None]
    mass = jnp.diff(jax.scipy.special.ndtr(z), axis=-1)
    log_mass = jnp.log(jnp.maximum(mass, 1e-30))
    return sum(jnp.meshgrid(*log_mass, indexing="ij")).reshape(-1)


def _unit(g):
    return g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), 1e-12)


@dataclasses.dataclass(frozen=True)
class ActionSearch:
    """A search of ``kind`` "grid" or "sample" (``of`` resolves "auto") over
    [-1, 1] ** ``action_size``. Frozen and hashable, so a jitted function may
    close over it."""

    kind: str
    action_size: int
    grid_size: int = 161
    candidates: int = 64
    steps: int = 3
    # The grid as ``of`` computes it, outside any trace: a constant of every
    # program that uses it. Built inside a program instead, XLA would round
    # some of its actions differently, and the filter would draw differently.
    grid_constant: jax.Array | None = dataclasses.field(
        default=None, compare=False, hash=False, repr=False
    )

    @classmethod
    def of(cls, settings, action_size: int) -> ActionSearch:
        """The search of a ``TrainConfig``'s ``search`` part (a
        ``SearchConfig``) for ``action_size`` actuators; raises ValueError for
        a grid over ``MAX_GRID_ACTIONS``."""
        kind = settings.kind
        if kind == "auto":
            kind = "grid" if action_size == 1 else "sample"
        if kind == "grid" and settings.grid_size**action_size > MAX_GRID_ACTIONS:
            raise ValueError(
                f"search.grid_size={settings.grid_size} over {action_size} action dimensions "
                f"is a grid of {settings.grid_size**action_size:,} actions, over the limit "
                f"{MAX_GRID_ACTIONS:,}: use search.kind='sample' (search.candidates per state)"
            )
        grid = None
        if kind == "grid":
            grid = action_grid(settings.grid_size, action_size)
            grid = None if isinstance(grid, jax.core.Tracer) else grid
        return cls(kind, action_size, settings.grid_size, settings.candidates, settings.steps, grid)

    @property
    def is_grid(self) -> bool:
        return self.kind == "grid"

    @property
    def size(self) -> int:
        """Candidates per state."""
        if self.is_grid:
            return self.grid_size**self.action_size
        return self.candidates

    @property
    def grid(self):
        if self.grid_constant is not None:
            return self.grid_constant
        return action_grid(self.grid_size, self.action_size)

    def split(self, key):
        """``(key, search_key)``: a key for the caller and one for ``scored``.
        The grid takes no key, so a grid run draws exactly as it always has:
        ``(key, None)``."""
        if self.is_grid:
            return key, None
        return tuple(jax.random.split(key))

    def draws(self, key):
        """Actions that cover the box without a critic: the grid, or
        ``candidates`` uniform draws: [size, A]."""
        if self.is_grid:
            return self.grid
        return jax.random.uniform(key, (self.candidates, self.action_size), minval=-1.0, maxval=1.0)

    def scored(self, key, q_of, starts=None):
        """The candidates at one state and their Q̂: ``([size, A], [size])``.

        ``q_of(actions [n, A]) -> [n]`` is Q̂ at that state. For the sampled
        search ``starts`` [k, A] (e.g. the policy's proposals) join the
        uniform draws as places the ascent may start from. The grid takes no
        key and ignores ``starts``.
        """
        if self.is_grid:
            grid = self.grid
            return grid, q_of(grid)
        n_ascent = ASCENT_STARTS * self.steps
        uniform = jax.random.uniform(
            key, (self.candidates - n_ascent, self.action_size), minval=-1.0, maxval=1.0
        )
        q_uniform = q_of(uniform)
        if self.steps == 0:
            return uniform, q_uniform
        pool, q_pool = uniform, q_uniform
        if starts is not None:
            pool = jnp.concatenate([starts, uniform])
            q_pool = jnp.concatenate([q_of(starts), q_uniform])
        a = pool[jax.lax.top_k(q_pool, ASCENT_STARTS)[1]]
        # Rows are independent, so the gradient of their sum is each row's own.
        grad = jax.grad(lambda x: jnp.sum(q_of(x)))
        climbed, q_climbed = [], []
        for i in range(self.steps):
            a = jnp.clip(a + FIRST_STEP * 0.5**i * _unit(grad(a)), -1.0, 1.0)
            climbed.append(a)
            q_climbed.append(q_of(a))
        actions = jnp.concatenate([uniform, *climbed])
        return actions, jnp.concatenate([q_uniform, *q_climbed])
