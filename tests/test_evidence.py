"""The evidence the docs cite: every result table of the README and of
docs/results.md that names a committed run folder (``docs/runs/<name>/``)
holds only rows of that run's ``table.md``, and that ``table.md`` is what the
report makes of the folder's ``results.json``."""

import json
import re
from pathlib import Path

import pytest

from safevf_jax.study import report

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "docs" / "runs"
DOCS = (ROOT / "README.md", ROOT / "docs" / "results.md")
RUN_FOLDER = re.compile(r"Run folder: `(docs/runs/[^`/]+)`")
# What a committed run folder holds, and the most its metrics may weigh.
RUN_FILES = ("results.json", "table.md", "study.json")
MAX_METRICS_BYTES = 1_000_000


def tables(text: str) -> list[tuple[str | None, list[str]]]:
    """Each markdown table of ``text`` with the run folder named since the
    table before it (None if none): (folder, its rows)."""
    found, rows, folder = [], [], None
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            rows.append(line.strip())
            continue
        if rows:
            found.append((folder, rows))
            rows, folder = [], None
        match = RUN_FOLDER.search(line)
        if match:
            folder = match.group(1)
    return found


def cited() -> list[tuple[str, str, list[str]]]:
    return [
        (doc.name, folder, rows)
        for doc in DOCS
        for folder, rows in tables(doc.read_text())
        if folder is not None
    ]


CITED = cited()


def test_the_docs_cite_committed_runs_that_exist():
    assert CITED
    assert all((ROOT / folder).is_dir() for _, folder, _ in CITED)


def test_the_parser_finds_a_folder_only_for_the_table_after_it():
    text = "Run folder: `docs/runs/a`.\n\n| x |\n|---|\n\nno folder\n\n| y |\n"
    assert tables(text) == [("docs/runs/a", ["| x |", "|---|"]), (None, ["| y |"])]


@pytest.mark.parametrize("folder", sorted(p.name for p in RUNS.iterdir() if p.is_dir()))
def test_a_committed_run_folder_holds_its_evidence_and_no_checkpoints(folder):
    path = RUNS / folder
    assert all((path / name).is_file() for name in RUN_FILES)
    assert not (path / "checkpoints").exists() and not (path / "progress").exists()
    metrics = path / "metrics.npz"
    assert not metrics.exists() or metrics.stat().st_size < MAX_METRICS_BYTES
    results = json.loads((path / "results.json").read_text())
    assert results["complete"] and results["provenance"]["commit"]
    # table.md is the report of results.json, as the run wrote it.
    assert (path / "table.md").read_text() == report.table(results)


@pytest.mark.parametrize(
    "doc, folder, rows", CITED, ids=[f"{d}:{f}:{r[0][:30]}" for d, f, r in CITED]
)
def test_every_cited_row_is_a_row_of_its_runs_table(doc, folder, rows):
    table = (ROOT / folder / "table.md").read_text().splitlines()
    missing = [row for row in rows if row not in table]
    assert missing == [], f"{doc} cites {folder}, whose table.md lacks these rows"
