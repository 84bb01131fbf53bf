"""The parts of ``TrainConfig``, one per concern, each validating its own fields.

A field's metadata holds its one-line meaning, its flat name (the name
``--set`` and every run folder's files use, unique across the parts) and the
rule its value must meet. A bad value is reported by its full path, e.g.
``penalty.lr=-1: must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math

from safevf_jax import action_search, backups, exploration, penalty

FILTER_FALLBACKS = ("none", "supervisor_actor")
STORED_ACTIONS = ("executed", "proposal")
COMPUTE_DTYPES = ("float32", "bfloat16")


def _positive(value) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        return "must be a positive integer"
    return None


def _count(value) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        return "must be an integer >= 0"
    return None


def _number(value) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "must be a finite number"
    return None


def _flag(value) -> str | None:
    return None if isinstance(value, bool) else "must be true or false"


def _numbers(values) -> str | None:
    if not isinstance(values, tuple) or any(_number(v) for v in values):
        return "must be a tuple of finite numbers"
    return None


def _sizes(values) -> str | None:
    if not isinstance(values, tuple) or any(_positive(v) for v in values):
        return "must be a tuple of positive integers"
    return None


def _one_of(allowed):
    def check(value) -> str | None:
        return None if value in allowed else f"allowed {', '.join(allowed)}"

    return check


def field(default, doc: str, check, flat: str | None = None):
    """A part's field: its default, one-line meaning, the rule its value must
    meet (a function returning what is wrong, or None) and its flat name
    (the field's own name unless given)."""
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check, "flat": flat})


class Part:
    """What every part does: check each field by its rule, then the part's
    relations between fields (``_check``)."""

    PATH = ""

    def validate(self):
        for f in dataclasses.fields(self):
            problem = f.metadata["check"](getattr(self, f.name))
            if problem:
                self._bad(f.name, problem)
        self._check()
        return self

    def _check(self) -> None:
        """Rules between the part's fields."""

    def _bad(self, name: str, problem: str):
        raise ValueError(f"{self.PATH}.{name}={getattr(self, name)!r}: {problem}")


@dataclasses.dataclass(frozen=True)
class SACConfig(Part):
    """SAC, its schedule and its rates."""

    PATH = "sac"

    total_steps: int = field(5_000, "env steps per seed", _positive)
    num_envs: int = field(1, "envs stepped in parallel per seed", _positive)
    hidden: tuple[int, ...] = field((256, 256), "hidden layer sizes of actor and critics", _sizes)
    batch_size: int = field(100, "rows per gradient step", _positive)
    buffer_size: int = field(
        250_000, "replay rows kept (at most total_steps are allocated)", _positive
    )
    start_steps: int = field(
        10_000, "env steps of uniform random actions before the policy acts", _count
    )
    update_after: int = field(1_000, "env steps before the first gradient step", _count)
    update_every: int = field(50, "env steps per update period", _positive)
    updates_per_step: int = field(1, "gradient steps per env step", _positive)
    pi_update_every: int = field(2, "critic steps per actor step", _positive)
    max_ep_len: int = field(
        1_000, "time limit of an episode (a truncation, not a failure)", _positive
    )
    auto_alpha: bool = field(
        False, "tune α towards target_entropy instead of keeping it fixed", _flag
    )
    lr_decay: bool = field(
        False, "decay lr linearly from the first gradient step to 0 at total_steps", _flag
    )
    lr: float = field(1e-3, "Adam learning rate of actor, critics and α", _number)
    gamma: float = field(1.0, "discount γ", _number)
    gamma_anneal_to: float = field(
        0.0, "anneal γ to this by total_steps, 1 − γ shrinking geometrically (0: keep γ)", _number
    )
    alpha: float = field(1.5, "entropy weight α (its start, with auto_alpha)", _number)
    polyak: float = field(0.995, "target critic smoothing", _number)
    target_entropy: float = field(-1.0, "α's target entropy, with auto_alpha", _number)
    compute_dtype: str = field(
        "float32", "matmul dtype: float32 or bfloat16", _one_of(COMPUTE_DTYPES)
    )

    @property
    def buffer_capacity(self) -> int:
        """A run stores at most total_steps rows; more would only waste memory."""
        return min(self.buffer_size, self.total_steps)

    def _check(self) -> None:
        if self.lr <= 0:
            self._bad("lr", "must be > 0")
        if not 0 < self.gamma <= 1:
            self._bad("gamma", "must be in (0, 1]")
        if not (self.gamma_anneal_to == 0 or self.gamma < self.gamma_anneal_to < 1):
            self._bad("gamma_anneal_to", f"must be 0 (off) or in (gamma={self.gamma}, 1)")
        if self.alpha < 0:
            self._bad("alpha", "must be >= 0")
        if not 0 <= self.polyak < 1:
            self._bad("polyak", "must be in [0, 1)")
        if self.batch_size > self.buffer_capacity:
            self._bad(
                "batch_size",
                f"must be <= the buffer's capacity {self.buffer_capacity} (min of buffer_size "
                "and total_steps)",
            )
        if self.update_every % self.num_envs:
            self._bad("update_every", f"must be a multiple of num_envs={self.num_envs}")
        if self.total_steps % self.update_every:
            self._bad("total_steps", f"must be a multiple of update_every={self.update_every}")
        if (self.update_every * self.updates_per_step) % self.pi_update_every:
            self._bad(
                "pi_update_every",
                f"must divide the {self.update_every * self.updates_per_step} gradient steps "
                "of an update round",
            )


