"""safevf-jax: learning safe value functions with JAX and Brax.

The public API:

- ``TrainConfig``, ``make_train(cfg, env)``: one SAC run with an auto-tuned
  failure penalty, as pure functions of one seed (LSS, TL-SS and SAC-PA are
  this one loop with options).
- An ensemble of critics and LSS's active exploration on Q̂_V are
  ``TrainConfig`` options: ``critic_ensemble``, ``critic_quantile`` (the
  members' Q that Q̂_V reads) and ``exploration`` (``safevf_jax.exploration``).
- ``SeedRunner(n_seeds)``: every seed at once, vmapped, sharded over the
  devices, jitted, in chunks with a progress bar, checkpoints and an
  ``on_chunk`` hook; ``SeedRun`` is what its ``train`` returns.
- ``save_learner``, ``load_learner``: every seed's learner to and from a
  checkpoint or a run folder (a ``LoadedLearner``, with what its config says;
  a bad checkpoint raises ``CheckpointError``).
- ``Supervisor``: the frozen LSS critic and actor with their
  ``SupervisorRule`` (its Q, its action search, its objective), the one value
  ``make_train(cfg, env, supervisor=...)`` filters by; ``load_supervisor``
  reads one, with ``safe_mask``, ``viable`` and ``shield`` (the TL-SS filter
  for any controller).
- ``policy(learner)``: a trained actor as ``act(obs, key)``.
- ``viable_set_estimate``, ``compute_viable_set``: Q̂_V on a grid, and the
  brute-force Q_V of any env's per-sample step.
- Studies (``safevf_jax.study``, imported on first use): a ``StudySpec`` names
  an env's ``StudyEnvs``, its presets (``StudyConfig`` of ``TrainConfig`` per
  phase, ``EvalSettings``, ``RunSettings`` and a task dataclass of
  ``setting`` fields) and optionally a ``GroundTruth``; ``run_study(spec,
  argv)`` is its command line: LSS, TL-SS and SAC-PA into a run folder;
  ``SMOKE_STEPS`` and ``SAFETY_BELLMAN`` are the phase settings presets share;
  ``viable_slices`` maps Q̂_V on (θ, θ̇) slices for a cart-and-pole env.
- Ground truth (``safevf_jax.truth``, imported on first use): a
  ``BoxProblem`` is an env's avoid problem, whose Hamilton-Jacobi kernel is
  solved once and cached; a ``KernelTruth`` (``PhysicsEnvTruth`` for a
  ``PhysicsEnv``) names an env's problem, its step and its controllers;
  ``sample_ground_truth`` is a study's ``GroundTruth`` from it,
  ``slice_kernel`` the kernel on (θ, θ̇) slices, ``viable_set_slices`` Q̂_V
  and the kernel on them (``supervisor_slices`` of an LSS critic and its
  config), ``check_command`` the command line that checks the kernel by
  simulation in the env, and ``lqr_controller`` the checks' witness
  controller, which knows nothing of V; ``validate_truth_settings`` refuses a
  bad grid or horizon; ``study_bracket`` is a study's certified bracket
  (``BRACKET_STATES`` states a stratum by default), and
  ``validate_bracket_states`` refuses a bad size.
"""

from safevf_jax._version import __version__ as __version__
from safevf_jax.checkpoint import CheckpointError, save_learner
from safevf_jax.config import TrainConfig
from safevf_jax.evaluation import viable_set_estimate
from safevf_jax.loading import LoadedLearner, load_learner
from safevf_jax.policy import policy
from safevf_jax.runner import SeedRun, SeedRunner
from safevf_jax.supervisor import Shielded, Supervisor, SupervisorRule, load_supervisor
from safevf_jax.train import Trainer, TrainState, make_train
from safevf_jax.truth.grid import compute_viable_set

# The study machinery pulls in matplotlib and tensorboardX, the kernels
# hj_reachability: loaded on first use.
_LAZY_NAMES = {
    "EvalSettings": "safevf_jax.study.config",
    "RunSettings": "safevf_jax.study.config",
    "StudyConfig": "safevf_jax.study.config",
    "setting": "safevf_jax.study.config",
    "SAFETY_BELLMAN": "safevf_jax.study.config",
    "SMOKE_STEPS": "safevf_jax.study.config",
    "StudyEnvs": "safevf_jax.study.pipeline",
    "StudySpec": "safevf_jax.study.pipeline",
    "run_study": "safevf_jax.study.pipeline",
    "Target": "safevf_jax.study.targets",
    "viable_slices": "safevf_jax.study.slices",
    "viable_set_slices": "safevf_jax.study.slices",
    "supervisor_slices": "safevf_jax.study.slices",
    "BoxProblem": "safevf_jax.truth.hj",
    "KernelTruth": "safevf_jax.truth.protocol",
    "PhysicsEnvTruth": "safevf_jax.truth.protocol",
    "GroundTruth": "safevf_jax.truth.sampling",
    "sample_ground_truth": "safevf_jax.truth.sampling",
    "slice_kernel": "safevf_jax.truth.sampling",
    "validate_truth_settings": "safevf_jax.truth.sampling",
    "BRACKET_STATES": "safevf_jax.truth.bracket",
    "study_bracket": "safevf_jax.truth.bracket",
    "validate_bracket_states": "safevf_jax.truth.bracket",
    "lqr_controller": "safevf_jax.truth.controllers",
    "check_command": "safevf_jax.truth.cli",
}


def __getattr__(name):
    if name in _LAZY_NAMES:
        import importlib

        return getattr(importlib.import_module(_LAZY_NAMES[name]), name)
    raise AttributeError(f"module 'safevf_jax' has no attribute {name!r}")


__all__ = [
    "BRACKET_STATES",
    "BoxProblem",
    "CheckpointError",
    "EvalSettings",
    "GroundTruth",
    "KernelTruth",
    "LoadedLearner",
    "PhysicsEnvTruth",
    "RunSettings",
    "SAFETY_BELLMAN",
    "SMOKE_STEPS",
    "SeedRun",
    "SeedRunner",
    "Shielded",
    "StudyConfig",
    "StudyEnvs",
    "StudySpec",
    "Supervisor",
    "SupervisorRule",
    "Target",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "check_command",
    "compute_viable_set",
    "load_learner",
    "load_supervisor",
    "lqr_controller",
    "make_train",
    "policy",
    "run_study",
    "sample_ground_truth",
    "save_learner",
    "setting",
    "slice_kernel",
    "study_bracket",
    "supervisor_slices",
    "validate_bracket_states",
    "validate_truth_settings",
    "viable_set_estimate",
    "viable_set_slices",
    "viable_slices",
]
