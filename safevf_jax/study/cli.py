"""The studies' command line, generated from the ``StudyConfig`` dataclasses.

Run, evaluation and task settings are flags (``--seeds``, ``--eval-every``,
``--goal``, ...); every ``TrainConfig`` field is set with ``--set
PHASE.FIELD=VALUE`` and listed by ``--help`` with this preset's values.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path

from safevf_jax import sharding
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import PATHS, SWEEPABLE, TrainConfig
from safevf_jax.config_parts import PARTS
from safevf_jax.env_contract import check_env
from safevf_jax.study import run_dir
from safevf_jax.study.config import PHASES, TARGETS, StudyConfig, flag, with_setting, with_sweep


class UsageError(ValueError):
    """Bad user input: reported as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """Reports bad arguments as a UsageError: one line, exit status 2."""

    def error(self, message):
        raise UsageError(message)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows every option's default and keeps the epilog's line breaks."""


@dataclasses.dataclass(frozen=True)
class Options:
    """What a command asks for beyond the study's config."""

    out: Path
    resume: Path | None
    progress: bool
    print_config: bool


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


def argument_type(parse):
    """``parse``'s ValueError as argparse's usage error."""

    def read(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    return read


def name_value(text: str):
    """``NAME=VALUE`` -> (name, value): VALUE as a Python literal, else the text."""
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def phase_setting(text: str):
    """``PHASE.FIELD=VALUE`` -> (phase, field, value)."""
    if "." not in text.partition("=")[0] or "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not PHASE.FIELD=VALUE")
    target, value = name_value(text)
    phase, _, name = target.partition(".")
    if phase not in TARGETS:
        raise argparse.ArgumentTypeError(
            f"{text!r}: phase {phase!r} is not one of {', '.join(TARGETS)}"
        )
    return phase, name, value


