"""TL-SS against SAC-PA on the same seeds, seed by seed: what a target on the two arms reads.

Seed i of both arms shares its keys, so the per-seed differences and the ratio
of the means with its paired interval are the figures a target such as
"failures ≤ 1/10 of SAC-PA's" or "return no lower" is judged on. The two arms
may come from one run folder, or TL-SS from one and SAC-PA from another run
on the same seeds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safevf_jax.study import run_dir
from safevf_jax.study.compare import kept_seeds
from safevf_jax.study.intervals import fmt_ci, ratio_ci

HEAD = (
    "| figure | TL-SS | SAC-PA | TL-SS − SAC-PA, paired | TL-SS ÷ SAC-PA, paired "
    "| seeds TL-SS better |"
)
# Each figure: its results key, its digits, and whether more is better.
FIGURES = (
    ("real failures per env step", "failure_rate", 4, False),
    ("final test return", "final_return", 1, True),
    ("final discounted test return", "final_discounted_return", 1, True),
)


def fmt_ratio(ratio, digits: int = 3) -> str:
    if ratio is None:
        return "n/a"
    value, low, high = ratio
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def rows(tlss_path: Path, sacpa_path: Path | None = None) -> list[str]:
    """The arms table: each ``FIGURES`` figure of TL-SS (from ``tlss_path``)
    and SAC-PA (from ``sacpa_path``, else the same folder) on their shared
    seeds. Raises ``RunDirError`` for a folder that is not a run folder, and
    ValueError for a missing arm or runs on other seeds."""
    tlss = run_dir.read_results(tlss_path)
    sacpa = tlss if sacpa_path is None else run_dir.read_results(sacpa_path)
    if "tlss" not in tlss or "sacpa" not in sacpa:
        missing = "TL-SS" if "tlss" not in tlss else "SAC-PA"
        raise ValueError(f"no {missing} phase in {str(sacpa_path or tlss_path)!r}")
    if run_dir.seeds_of(tlss) != run_dir.seeds_of(sacpa):
        raise ValueError(
            f"{str(tlss_path)!r} and {str(sacpa_path)!r} ran other seeds: "
            "the arms pair seed by seed"
        )
    seeds = sorted(set(kept_seeds(tlss, "tlss")) & set(kept_seeds(sacpa, "sacpa")))
    out = [HEAD, "|---" * HEAD.count("| ") + "|"]
    for title, key, digits, more_better in FIGURES:
        a = np.asarray([tlss["tlss"][key][i] for i in seeds], float)
        b = np.asarray([sacpa["sacpa"][key][i] for i in seeds], float)
        better = (a > b) if more_better else (a < b)
        cells = [
            title, fmt_ci(a, digits), fmt_ci(b, digits), fmt_ci(a - b, digits),
            fmt_ratio(ratio_ci(a, b)), f"{int(better.sum())} of {len(seeds)}",
        ]  # fmt: skip
        out.append("| " + " | ".join(cells) + " |")
    return out
