"""Training configuration.

``TrainConfig`` holds everything a run needs. Its sweepable fields are those
``HParams`` names (``SWEEPABLE``): learning rates, γ, α, polyak and the
penalty's settings. ``HParams`` is a pytree that travels in the train state,
so a sweepable field may take one value per seed (``--sweep``), vmapped with
the seeds; every other field is fixed for the run.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
from flax import struct

from safevf_jax import action_search, backups, exploration, penalty


def field(default, doc: str):
    """A ``TrainConfig`` field with its one-line meaning."""
    return dataclasses.field(default=default, metadata={"doc": doc})


@struct.dataclass
class HParams:
    """The sweepable ``TrainConfig`` fields, each with one value per seed."""

    lr: jnp.ndarray
    gamma: jnp.ndarray
    alpha: jnp.ndarray
    polyak: jnp.ndarray
    penalty_init: jnp.ndarray
    penalty_lr: jnp.ndarray
    penalty_max: jnp.ndarray
    target_entropy: jnp.ndarray


SWEEPABLE = tuple(f.name for f in dataclasses.fields(HParams))


FILTER_FALLBACKS = ("none", "supervisor_actor")
STORED_ACTIONS = ("executed", "proposal")

# The fields that name one of a few choices, and those choices.
CHOICES = {
    "penalty_optimizer": penalty.OPTIMIZERS,
    "penalty_criterion": penalty.CRITERIA,
    "exploration": exploration.EXPLORATIONS,
    "action_search": action_search.KINDS,
    "supervisor_objective": backups.OBJECTIVES,
    "critic_target": backups.CRITIC_TARGETS,
    "compute_dtype": ("float32", "bfloat16"),
    "filter_fallback": FILTER_FALLBACKS,
    "stored_action": STORED_ACTIONS,
    "target_search": backups.TARGET_SEARCHES,
}


# Frozen, not a pytree: a run closes over its config, so no field is ever traced.
@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One SAC run with an auto-tuned failure penalty.

    The defaults are the original code's hovership LSS settings. Each field's
    one-line meaning is ``TrainConfig.docs()[name]``. A sweepable field (one in
    ``SWEEPABLE``, i.e. in ``HParams``) may take one value per seed, vmapped
    with the seeds; every other field is fixed for the run.
    """

    total_steps: int = field(5_000, "env steps per seed")
    num_envs: int = field(1, "envs stepped in parallel per seed")
    hidden: tuple[int, ...] = field((256, 256), "hidden layer sizes of actor and critics")
    batch_size: int = field(100, "rows per gradient step")
    buffer_size: int = field(250_000, "replay rows kept (at most total_steps are allocated)")
    start_steps: int = field(10_000, "env steps of uniform random actions before the policy acts")
    update_after: int = field(1_000, "env steps before the first gradient step")
    update_every: int = field(50, "env steps per update period")
    updates_per_step: int = field(1, "gradient steps per env step")
    pi_update_every: int = field(2, "critic steps per actor step")
    max_ep_len: int = field(1_000, "time limit of an episode (a truncation, not a failure)")
    auto_alpha: bool = field(False, "tune α towards target_entropy instead of keeping it fixed")
    lr_decay: bool = field(
        False, "decay lr linearly from the first gradient step to 0 at total_steps"
    )
    penalty_tune: bool = field(True, "tune the penalty p by dual steps; False freezes it")
    penalty_optimizer: str = field("sgd", "dual step on p: sgd or adam")
    penalty_criterion: str = field("failure", "what raises p: failure, false_safe or bonus")
    safety_filter: bool = field(False, "execute only actions the supervisor calls safe (TL-SS)")
    filter_samples: int = field(10, "policy samples the filter tries before the action grid")
    safety_margin: float = field(
        0.0, "δ: the filter takes only actions with Q̂ >= δ (0: Q̂ > 0), in the objective's units"
    )
    filter_quantile: float = field(
        -1.0,
        "quantile of the supervisor's critics that the filter reads (-1: the supervisor's own, "
        "LSS's critic_quantile)",
    )
    filter_fallback: str = field(
        "none",
        "no safe proposal: none (search), or supervisor_actor (the supervisor's actor's mean "
        "action, if safe, before the search)",
    )
    stored_action: str = field(
        "executed",
        "the action a buffer row keeps: executed, or proposal (the learner's own, with the "
        "executed outcome: the filter as part of the env)",
    )
    virtual_step: bool = field(
        True, "no safe action: record a virtual failure (True) or execute the safest (False)"
    )
    viable_start: bool = field(
        False, "start episodes at a random state the supervisor calls viable"
    )
    viable_start_tries: int = field(
        16, "candidate starts screened per update period (viable_start, uncertain_starts)"
    )
    critic_ensemble: int = field(2, "critics per seed: 2 is SAC's twin pair, more an ensemble")
    critic_quantile: float = field(
        0.0, "quantile of the critics' Q that the backup, the actor and Q̂_V use (0: minimum)"
    )
    exploration: str = field(
        "none", "active exploration: none, disagreement, boundary or uncertain_starts"
    )
    exploration_bonus: float = field(1.0, "β, the weight of the disagreement or boundary bonus")
    boundary_scale: float = field(1.0, "τ, the Q scale of the boundary bonus's vote σ(Q/τ)")
    uncertain_start_share: float = field(
        0.5, "share of episodes uncertain_starts starts at a disputed candidate"
    )
    action_search: str = field(
        "auto",
        "how Q̂_V looks for a safe action: grid, sample, or auto (grid for one actuator); "
        "TL-SS's filter searches by its supervisor's (LSS's) search settings",
    )
    action_grid_size: int = field(161, "grid points per action dimension for Q̂_V queries")
    search_candidates: int = field(64, "candidate actions per state of the sampled search")
    search_steps: int = field(
        3, "gradient-ascent steps on Q̂ the sampled search takes from its best candidates"
    )
    supervisor_objective: str = field(
        "penalty", "the critic's backup: penalty (the paper's) or safety_bellman (Fisac's)"
    )
    critic_target: str = field(
        "soft",
        "V(s') in the backup: soft (SAC's), no_entropy, deterministic (mean action), or max "
        "(the best of the mean and target_actions searched ones)",
    )
    target_search: str = field(
        "draws",
        "where the max target looks: draws (target_actions of them) or filter (the filter's "
        "own search: its candidates and ascent)",
    )
    target_actions: int = field(
        9, "actions the max target scores beside the mean: a grid for one actuator, else draws"
    )
    failure_depth: float = field(
        0.0, "the safety Bellman backup counts a failure's margin at most −failure_depth"
    )
    gamma_anneal_to: float = field(
        0.0, "anneal γ to this by total_steps, 1 − γ shrinking geometrically (0: keep γ)"
    )
    critic_obs_shift: tuple[float, ...] = field(
        (), "subtracted from each observation component before the critics read it (): none"
    )
    critic_obs_scale: tuple[float, ...] = field(
        (), "each shifted observation component is divided by this before the critics read it"
    )
    compute_dtype: str = field("float32", "matmul dtype: float32 or bfloat16")

    lr: float = field(1e-3, "Adam learning rate of actor, critics and α")
    gamma: float = field(1.0, "discount γ")
    alpha: float = field(1.5, "entropy weight α (its start, with auto_alpha)")
    polyak: float = field(0.995, "target critic smoothing")
    penalty_init: float = field(10.0, "starting penalty p₀")
    penalty_lr: float = field(1e-2, "penalty step size")
    penalty_max: float = field(1e4, "upper bound of p")
    target_entropy: float = field(-1.0, "α's target entropy, with auto_alpha")

    @classmethod
    def docs(cls) -> dict[str, str]:
        """Each field's one-line meaning."""
        return {f.name: f.metadata["doc"] for f in dataclasses.fields(cls)}

    def hparams(self) -> HParams:
        return HParams(**{name: jnp.float32(getattr(self, name)) for name in SWEEPABLE})

    def seed_hparams(self, n_seeds: int, **per_seed) -> HParams:
        """``hparams()`` with a leading seed axis, for ``jax.vmap(init)(keys, hp)``;
        ``per_seed`` gives some fields one value per seed, e.g. a learning-rate
        sweep ``lr=[1e-3, 3e-3]``."""
        hp = {n: jnp.full((n_seeds,), getattr(self, n), jnp.float32) for n in SWEEPABLE}
        for name, values in per_seed.items():
            if name not in SWEEPABLE:
                raise ValueError(
                    f"{name!r} is not a per-seed hyperparameter; allowed {', '.join(SWEEPABLE)}"
                )
            if len(values) != n_seeds:
                raise ValueError(f"{name} has {len(values)} values; one per seed needs {n_seeds}")
            for value in values:
                dataclasses.replace(self, **{name: float(value)}).validate()
            hp[name] = jnp.asarray(values, jnp.float32)
        return HParams(**hp)

    @property
    def buffer_capacity(self) -> int:
        """A run stores at most total_steps rows; more would only waste memory."""
        return min(self.buffer_size, self.total_steps)

    @property
    def dtype(self):
        return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[self.compute_dtype]

    def validate(self) -> TrainConfig:
        """Raises ValueError naming the first bad value and what is allowed:
        each concern checks its own fields."""
        for check in (
            self._check_numbers, self._check_sac, self._check_schedule, self._check_critic,
            self._check_filter, self._check_exploration, self._check_search,
            self._check_objective, self._check_obs_normaliser,
        ):  # fmt: skip
            check()
        return self

    def _check_numbers(self) -> None:
        """Every count a positive integer, every rate a finite number."""
        positive = (
            "total_steps",
            "num_envs",
            "batch_size",
            "buffer_size",
            "update_every",
            "updates_per_step",
            "pi_update_every",
            "max_ep_len",
            "action_grid_size",
            "search_candidates",
            "filter_samples",
            "viable_start_tries",
            "critic_ensemble",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r}: must be a positive integer")
        for name in (
            *SWEEPABLE, "critic_quantile", "exploration_bonus", "boundary_scale",
            "safety_margin", "filter_quantile",
        ):  # fmt: skip
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name}={value!r}: must be a finite number")
        for name in ("start_steps", "update_after"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r}: must be >= 0")

    def _check_sac(self) -> None:
        """SAC's and the penalty's rates and discount."""
        if self.lr <= 0:
            raise ValueError(f"lr={self.lr!r}: must be > 0")
        if self.penalty_lr <= 0:
            raise ValueError(f"penalty_lr={self.penalty_lr!r}: must be > 0")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma={self.gamma!r}: must be in (0, 1]")
        if self.alpha < 0:
            raise ValueError(f"alpha={self.alpha!r}: must be >= 0")
        if not 0 <= self.polyak < 1:
            raise ValueError(f"polyak={self.polyak!r}: must be in [0, 1)")
        if self.penalty_init < 0:
            raise ValueError(f"penalty_init={self.penalty_init!r}: must be >= 0")

    def _check_schedule(self) -> None:
        """Batches, update rounds and policy updates that fit the run."""
        if self.batch_size > self.buffer_capacity:
            raise ValueError(
                f"batch_size={self.batch_size}: must be <= the buffer's capacity "
                f"{self.buffer_capacity} (min of buffer_size and total_steps)"
            )
        if self.update_every % self.num_envs:
            raise ValueError(
                f"update_every={self.update_every}: must be a multiple of num_envs={self.num_envs}"
            )
        if self.total_steps % self.update_every:
            raise ValueError(
                f"total_steps={self.total_steps}: must be a multiple of "
                f"update_every={self.update_every}"
            )
        if (self.update_every * self.updates_per_step) % self.pi_update_every:
            raise ValueError(
                f"pi_update_every={self.pi_update_every}: must divide the "
                f"{self.update_every * self.updates_per_step} gradient steps of an update round"
            )

    def _check_critic(self) -> None:
        """The named choices, and the critics' ensemble and its quantile."""
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: allowed {', '.join(allowed)}")
        if self.critic_ensemble < 2:
            raise ValueError(
                f"critic_ensemble={self.critic_ensemble}: must be >= 2 (the twin pair or more)"
            )
        if not 0 <= self.critic_quantile < 1:
            raise ValueError(f"critic_quantile={self.critic_quantile!r}: must be in [0, 1)")

    def _check_filter(self) -> None:
        """The safety filter's margin, fallback and quantile."""
        if self.safety_margin < 0:
            raise ValueError(f"safety_margin={self.safety_margin!r}: must be >= 0")
        if self.filter_fallback != "none" and not self.safety_filter:
            raise ValueError(
                f"filter_fallback={self.filter_fallback!r}: needs safety_filter=True "
                "(only the filter falls back); allowed none without it"
            )
        if not (self.filter_quantile == -1 or 0 <= self.filter_quantile < 1):
            raise ValueError(
                f"filter_quantile={self.filter_quantile!r}: must be -1 (the supervisor's own) "
                "or in [0, 1)"
            )

    def _check_exploration(self) -> None:
        """LSS's exploration: its bonus and its starts."""
        if self.exploration_bonus < 0:
            raise ValueError(f"exploration_bonus={self.exploration_bonus!r}: must be >= 0")
        if self.boundary_scale <= 0:
            raise ValueError(f"boundary_scale={self.boundary_scale!r}: must be > 0")
        share = self.uncertain_start_share
        if not isinstance(share, int | float) or not 0 <= share <= 1:
            raise ValueError(f"uncertain_start_share={share!r}: must be in [0, 1]")
        if self.exploration == "uncertain_starts" and self.viable_start:
            raise ValueError(
                "exploration='uncertain_starts' and viable_start both choose the starts; "
                "allowed one of them"
            )

    def _check_search(self) -> None:
        """The safe-action search's candidates and ascent."""
        if not isinstance(self.search_steps, int) or self.search_steps < 0:
            raise ValueError(f"search_steps={self.search_steps!r}: must be an integer >= 0")
        ascent = action_search.ASCENT_STARTS * self.search_steps
        if self.search_candidates <= ascent:
            raise ValueError(
                f"search_candidates={self.search_candidates}: must be > the {ascent} that "
                f"search_steps={self.search_steps} climbs ({action_search.ASCENT_STARTS} a step)"
            )

    def _check_objective(self) -> None:
        """The supervisor objective's depth, target actions and discount schedule."""
        if not isinstance(self.failure_depth, int | float) or self.failure_depth < 0:
            raise ValueError(f"failure_depth={self.failure_depth!r}: must be >= 0")
        if not isinstance(self.target_actions, int) or self.target_actions < 2:
            raise ValueError(f"target_actions={self.target_actions!r}: must be an integer >= 2")
        anneal = self.gamma_anneal_to
        if not isinstance(anneal, int | float) or not (anneal == 0 or self.gamma < anneal < 1):
            raise ValueError(
                f"gamma_anneal_to={anneal!r}: must be 0 (off) or in (gamma={self.gamma}, 1)"
            )

    def _check_obs_normaliser(self) -> None:
        shift, scale = self.critic_obs_shift, self.critic_obs_scale
        for name, values in (("critic_obs_shift", shift), ("critic_obs_scale", scale)):
            if not isinstance(values, tuple) or not all(
                isinstance(v, int | float) and math.isfinite(v) for v in values
            ):
                raise ValueError(f"{name}={values!r}: must be a tuple of finite numbers")
        if any(v <= 0 for v in scale):
            raise ValueError(f"critic_obs_scale={scale!r}: every entry must be > 0")
        if shift and scale and len(shift) != len(scale):
            raise ValueError(
                f"critic_obs_shift has {len(shift)} entries and critic_obs_scale {len(scale)}: "
                "they must have one each per observation component"
            )

    def check_observation_size(self, obs_size: int) -> None:
        """Raises ValueError when the critics' normaliser does not have one
        entry per component of an observation of ``obs_size``."""
        for name in ("critic_obs_shift", "critic_obs_scale"):
            values = getattr(self, name)
            if values and len(values) != obs_size:
                raise ValueError(
                    f"{name}={values!r}: needs {obs_size} entries, one per observation "
                    f"component, or none"
                )

    def to_dict(self) -> dict:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in known}
        return cls(**kwargs)