@dataclasses.dataclass(frozen=True)
class PenaltyConfig(Part):
    """The failure penalty p and its dual steps."""

    PATH = "penalty"

    tune: bool = field(True, "tune the penalty p by dual steps; False freezes it", _flag,
                       "penalty_tune")  # fmt: skip
    optimizer: str = field("sgd", "dual step on p: sgd or adam", _one_of(penalty.OPTIMIZERS),
                           "penalty_optimizer")  # fmt: skip
    criterion: str = field(
        "failure", "what raises p: failure, false_safe or bonus", _one_of(penalty.CRITERIA),
        "penalty_criterion",
    )  # fmt: skip
    init: float = field(10.0, "starting penalty p₀", _number, "penalty_init")
    lr: float = field(1e-2, "penalty step size", _number, "penalty_lr")
    max: float = field(1e4, "upper bound of p", _number, "penalty_max")

    def _check(self) -> None:
        if self.lr <= 0:
            self._bad("lr", "must be > 0")
        if self.init < 0:
            self._bad("init", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class FilterConfig(Part):
    """TL-SS's safety filter, its virtual step and its starts."""

    PATH = "filter"

    enabled: bool = field(
        False, "execute only actions the supervisor calls safe (TL-SS)", _flag, "safety_filter"
    )
    samples: int = field(
        10, "policy samples the filter tries before the action grid", _positive, "filter_samples"
    )
    margin: float = field(
        0.0, "δ: the filter takes only actions with Q̂ >= δ (0: Q̂ > 0), in the objective's units",
        _number, "safety_margin",
    )  # fmt: skip
    quantile: float = field(
        -1.0, "quantile of the supervisor's critics that the filter reads (-1: the supervisor's "
        "own, LSS's critic_quantile)", _number, "filter_quantile",
    )  # fmt: skip
    fallback: str = field(
        "none", "no safe proposal: none (search), or supervisor_actor (the supervisor's actor's "
        "mean action, if safe, before the search)", _one_of(FILTER_FALLBACKS), "filter_fallback",
    )  # fmt: skip
    stored_action: str = field(
        "executed", "the action a buffer row keeps: executed, or proposal (the learner's own, "
        "with the executed outcome: the filter as part of the env)", _one_of(STORED_ACTIONS),
    )  # fmt: skip
    virtual_step: bool = field(
        True, "no safe action: record a virtual failure (True) or execute the safest (False)",
        _flag,
    )  # fmt: skip
    viable_start: bool = field(
        False, "start episodes at a random state the supervisor calls viable", _flag
    )
    viable_start_tries: int = field(
        16, "candidate starts screened per update period (viable_start, uncertain_starts)",
        _positive,
    )  # fmt: skip

    def _check(self) -> None:
        if self.margin < 0:
            self._bad("margin", "must be >= 0")
        if self.fallback != "none" and not self.enabled:
            self._bad(
                "fallback", "needs filter.enabled=True (only the filter falls back); allowed "
                "none without it",
            )  # fmt: skip
        if not (self.quantile == -1 or 0 <= self.quantile < 1):
            self._bad("quantile", "must be -1 (the supervisor's own) or in [0, 1)")


@dataclasses.dataclass(frozen=True)
class SearchConfig(Part):
    """How Q̂_V looks for a safe action."""

    PATH = "search"

    kind: str = field(
        "auto", "how Q̂_V looks for a safe action: grid, sample, or auto (grid for one "
        "actuator); TL-SS's filter searches by its supervisor's (LSS's) search settings",
        _one_of(action_search.KINDS), "action_search",
    )  # fmt: skip
    grid_size: int = field(
        161, "grid points per action dimension for Q̂_V queries", _positive, "action_grid_size"
    )
    candidates: int = field(
        64, "candidate actions per state of the sampled search", _positive, "search_candidates"
    )
    steps: int = field(
        3, "gradient-ascent steps on Q̂ the sampled search takes from its best candidates",
        _count, "search_steps",
    )  # fmt: skip

    def _check(self) -> None:
        ascent = action_search.ASCENT_STARTS * self.steps
        if self.candidates <= ascent:
            self._bad(
                "candidates", f"must be > the {ascent} that search.steps={self.steps} climbs "
                f"({action_search.ASCENT_STARTS} a step)",
            )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class CriticConfig(Part):
    """The critics and their objective: the ensemble, its quantile and the backup."""

    PATH = "critic"

    ensemble: int = field(
        2, "critics per seed: 2 is SAC's twin pair, more an ensemble", _positive, "critic_ensemble"
    )
    quantile: float = field(
        0.0, "quantile of the critics' Q that the backup, the actor and Q̂_V use (0: minimum)",
        _number, "critic_quantile",
    )  # fmt: skip
    objective: str = field(
        "penalty", "the critic's backup: penalty (the paper's) or safety_bellman (Fisac's)",
        _one_of(backups.OBJECTIVES), "supervisor_objective",
    )  # fmt: skip
    target: str = field(
        "soft", "V(s') in the backup: soft (SAC's), no_entropy, deterministic (mean action), or "
        "max (the best of the mean and target_actions searched ones)",
        _one_of(backups.CRITIC_TARGETS), "critic_target",
    )  # fmt: skip
    target_search: str = field(
        "draws", "where the max target looks: draws (target_actions of them) or filter (the "
        "filter's own search: its candidates and ascent)", _one_of(backups.TARGET_SEARCHES),
    )  # fmt: skip
    target_actions: int = field(
        9, "actions the max target scores beside the mean: a grid for one actuator, else draws",
        _positive,
    )  # fmt: skip
    failure_depth: float = field(
        0.0, "the safety Bellman backup counts a failure's margin at most −failure_depth", _number
    )

    def _check(self) -> None:
        if self.ensemble < 2:
            self._bad("ensemble", "must be >= 2 (the twin pair or more)")
        if not 0 <= self.quantile < 1:
            self._bad("quantile", "must be in [0, 1)")
        if self.target_actions < 2:
            self._bad("target_actions", "must be an integer >= 2")
        if self.failure_depth < 0:
            self._bad("failure_depth", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class ExplorationConfig(Part):
    """LSS's active exploration: its bonus and its starts."""

    PATH = "exploration"

    kind: str = field(
        "none", "active exploration: none, disagreement, boundary or uncertain_starts",
        _one_of(exploration.EXPLORATIONS), "exploration",
    )  # fmt: skip
    bonus: float = field(
        1.0, "β, the weight of the disagreement or boundary bonus", _number, "exploration_bonus"
    )
    boundary_scale: float = field(
        1.0, "τ, the Q scale of the boundary bonus's vote σ(Q/τ)", _number
    )
    uncertain_start_share: float = field(
        0.5, "share of episodes uncertain_starts starts at a disputed candidate", _number
    )

    def _check(self) -> None:
        if self.bonus < 0:
            self._bad("bonus", "must be >= 0")
        if self.boundary_scale <= 0:
            self._bad("boundary_scale", "must be > 0")
        if not 0 <= self.uncertain_start_share <= 1:
            self._bad("uncertain_start_share", "must be in [0, 1]")


@dataclasses.dataclass(frozen=True)
class NormaliserConfig(Part):
    """What the critics subtract from and divide each observation by."""

    PATH = "normaliser"

    shift: tuple[float, ...] = field(
        (), "subtracted from each observation component before the critics read it (): none",
        _numbers, "critic_obs_shift",
    )  # fmt: skip
    scale: tuple[float, ...] = field(
        (), "each shifted observation component is divided by this before the critics read it",
        _numbers, "critic_obs_scale",
    )  # fmt: skip

    def _check(self) -> None:
        if any(v <= 0 for v in self.scale):
            self._bad("scale", "every entry must be > 0")
        if self.shift and self.scale and len(self.shift) != len(self.scale):
            raise ValueError(
                f"normaliser.shift has {len(self.shift)} entries and normaliser.scale "
                f"{len(self.scale)}: they must have one each per observation component"
            )

    def check_observation_size(self, obs_size: int) -> None:
        """Raises ValueError when the normaliser does not have one entry per
        component of an observation of ``obs_size``."""
        for name in ("shift", "scale"):
            values = getattr(self, name)
            if values and len(values) != obs_size:
                self._bad(name, f"needs {obs_size} entries, one per observation component, or none")


# The parts by their names in ``TrainConfig``, in the order ``--help`` lists them.
PARTS = {
    "sac": SACConfig,
    "penalty": PenaltyConfig,
    "filter": FilterConfig,
    "search": SearchConfig,
    "critic": CriticConfig,
    "exploration": ExplorationConfig,
    "normaliser": NormaliserConfig,
}
