"""Training configuration.

``TrainConfig`` holds everything a run needs, one part per concern
(``config_parts``). Its sweepable fields are those ``HParams`` names
(``SWEEPABLE``, by flat name): learning rates, γ, α, polyak and the
penalty's settings. ``HParams`` is a pytree that travels in the train state,
so a sweepable field may take one value per seed (``--sweep``), vmapped with
the seeds; every other field is fixed for the run.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct

from safevf_jax.config_parts import (
    PARTS,
    CriticConfig,
    ExplorationConfig,
    FilterConfig,
    NormaliserConfig,
    PenaltyConfig,
    SACConfig,
    SearchConfig,
)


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


# Frozen, not a pytree: a run closes over its config, so no field is ever traced.
@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One SAC run with an auto-tuned failure penalty, nested by concern:
    ``cfg.sac.lr``, ``cfg.penalty.init``, ``cfg.filter.enabled``, ... (the
    parts are ``config_parts.PARTS``).

    The defaults are the original code's hovership LSS settings. Every field
    also has a flat name, unique across the parts (``penalty_lr`` for
    ``penalty.lr``): ``TrainConfig.of(**changes)`` and ``replace`` take flat
    names or dotted paths, and the run folders' files store the flat names.
    A sweepable field (one in ``SWEEPABLE``, i.e. in ``HParams``) may take
    one value per seed, vmapped with the seeds; every other field is fixed
    for the run.
    """

    sac: SACConfig = SACConfig()
    penalty: PenaltyConfig = PenaltyConfig()
    filter: FilterConfig = FilterConfig()
    search: SearchConfig = SearchConfig()
    critic: CriticConfig = CriticConfig()
    exploration: ExplorationConfig = ExplorationConfig()
    normaliser: NormaliserConfig = NormaliserConfig()

    @classmethod
    def of(cls, **changes) -> TrainConfig:
        """The defaults with ``changes``, by flat name or dotted path."""
        return cls().replace(**changes)

    def replace(self, **changes) -> TrainConfig:
        """This config with ``changes``, by flat name (``penalty_lr``) or
        dotted path (``penalty.lr``); raises ValueError on an unknown name."""
        parts: dict[str, dict] = {}
        for name, value in changes.items():
            part, attr = path(name)
            parts.setdefault(part, {})[attr] = value
        return dataclasses.replace(
            self,
            **{p: dataclasses.replace(getattr(self, p), **v) for p, v in parts.items()},
        )

    def get(self, name: str):
        """A field's value, by flat name or dotted path."""
        part, attr = path(name)
        return getattr(getattr(self, part), attr)

    @classmethod
    def docs(cls) -> dict[str, str]:
        """Each field's one-line meaning, by flat name."""
        return {flat: f.metadata["doc"] for flat, f in FIELDS.items()}

    @classmethod
    def default(cls, name: str):
        """A field's default, by flat name or dotted path."""
        return cls().get(name)

    def hparams(self) -> HParams:
        return HParams(**{name: jnp.float32(self.get(name)) for name in SWEEPABLE})

    def seed_hparams(self, n_seeds: int, **per_seed) -> HParams:
        """``hparams()`` with a leading seed axis, for ``jax.vmap(init)(keys, hp)``;
        ``per_seed`` gives some fields one value per seed, e.g. a learning-rate
        sweep ``lr=[1e-3, 3e-3]``."""
        hp = {n: jnp.full((n_seeds,), self.get(n), jnp.float32) for n in SWEEPABLE}
        for name, values in per_seed.items():
            if name not in SWEEPABLE:
                raise ValueError(
                    f"{name!r} is not a per-seed hyperparameter; allowed {', '.join(SWEEPABLE)}"
                )
            if len(values) != n_seeds:
                raise ValueError(f"{name} has {len(values)} values; one per seed needs {n_seeds}")
            for value in values:
                self.replace(**{name: float(value)}).validate()
            hp[name] = jnp.asarray(values, jnp.float32)
        return HParams(**hp)

    @property
    def dtype(self):
        return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[self.sac.compute_dtype]

    def validate(self) -> TrainConfig:
        """Raises ValueError naming the first bad value by its full path and
        what is allowed: each part checks its own fields, then the rules
        across parts."""
        for part in PARTS:
            getattr(self, part).validate()
        if self.exploration.kind == "uncertain_starts" and self.filter.viable_start:
            raise ValueError(
                "exploration.kind='uncertain_starts' and filter.viable_start both choose the "
                "starts; allowed one of them"
            )
        return self

    def check_observation_size(self, obs_size: int) -> None:
        """Raises ValueError when the critics' normaliser does not have one
        entry per component of an observation of ``obs_size``."""
        self.normaliser.check_observation_size(obs_size)

    def to_dict(self) -> dict:
        """Every field by its flat name: the layout of the run folders' files."""
        return {flat: (list(v) if isinstance(v := self.get(flat), tuple) else v) for flat in FIELDS}

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The inverse of ``to_dict``; also reads a nested dict, one mapping
        per part. Keys of no field are ignored."""
        flat = {}
        for key, value in d.items():
            if key in PARTS and isinstance(value, dict):
                flat |= {f"{key}.{k}": v for k, v in value.items()}
            else:
                flat[key] = value
        known = {k: v for k, v in flat.items() if k in FIELDS or k in FLAT_NAMES}
        return cls.of(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in known.items()})


# Every field by its flat name, each flat name's dotted path, and back.
FIELDS, PATHS = {}, {}
for _part, _part_cls in PARTS.items():
    for _f in dataclasses.fields(_part_cls):
        _flat = _f.metadata["flat"] or _f.name
        assert _flat not in FIELDS, f"flat name {_flat!r} names two fields"
        FIELDS[_flat], PATHS[_flat] = _f, f"{_part}.{_f.name}"
FLAT_NAMES = {dotted: flat for flat, dotted in PATHS.items()}


def path(name: str) -> tuple[str, str]:
    """A field's (part, field) from its flat name or dotted path; raises
    ValueError naming an unknown one."""
    dotted = PATHS.get(name, name)
    if dotted not in FLAT_NAMES:
        raise ValueError(f"{name!r} is not a TrainConfig field (a flat name or PART.FIELD)")
    part, _, attr = dotted.partition(".")
    return part, attr


def flat_name(name: str) -> str:
    """A field's flat name from its flat name or dotted path; ValueError if unknown."""
    return FLAT_NAMES[".".join(path(name))]
