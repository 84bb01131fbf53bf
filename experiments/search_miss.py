"""How often the sampled action search misses a safe action that the dense grid finds.

    python -m experiments.search_miss RUN [--budgets 16 32 64 128] [--steps 0 3]

RUN is a one-actuator study's run folder with its checkpoints (the cart-pole
or the hovership), where the grid of ``action_grid_size`` actions is exact
enough to be the reference. At the fixed states that the study scores Q̂_V
on, every seed's supervisor is asked whether some action is safe, by the
grid and by the sampled search at each budget (candidates per state) and
number of ascent steps. A miss is a state where the grid finds one and the
search does not; the table gives misses as a share of all states and of the
states the grid calls viable, the mean over seeds and the worst seed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

from safevf_jax import StudyConfig, load_supervisor
from safevf_jax.action_search import ASCENT_STARTS
from safevf_jax.arguments import ArgumentParser
from safevf_jax.studies import builtin_spec
from safevf_jax.study.cli import UsageError, cli, positive_int
from safevf_jax.supervisor import search_misses


def table(rows: list[dict], n_states: int) -> str:
    lines = [
        f"Misses of the sampled search against the grid, at {n_states:,} states "
        "(mean over seeds, worst seed):",
        "",
        "| candidates | ascent steps | missed, of all states | missed, of grid-viable states "
        "| safe action found where the grid has none |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [
            f"{np.mean(r[k]):.4f} ({np.max(r[k]):.4f})"
            for k in ("of_states", "of_viable", "found_beyond_grid")
        ]
        lines.append(f"| {r['budget']} | {r['steps']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = ArgumentParser(
        prog="python -m experiments.search_miss",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run", type=Path, help="a one-actuator study's run folder, with checkpoints")
    p.add_argument("--budgets", type=positive_int, nargs="+", default=[16, 32, 64, 128])
    p.add_argument("--steps", type=int, nargs="+", default=[0, 3])
    p.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    args = p.parse_args(argv)
    results = args.run / "results.json"
    if not results.is_file():
        raise UsageError(f"{args.run}: no results.json; pass a study's run folder")
    config_dict = json.loads(results.read_text())["config"]
    try:
        spec = builtin_spec(config_dict["env"])
    except ValueError as err:
        raise UsageError(f"{args.run}: {err}") from None
    config = StudyConfig.from_dict(config_dict, spec.task_cls)
    truth = spec.ground_truth(config) if spec.ground_truth else None
    if truth is None:
        raise UsageError(f"{args.run}: its study has no fixed states to score on")
    supervisor = load_supervisor(args.run)
    if supervisor.action_size != 1:
        raise UsageError(
            f"{args.run}: {supervisor.action_size} actuators; the grid is the reference "
            "for one only"
        )
    for steps in args.steps:
        if steps < 0:
            raise UsageError(f"--steps {steps}: must be >= 0")
    obs = np.asarray(truth.obs)
    key = jax.random.PRNGKey(0)
    rows = []
    for steps in args.steps:
        for budget in args.budgets:
            if budget <= ASCENT_STARTS * steps:
                continue
            key, k = jax.random.split(key)
            rows.append(search_misses(supervisor, obs, budget=budget, steps=steps, key=k))
    print(table(rows, len(obs)))
    if args.out is not None:
        args.out.write_text(json.dumps({"run": str(args.run), "rows": rows}, indent=2))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(cli(main))
