"""The command line that solves (or loads) an env's viability kernel and
checks it: its convergence over the horizon, optionally its difference from
another resolution, and the simulation checks (``checks``), as JSON."""

from __future__ import annotations

import argparse
import json

from safevf_jax.arguments import ArgumentParser
from safevf_jax.truth.bracket import bracket, recheck
from safevf_jax.truth.checks import (
    CHECK_SECONDS,
    convergence,
    simulation_checks,
    symmetric_difference,
)
from safevf_jax.truth.controllers import CONTROLLERS


def parser_for(truth, prog: str, description: str) -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=truth.points, help="grid points per axis")
    parser.add_argument(
        "--horizon", type=float, default=truth.horizon, help="seconds solved backwards"
    )
    parser.add_argument(
        "--check-points", type=int, default=0, help="also solve this resolution, compare (0: no)"
    )
    parser.add_argument("--samples", type=int, default=10_000, help="states per simulation check")
    parser.add_argument(
        "--controller", choices=CONTROLLERS, default="greedy", help="the checks' controller"
    )
    parser.add_argument(
        "--hold", type=int, default=1, help="steps the greedy controller looks ahead"
    )
    parser.add_argument(
        "--witness-points", type=int, default=0,
        help="also run this resolution's controller from the same states (0: no)",
    )  # fmt: skip
    parser.add_argument(
        "--witness-horizon", type=float, default=None, help="its horizon (default: --horizon)"
    )
    parser.add_argument(
        "--recheck-seconds", type=float, default=0.0,
        help="only this: rerun the bracket's 10-s certificates for this many seconds and "
        "print how many still hold (0: no)",
    )  # fmt: skip
    parser.add_argument(
        "--bracket-states", type=int, default=250, help="the rechecked bracket's states a stratum"
    )
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    return parser


def parse(parser: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """The flags, each checked before anything is solved; a bad one exits 2."""
    args = parser.parse_args(argv)
    for flag, value, least in (
        ("--points", args.points, 5), ("--samples", args.samples, 1), ("--hold", args.hold, 1)
    ):  # fmt: skip
        if value < least:
            parser.error(f"{flag} {value}: must be at least {least}")
    for flag, value in (("--check-points", args.check_points),
                        ("--witness-points", args.witness_points)):  # fmt: skip
        if value and value < 5:
            parser.error(f"{flag} {value}: must be 0 (none) or at least 5")
    if args.hold != 1 and args.controller != "greedy":
        parser.error(f"--hold {args.hold}: only the greedy controller holds actions")
    if args.recheck_seconds and args.recheck_seconds < CHECK_SECONDS:
        parser.error(
            f"--recheck-seconds {args.recheck_seconds}: must be 0 (none) or at least "
            f"{CHECK_SECONDS:g}, the certificates' own horizon"
        )
    if args.bracket_states < 1:
        parser.error(f"--bracket-states {args.bracket_states}: must be at least 1")
    if args.witness_horizon is None:
        args.witness_horizon = args.horizon
    for flag, value in (("--horizon", args.horizon), ("--witness-horizon", args.witness_horizon)):
        if not value >= 1.0:
            parser.error(f"{flag} {value}: must be at least 1 second")
    return args


def check_command(truth, argv=None, *, prog: str, description: str) -> int:
    """The command line that solves (or loads) ``truth``'s kernel, prints its
    convergence, optionally its difference from another resolution, and the
    simulation checks, as JSON."""
    args = parse(parser_for(truth, prog, description), argv)
    if args.recheck_seconds:
        sample = bracket(truth, args.points, args.horizon, per_stratum=args.bracket_states)
        kernel = truth.kernel(args.points, args.horizon)
        report = recheck(truth, sample, kernel, args.recheck_seconds)
        print(json.dumps(report, indent=2), flush=True)
        _write(args.out, report)
        return 0
    kernel = truth.kernel(args.points, args.horizon)
    report = convergence(kernel, args.points, args.horizon)
    if args.check_points:
        other = truth.kernel(args.check_points, args.horizon)
        report["check_points"] = args.check_points
        report["check_volume"] = float(other.volumes[-1])
        report["symmetric_difference"] = symmetric_difference(kernel, other)
    report["hold"] = args.hold
    witness = None
    if args.witness_points:
        witness = truth.kernel(args.witness_points, args.witness_horizon)
        report["witness"] = {"points": args.witness_points, "horizon_s": args.witness_horizon}
    print(json.dumps(report, indent=2), flush=True)
    report |= simulation_checks(
        truth, kernel, args.samples, report=lambda f: print(json.dumps(f), flush=True),
        hold=args.hold, controller_name=args.controller, witness=witness,
    )  # fmt: skip
    _write(args.out, report)
    return 0


def _write(path, report: dict) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(report, f, indent=2)
