"""A study's whole configuration, ``StudyConfig``: frozen and JSON-serialisable.

It holds the three phases' ``TrainConfig``s, the task's settings (a
dataclass of the study's own), the evaluation settings, the run settings and
the per-seed sweeps. A run folder's ``study.json`` is this config and nothing
else; ``--set`` edits it and ``--resume`` reads it back.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from safevf_jax import sharding
from safevf_jax.config import SWEEPABLE, TrainConfig, flat_name, path

PHASES = ("lss", "tlss", "sacpa")
PHASE_LABELS = {"lss": "LSS", "tlss": "TL-SS", "sacpa": "SAC-PA"}
# What ``--set`` and ``--sweep`` accept before the dot, and the phases each changes.
TARGETS = {
    "lss": ("lss",),
    "tlss": ("tlss",),
    "sacpa": ("sacpa",),
    "task": ("tlss", "sacpa"),
    "all": PHASES,
}
# The TrainConfig fields that shape a run's networks and what its critics read:
# a TL-SS that starts from LSS's networks and trains them on must have LSS's.
# How the filter reads the frozen supervisor is the supervisor's own rule.
START_FIELDS = ("hidden", "critic_ensemble", "critic_obs_shift", "critic_obs_scale")
# The safety Bellman supervisor's settings, tuned on the cart-pole's tuning seeds
# (docs/method-choices.md) and reused unchanged by the point mass's and the hopper's
# shield presets: ``dataclasses.replace(lss_config, **SAFETY_BELLMAN)``.
SAFETY_BELLMAN = {
    "supervisor_objective": "safety_bellman",
    "critic_target": "max",
    "gamma": 0.9,
    "gamma_anneal_to": 0.999,
    "alpha": 0.01,
    "failure_depth": 1.0,
}
# What ``--phase`` accepts, and the phases each runs.
RUNS = {
    "all": PHASES,
    "lss": ("lss",),
    "transfer": ("tlss", "sacpa"),
    "tlss": ("tlss",),
    "sacpa": ("sacpa",),
}


def setting(default, doc: str, *, positive: bool = False, parse=None, metavar=None):
    """A settings field with its one-line meaning; ``positive`` ints must be
    >= 1, and ``parse(text)`` reads the flag's text (ValueError if bad)."""
    metadata = {"doc": doc, "positive": positive, "parse": parse, "metavar": metavar}
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """How often a study evaluates, and how long its evaluations run."""

    eval_every: int = setting(500, "env steps between evaluations", positive=True)
    eval_steps: int = setting(
        1_000, "steps of LSS's empty-set / misjudgment evaluation", positive=True
    )
    test_len: int = setting(100, "length limit of a test episode", positive=True)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """How many seeds, from which base seed, which phases, on which devices."""

    seeds: int = setting(50, "seeds trained together", positive=True)
    base_seed: int = setting(0, "PRNG seed all seed keys derive from")
    phase: str = setting(
        "all", f"which phases: {', '.join(RUNS)} (transfer: TL-SS and SAC-PA; TL-SS needs "
        "--safety-checkpoint unless LSS runs too)",
    )  # fmt: skip
    safety_checkpoint: str | None = setting(
        None, "train TL-SS from this LSS checkpoint (or run folder) instead of LSS"
    )
    checkpoint_every: int | None = setting(
        None, "env steps between checkpoints of a phase in progress (None: every evaluation)",
        positive=True,
    )  # fmt: skip
    keep_checkpoints: int = setting(2, "checkpoints kept per phase", positive=True)
    tensorboard: bool = setting(
        True, "write TensorBoard events under RUN_DIR/tb/ after every chunk"
    )
    cpu_devices: int | str = setting(
        sharding.AUTO, "XLA devices to split the CPU into, the seeds sharded over them: N, or "
        "auto (one per physical core; jax's default in a multi-process job; the CPU's go "
        "unused where accelerators exist)", parse=sharding.parse_cpu_devices, metavar="N|auto",
    )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Everything a study run needs; ``sweep`` maps a phase to
    ``{hyperparameter: one value per seed}``."""

    env: str
    preset: str
    lss: TrainConfig
    tlss: TrainConfig
    sacpa: TrainConfig
    task: Any
    eval: EvalSettings = EvalSettings()
    run: RunSettings = RunSettings()
    sweep: dict = dataclasses.field(default_factory=dict)
    # The base seeds the preset's settings were chosen on: a run on one of
    # them is no held-out evidence, and its table says so.
    tuned_on: tuple[int, ...] = ()

    def phase(self, name: str) -> TrainConfig:
        return getattr(self, name)

    def hparams(self, name: str):
        """The phase's per-seed hyperparameters, sweeps included: ``HParams``
        with a leading seed axis."""
        return self.phase(name).seed_hparams(self.run.seeds, **self.sweep.get(name, {}))

    @property
    def phases_to_run(self) -> tuple[str, ...]:
        return RUNS[self.run.phase]

    @property
    def checkpoint_every(self) -> int:
        return self.run.checkpoint_every or self.eval.eval_every

    def replace(self, **changes) -> StudyConfig:
        return dataclasses.replace(self, **changes)

    def derived(
        self, preset: str, *, lss=(), tlss=(), sacpa=(), task_phases=(), **changes
    ) -> StudyConfig:
        """A preset made from this one: each phase's settings changed by its
        own mapping (``task_phases``: both task phases' first), the study's
        other fields by ``changes``."""
        phases = {"lss": dict(lss), "tlss": dict(task_phases) | dict(tlss)}
        phases["sacpa"] = dict(task_phases) | dict(sacpa)
        return self.replace(
            preset=preset,
            **{k: self.phase(k).replace(**v) for k, v in phases.items()},
            **changes,
        )

    def to_dict(self) -> dict:
        out = {"env": self.env, "preset": self.preset}
        out |= {name: self.phase(name).to_dict() for name in PHASES}
        out |= {k: dataclasses.asdict(getattr(self, k)) for k in ("task", "eval", "run")}
        out["sweep"] = {p: {k: list(v) for k, v in s.items()} for p, s in self.sweep.items()}
        out["tuned_on"] = list(self.tuned_on)
        return out

    @classmethod
    def from_dict(cls, d: dict, task_cls) -> StudyConfig:
        """The inverse of ``to_dict``; raises KeyError or TypeError on a malformed dict."""
        return cls(
            env=str(d["env"]),
            preset=str(d["preset"]),
            **{name: TrainConfig.from_dict(d[name]) for name in PHASES},
            task=task_cls(**d["task"]),
            eval=EvalSettings(**d["eval"]),
            run=RunSettings(**d["run"]),
            sweep={p: {k: tuple(v) for k, v in s.items()} for p, s in d["sweep"].items()},
            tuned_on=tuple(int(b) for b in d.get("tuned_on", ())),
        )

    def validate(self) -> StudyConfig:
        """Raises ValueError naming the first bad value and what is allowed."""
        for group in (self.eval, self.run, self.task):
            for f in dataclasses.fields(group):
                value = getattr(group, f.name)
                if f.metadata.get("positive") and value is not None:
                    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                        raise ValueError(f"--{flag(f.name)} {value!r}: must be a positive integer")
        if hasattr(self.task, "validate"):
            self.task.validate()
        if self.run.phase not in RUNS:
            raise ValueError(f"--phase {self.run.phase!r}: allowed {', '.join(RUNS)}")
        runs = self.phases_to_run
        needs = "tlss" in runs and "lss" not in runs
        if needs and self.run.safety_checkpoint is None:
            raise ValueError(f"--phase {self.run.phase} needs --safety-checkpoint")
        if not needs and self.run.safety_checkpoint is not None:
            what = "trains LSS" if "lss" in runs else "learns from scratch"
            raise ValueError(f"--phase {self.run.phase} {what}; it takes no --safety-checkpoint")
        for name in PHASES:
            try:
                self.phase(name).validate()
            except ValueError as err:
                raise ValueError(f"{name}.{err}") from None
        mismatch = start_mismatch(self.lss, self.tlss)
        if mismatch is not None:
            raise ValueError(
                f"TL-SS starts from LSS's networks and trains them on, so their {mismatch}"
            )
        for name in self.sweep:
            try:
                self.hparams(name)
            except ValueError as err:
                raise ValueError(f"--sweep {name}: {err}") from None
        return self


# The smoke presets' phases: every output in about a minute, a check, not a result.
SMOKE_STEPS = {"total_steps": 1_000, "update_after": 200}


def start_mismatch(lss: TrainConfig, tlss: TrainConfig) -> str | None:
    """Why a TL-SS trained with ``tlss`` cannot start from the networks of an
    LSS trained with ``lss``: the first of ``START_FIELDS`` they differ in, as
    "NAME must match; lss A, tlss B"; None when they agree."""
    for name in START_FIELDS:
        theirs, ours = lss.get(name), tlss.get(name)
        if isinstance(theirs, tuple):
            theirs, ours = list(theirs), list(ours)
        if theirs != ours:
            return f"{name} must match; lss {theirs}, tlss {ours}"
    return None


def flag(name: str) -> str:
    return name.replace("_", "-")


def with_setting(config: StudyConfig, target: str, name: str, value) -> StudyConfig:
    """``config`` with ``TrainConfig`` field ``name`` set to ``value`` in the
    phases of ``target`` (a key of ``TARGETS``)."""
    if target not in TARGETS:
        raise ValueError(f"phase {target!r} is not one of {', '.join(TARGETS)}")
    path(name)
    if isinstance(value, list):
        value = tuple(value)
    value = _typed(target, name, value)
    changes = {}
    for phase in TARGETS[target]:
        try:
            changes[phase] = config.phase(phase).replace(**{name: value}).validate()
        except (TypeError, ValueError) as err:
            raise ValueError(f"{phase}.{err}") from None
    return config.replace(**changes)


def _typed(target: str, name: str, value):
    """``value`` as ``TrainConfig`` field ``name``'s type, the type of its
    default: a bool from true or false in any case, a float from an int.
    Raises ValueError naming the field and what it takes."""
    default = TrainConfig.default(name)
    if isinstance(default, bool):
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        if isinstance(value, bool):
            return value
        raise ValueError(f"{target}.{name}={value!r}: must be true or false")
    if isinstance(default, int | float) and default is not None:
        kind = type(default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{target}.{name}={value!r}: must be a number ({kind.__name__})")
        if kind is int and not float(value).is_integer():
            raise ValueError(f"{target}.{name}={value!r}: must be an integer")
        return kind(value)
    if isinstance(default, str) and not isinstance(value, str):
        raise ValueError(f"{target}.{name}={value!r}: must be one of its names, a string")
    return value


def with_sweep(config: StudyConfig, target: str, name: str, values) -> StudyConfig:
    """``config`` with one value per seed of hyperparameter ``name`` in the
    phases of ``target``."""
    if target not in TARGETS:
        raise ValueError(f"phase {target!r} is not one of {', '.join(TARGETS)}")
    flat = flat_name(name)
    if flat not in SWEEPABLE:
        raise ValueError(
            f"{name!r} is not a per-seed hyperparameter; allowed {', '.join(SWEEPABLE)}"
        )
    values = tuple(float(v) for v in values)
    sweep = {p: dict(s) for p, s in config.sweep.items()}
    for phase in TARGETS[target]:
        sweep.setdefault(phase, {})[flat] = values
    return config.replace(sweep=sweep)