def sweep_setting(text: str):
    """``PHASE.FIELD=V1,V2,...`` -> (phase, field, [floats]), one value per seed."""
    phase, name, _ = phase_setting(text)
    try:
        values = [float(v) for v in text.partition("=")[2].split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the values must be numbers") from None
    return phase, name, values


def train_config_table(config: StudyConfig) -> str:
    """Every ``TrainConfig`` field with each phase's value, whether it is
    sweepable, and its meaning."""
    docs = TrainConfig.docs()
    rows = [("field", "flat name", *PHASES, "sweepable", "meaning")]
    part = None
    # PATHS lists the fields part by part: a heading where the part changes.
    for name, dotted in PATHS.items():
        if dotted.partition(".")[0] != part:
            part = dotted.partition(".")[0]
            rows.append((f"{part}: {PARTS[part].__doc__}",))
        values = (str(config.phase(p).get(name)) for p in PHASES)
        rows.append((dotted, name, *values, "yes" if name in SWEEPABLE else "", docs[name]))
    widths = [max(len(r[i]) for r in rows if len(r) > 1) for i in range(len(PHASES) + 3)]
    lines = [
        f"TrainConfig fields of preset {config.preset!r}, changed with --set PHASE.FIELD=VALUE",
        "(PHASE: lss, tlss, sacpa, task = tlss and sacpa, all = all three; repeatable);",
        "FIELD is the field's path (penalty.lr) or its flat name (penalty_lr).",
        "A sweepable field is one in HParams: it may take one value per seed",
        "(--sweep PHASE.FIELD=V1,V2,...), vmapped with the seeds; all others are fixed for",
        "the run.",
    ]
    for row in rows:
        if len(row) == 1:
            lines.append(f" {row[0]}")
            continue
        cells = [c.ljust(w) for c, w in zip(row, widths, strict=False)]
        lines.append("  " + "  ".join(cells + [row[-1]]))
    return "\n".join(lines)


def _add_fields(group, settings) -> None:
    for f in dataclasses.fields(settings):
        default = getattr(settings, f.name)
        kwargs = {"dest": f.name, "default": default, "help": f.metadata["doc"]}
        if isinstance(default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif f.metadata.get("parse"):
            kwargs["type"] = argument_type(f.metadata["parse"])
            kwargs["metavar"] = f.metadata.get("metavar")
        elif f.metadata.get("positive"):
            kwargs["type"], kwargs["metavar"] = positive_int, "N"
        elif isinstance(default, int | float):
            kwargs["type"] = type(default)
        group.add_argument(f"--{flag(f.name)}", **kwargs)


def _parser(prog: str, description: str, presets: dict, base: StudyConfig) -> Parser:
    p = Parser(
        prog=prog,
        description=description,
        epilog=train_config_table(base),
        formatter_class=HelpFormatter,
    )
    p.add_argument("--preset", default=base.preset, help=f"starting settings: {', '.join(presets)}")
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder for run folders")
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="go on with an interrupted run from its latest checkpoint, with the run's own "
        "config (other options but --no-progress and --print-config are ignored)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--print-config", action="store_true", help="print the config as JSON, exit")
    p.add_argument(
        "--set",
        type=phase_setting,
        action="append",
        default=[],
        metavar="PHASE.FIELD=VALUE",
        help="change a TrainConfig field (listed below), e.g. task.gamma=0.9",
    )
    p.add_argument(
        "--sweep",
        type=sweep_setting,
        action="append",
        default=[],
        metavar="PHASE.FIELD=V1,V2,...",
        help=f"one value per seed of a sweepable field ({', '.join(SWEEPABLE)}; "
        "see the table below), vmapped with the seeds; repeatable",
    )
    for title, settings in (("run", base.run), ("evaluation", base.eval), ("task", base.task)):
        _add_fields(p.add_argument_group(f"{title} settings"), settings)
    return p


def parse(spec, argv) -> tuple[StudyConfig, Options]:
    """The study's config from the command line: the preset, changed by the
    flags, then ``--set`` and ``--sweep`` in order; with ``--resume``, the
    run's own config. Raises UsageError on bad input."""
    argv = sys.argv[1:] if argv is None else list(argv)
    pre = Parser(add_help=False)
    pre.add_argument("--preset", default=next(iter(spec.presets)))
    preset = pre.parse_known_args(argv)[0].preset
    if preset not in spec.presets:
        raise UsageError(f"--preset {preset!r}: allowed {', '.join(spec.presets)}")
    base = spec.presets[preset]
    args = _parser(spec.command, spec.description, spec.presets, base)
    args = args.parse_args(argv)
    options = Options(args.out, args.resume, not args.no_progress, args.print_config)
    if args.resume is not None:
        try:
            return run_dir.read_study(args.resume.absolute(), spec), options
        except run_dir.RunDirError as err:
            raise UsageError(str(err)) from None

    def fields_of(settings):
        return {f.name: getattr(args, f.name) for f in dataclasses.fields(settings)}

    run = dataclasses.replace(base.run, **fields_of(base.run))
    if run.safety_checkpoint is not None:
        run = dataclasses.replace(
            run, safety_checkpoint=str(Path(run.safety_checkpoint).absolute())
        )
    config = base.replace(
        run=run,
        eval=dataclasses.replace(base.eval, **fields_of(base.eval)),
        task=dataclasses.replace(base.task, **fields_of(base.task)),
    )
    try:
        for target, name, value in args.set:
            config = with_setting(config, target, name, value)
    except ValueError as err:
        raise UsageError(f"--set {err}") from None
    try:
        for target, name, values in args.sweep:
            config = with_sweep(config, target, name, values)
    except ValueError as err:
        raise UsageError(f"--sweep {err}") from None
    try:
        return config.validate(), options
    except ValueError as err:
        raise UsageError(str(err)) from None


def print_config(config: StudyConfig) -> None:
    print(json.dumps(config.to_dict(), indent=2))


def cli(main: Callable, argv=None) -> int:
    """Runs ``main(argv)``; bad input becomes one line on stderr and exit status 2.

    A process launched as one of a multi-host job joins it first: jax allows
    that only before its first computation."""
    joined = sharding.initialize_distributed()
    try:
        return main(argv)
    except Exception as err:
        return failed(err, joined)


def failed(err: Exception, joined: bool) -> int:
    """The exit status of a command that raised ``err``: a UsageError is one
    line on stderr and status 2. Any other error is raised again, and in a
    multi-host job (``joined``) it first stops the whole job at once
    (``sharding.stop_job``)."""
    if isinstance(err, UsageError):
        print(f"error: {err}", file=sys.stderr)
        return 2
    if joined:
        sharding.stop_job(err)
    raise err


def check_envs(spec, config: StudyConfig) -> None:
    """A UsageError, before any run folder exists, for a phase that asks its
    env for what it lacks: an action grid too large for it (only an explicit
    grid can be: "auto" samples beyond one actuator), a failure margin for
    the safety Bellman backup, or the observation components that the
    critics' normaliser has entries for."""

    def asks(phase: str) -> bool:
        cfg = config.phase(phase)
        return (
            cfg.search.kind == "grid"
            or cfg.critic.objective == "safety_bellman"
            or bool(cfg.normaliser.shift or cfg.normaliser.scale)
        )

    phases = [p for p in config.phases_to_run if asks(p)]
    if not phases:
        return
    envs = spec.make_envs(config)
    for phase in phases:
        cfg = config.phase(phase)
        env = envs.safety if phase == "lss" else envs.task
        try:
            if cfg.search.kind == "grid":
                ActionSearch.of(cfg.search, env.action_size)
            if cfg.critic.objective == "safety_bellman":
                check_env(env, needs_margin=True)
            cfg.check_observation_size(env.observation_size)
        except ValueError as err:
            raise UsageError(f"{phase}: {err}") from None
