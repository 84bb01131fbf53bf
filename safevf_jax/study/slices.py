"""Q̂_V on (θ, θ̇) slices of a cart-and-pole state space, and the ground
truth's S_V on the same slices, for viable_set_slices.png."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.supervisor import Supervisor, SupervisorRule
from safevf_jax.truth.sampling import slice_kernel


def viable_slices(supervisor, observe, slice_x, theta, theta_dot, *, theta_limit) -> dict:
    """The fraction of seeds whose Q̂_V calls some action safe at each (θ, θ̇)
    of each slice, the cart at rest at each of ``slice_x``.

    Args:
      supervisor: a ``Supervisor`` of every seed.
      observe: ``(x, theta, theta_dot) -> obs [N, obs_size]`` from arrays [N],
        the cart at rest.
      slice_x: the cart positions, one slice each.
      theta, theta_dot: the grid's axes.
      theta_limit: the pole's failure angle, drawn on the figure.

    Returns:
      The arrays for metrics.npz: ``slices`` [len(slice_x), θ, θ̇] and the grids.
    """
    th, th_dot = np.meshgrid(theta, theta_dot, indexing="ij")
    slices = []
    for x in slice_x:
        obs = observe(np.full(th.size, x, np.float32), th.ravel(), th_dot.ravel())
        viable = np.asarray(supervisor.viable(obs)).mean(axis=0)
        slices.append(viable.reshape(th.shape))
    return {
        "slices": np.stack(slices),
        "slice_x": np.asarray(slice_x),
        "slice_theta": theta,
        "slice_theta_dot": theta_dot,
        "theta_limit": np.float32(theta_limit),
    }


def viable_set_slices(
    supervisor, truth, slice_x, theta, theta_dot, *, theta_limit, kernel=None
) -> dict:
    """``viable_slices`` of a ``KernelTruth``'s env, observed at rest by the
    truth's ``at_rest`` and ``observe``; with ``kernel``, also its S_V on the
    same slices (``slice_truth``)."""

    def observe(x, th, th_dot):
        return jax.vmap(truth.observe)(
            jnp.asarray(truth.at_rest(x=x, theta=th, theta_dot=th_dot), jnp.float32)
        )

    slices = viable_slices(supervisor, observe, slice_x, theta, theta_dot, theta_limit=theta_limit)
    if kernel is not None:
        slices["slice_truth"] = slice_kernel(truth, kernel, slice_x, theta, theta_dot)
    return slices


def supervisor_slices(critic, lss, env, truth, axes, *, theta_limit, kernel=None) -> dict:
    """``viable_set_slices`` of every seed's LSS ``critic``, read by the rule
    of LSS's config ``lss`` on ``env``, over ``axes`` (slice_x, θ, θ̇): the
    arrays a study's ``lss_arrays`` adds to metrics.npz."""
    rule = SupervisorRule.of(lss, env.observation_size, env.action_size)
    supervisor = Supervisor(critic, None, rule)
    return viable_set_slices(supervisor, truth, *axes, theta_limit=theta_limit, kernel=kernel)
