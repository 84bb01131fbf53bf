"""Hand-made ``results.json`` phase entries, for tests of what reads them."""

import dataclasses

from safevf_jax.study.records import RECORDS


def phase_entry(phase: str, n_seeds: int, **given) -> dict:
    """A ``results.json`` entry of ``phase``: ``given``, and every other metric
    its record needs 0 (False for ``diverged``) for each of ``n_seeds``."""
    needed = RECORDS[phase].required()
    return {name: [0] * n_seeds for name in needed} | {"diverged": [False] * n_seeds} | given


def metrics_of(phase: str, per_seed: dict) -> dict:
    """The entries of ``per_seed`` that ``phase``'s record has a field for."""
    names = {f.name for f in dataclasses.fields(RECORDS[phase])}
    return {k: v for k, v in per_seed.items() if k in names}
