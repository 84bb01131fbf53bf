"""Run folders: making them, writing their JSON safely, and reading one back to resume.

A run folder holds ``study.json`` (the ``StudyConfig``), ``results.json``
(``complete`` false until the last phase is done), ``table.md``, the figures,
``checkpoints/`` and, while a phase runs, ``progress/<phase>/``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from safevf_jax import sharding
from safevf_jax.study.config import StudyConfig

STUDY_FILE = "study.json"
RESULTS_FILE = "results.json"


class RunDirError(ValueError):
    """A run folder that cannot be made or resumed."""


def new_run_dir(root: Path, prefix: str) -> Path:
    """A fresh folder under ``root``; an existing name gets a numbered suffix.
    The primary process makes it; every process gets its name."""
    made = _make_run_dir(root, prefix) if sharding.is_primary() else ""
    return Path(sharding.primary_text(str(made)))


def _make_run_dir(root: Path, prefix: str) -> Path:
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirError(f"--out {str(root)!r}: cannot make the folder ({err.strerror})") from None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{prefix}-{stamp}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path.absolute()
        except FileExistsError:
            continue
    raise RunDirError(f"could not find a fresh run folder under {str(root)!r}")


def finite_or_none(obj):
    """Strict JSON: a diverged seed's NaN or inf becomes null."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    return obj


def write_json(path: Path, obj) -> None:
    """Writes through a temporary file and a rename, so a kill mid-write
    leaves the previous file whole. Only the primary process writes."""
    if not sharding.is_primary():
        return
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(finite_or_none(obj), indent=2, allow_nan=False))
    os.replace(tmp, path)


def start(root: Path, config: StudyConfig, results: dict) -> Path:
    """A new run folder with a first, incomplete ``results.json`` and the config."""
    path = new_run_dir(root, config.env)
    write_json(path / RESULTS_FILE, results)
    # Written last: a folder with a study.json has a results.json to go on from.
    write_json(path / STUDY_FILE, config.to_dict())
    return path


def read_results(path: Path) -> dict:
    """The ``results.json`` of run folder ``path``; RunDirError naming ``path``
    when it has none, or one that is not a run's (a JSON object with a config)."""
    try:
        results = json.loads((Path(path) / RESULTS_FILE).read_text())
    except (OSError, ValueError):
        results = None
    if not isinstance(results, dict) or not isinstance(results.get("config"), dict):
        raise RunDirError(f"{str(path)!r} is not a run folder (no valid {RESULTS_FILE})")
    return results


def seeds_of(results: dict) -> tuple[int, int]:
    """A run's (base seed, seed count): two runs with the same pair share seed i's keys."""
    run = results["config"]["run"]
    return run["base_seed"], run["seeds"]


def read_study(path: Path, spec) -> StudyConfig:
    """The config of the unfinished run folder ``path`` of ``spec``'s study.

    Raises RunDirError naming what is wrong: no folder, not a run folder,
    another env's run, no results, a finished run."""
    if not path.is_dir():
        raise RunDirError(f"--resume {str(path)!r}: no such run folder")
    try:
        saved = json.loads((path / STUDY_FILE).read_text())
        env = saved["env"]
    except (OSError, ValueError, KeyError, TypeError):
        raise RunDirError(
            f"--resume {str(path)!r} is not a run folder of this project (no valid {STUDY_FILE})"
        ) from None
    if env != spec.env_name:
        raise RunDirError(
            f"--resume {str(path)!r} is a {env!r} run; this study is {spec.env_name!r}"
        )
    try:
        config = StudyConfig.from_dict(saved, spec.task_cls).validate()
    except (KeyError, TypeError, ValueError) as err:
        raise RunDirError(
            f"--resume {str(path)!r}: its {STUDY_FILE} is not valid ({err})"
        ) from None
    try:
        complete = read_results(path)["complete"]
    except (RunDirError, KeyError):
        raise RunDirError(
            f"--resume {str(path)!r}: its {RESULTS_FILE} is missing or unreadable"
        ) from None
    if complete:
        raise RunDirError(f"--resume {str(path)!r}: that run is finished; start a new one")
    return config
