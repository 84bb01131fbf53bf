"""The names of a study's metrics, in one place.

``metrics.npz``, ``progress.csv``, TensorBoard, the figures and the phases
all read their names from here.
"""

from __future__ import annotations

from safevf_jax import evaluation, forensics

# The per-period training metrics a phase keeps, each [seed, period], and how
# the live log reduces a chunk's periods to one value per seed.
PERIOD = {
    "penalty": "last",
    "q_loss": "mean",
    "violation": "mean",
    "alpha": "last",
    "failures": "sum",
    "virtual_steps": "sum",
    "interventions": "sum",
    "episodes": "sum",
    **{name: "sum" for name in forensics.METRICS},
}
# A test episode's fields (``evaluation.Episode``) by the names they are kept under.
TEST = {
    "ret": "test_return",
    "discounted": "test_discounted_return",
    "failed": "test_failed",
    "reached_goal": "test_reached_goal",
}
# Q̂_V's errors against a ground truth.
VIABLE_SET_ERRORS = evaluation.VIABLE_SET_ERRORS
# Every per-chunk evaluation a phase may log.
EVALUATIONS = (*TEST.values(), *VIABLE_SET_ERRORS)
