"""The evidence the docs cite. Every result table of the README and of
docs/results.md names where its rows come from (a table of
docs/method-choices.md may): a committed run folder
(``docs/runs/<name>/``), whose ``table.md`` must hold each row, or a command of
the study tools over committed folders, which the test runs and whose output
must hold each row. Each folder's ``table.md`` is what the report makes of its
``results.json``."""

import contextlib
import io
import json
import re
import shlex
from pathlib import Path

import pytest

from experiments import break_even as break_even_cli
from experiments import compare as compare_cli
from experiments import rerun as rerun_cli
from safevf_jax.study import report
from safevf_jax.study.config import StudyConfig

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "docs" / "runs"
DOCS = (ROOT / "README.md", ROOT / "docs" / "results.md")
# Docs whose tables are checked where they cite a source; the others are method notes.
CITING = (ROOT / "docs" / "method-choices.md",)
# Docs of benchmark figures, whose outputs are not committed: each table names its command.
BENCHMARKS = (ROOT / "docs" / "performance.md",)
RUN_FOLDER = re.compile(r"Run folder: `(docs/runs/[^`/]+)`")
ROWS_FROM = re.compile(r"[Rr]ows from `python -m experiments\.(compare|break_even|rerun) ([^`]+)`")
TOOLS = {"compare": compare_cli.main, "break_even": break_even_cli.main, "rerun": rerun_cli.main}
# What a committed run folder holds, and the most its metrics may weigh.
RUN_FILES = ("results.json", "table.md", "study.json")
MAX_METRICS_BYTES = 1_000_000


def result_text(doc: Path) -> str:
    text = doc.read_text()
    if doc.name == "README.md":
        text = text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    return text


def tables_with_prose(text: str) -> list[tuple[str, list[str]]]:
    """Each table of ``text`` with the prose since the table before it."""
    found, rows, prose = [], [], []
    for line in text.splitlines() + [""]:
        if line.lstrip().startswith("|"):
            rows.append(line.strip())
            continue
        if rows:
            found.append((" ".join(prose).strip(), rows))
            rows, prose = [], []
        prose.append(line.strip())
    return found


def tables(text: str) -> list[tuple[str | None, list[str]]]:
    """Each markdown table of ``text``, indented or not, with the source named
    in the text since the table before it (None if none): a run folder, or
    ``"tool args"``. A table that follows another with no text between shares
    its source."""
    found = []
    for said, rows in tables_with_prose(text):
        shared = found[-1][0] if found and not said else None
        found.append((source(said) or shared, rows))
    return found


def source(prose: str) -> str | None:
    """The last source ``prose`` names."""
    named = [(m.start(), m.group(1)) for m in RUN_FOLDER.finditer(prose)]
    named += [(m.start(), f"{m.group(1)} {m.group(2)}") for m in ROWS_FROM.finditer(prose)]
    return max(named)[1] if named else None


def result_tables(doc: Path) -> list[tuple[str | None, list[str]]]:
    """The tables of ``doc`` that report results: all of docs/results.md's,
    the README's under "## Results"."""
    return tables(result_text(doc))


def cited() -> list[tuple[str, str, list[str]]]:
    return [
        (doc.name, found, rows)
        for doc in (*DOCS, *CITING)
        for found, rows in (result_tables(doc) if doc in DOCS else tables(doc.read_text()))
        if found is not None
    ]


def output_of(found: str, tmp_path: Path) -> list[str]:
    """The lines a cited source holds: a folder's ``table.md``, or what the
    cited tool prints (break-even's files go to ``tmp_path``)."""
    if found.startswith("docs/runs/"):
        return (ROOT / found / "table.md").read_text().splitlines()
    tool, *argv = shlex.split(found)
    argv = [str(ROOT / a) if a.startswith("docs/runs/") else a for a in argv]
    if tool == "break_even":
        argv += ["--out", str(tmp_path)]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = TOOLS[tool](argv)
    # A rerun that disagrees with its committed run exits 1 and prints why.
    assert status == 0 or (tool == "rerun" and status == 1), found
    return printed.getvalue().splitlines()


CITED = cited()


def folders(found: str) -> list[str]:
    return [a for a in shlex.split(found) if a.startswith("docs/runs/")]


def test_every_result_table_names_committed_runs_that_exist():
    unnamed = [
        (doc.name, rows[0]) for doc in DOCS for found, rows in result_tables(doc) if found is None
    ]
    assert unnamed == []
    named = [folders(found) for _, found, _ in CITED]
    assert all(named) and all((ROOT / f).is_dir() for group in named for f in group)


# A table whose numbers a named command printed, where that output was not
# committed: it names its source, which the suite cannot check.
COMMAND = re.compile(r"`python -m experiments\.\w+|\(output not committed\)")


def test_every_table_names_its_source():
    unnamed = []
    for doc in (*DOCS, *CITING, *BENCHMARKS):
        last = None
        for said, rows in tables_with_prose(result_text(doc)):
            named = bool(source(said) or COMMAND.search(said)) or (not said and last)
            if not named:
                unnamed.append((doc.name, rows[0]))
            last = named
    assert unnamed == []


def test_the_parser_finds_a_source_only_for_the_table_after_it():
    text = (
        "Run folder: `docs/runs/a`.\n\n| x |\n|---|\n\n| w |\n\nno folder\n\n| y |\n\n"
        "Rows from `python -m experiments.compare\ndocs/runs/b --last 3`:\n\n| z |\n"
    )
    assert tables(text) == [
        ("docs/runs/a", ["| x |", "|---|"]),
        ("docs/runs/a", ["| w |"]),
        (None, ["| y |"]),
        ("compare docs/runs/b --last 3", ["| z |"]),
    ]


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
    "doc, found, rows", CITED, ids=[f"{d}:{f[:40]}:{r[0][:30]}" for d, f, r in CITED]
)
def test_every_cited_table_is_a_table_of_its_source_in_its_order(doc, found, rows, tmp_path):
    lines = [line.strip() for line in output_of(found, tmp_path)]
    assert in_order_under_its_head(rows, lines), f"{doc} cites {found}, whose tables lack it"


def in_order_under_its_head(rows: list[str], lines: list[str]) -> bool:
    """Whether some table of ``lines`` has ``rows[0]`` as its head and holds
    the other rows, in their order."""
    for start, line in enumerate(lines):
        if line != rows[0]:
            continue
        block = []
        for below in lines[start + 1 :]:
            if not below.startswith("|"):
                break
            block.append(below)
        rest = iter(block)
        if all(row in rest for row in rows[1:]):
            return True
    return False


@pytest.mark.parametrize("path", sorted(RUNS.glob("*/compare.md")), ids=lambda p: p.parent.name)
def test_a_committed_compare_output_is_what_its_command_prints(path, tmp_path):
    head, _, body = path.read_text().partition("\n\n")
    command = re.fullmatch(r"Output of `python -m experiments\.compare ([^`]+)`:", head)
    assert command, f"{path}: its first line names no compare command"
    assert body.splitlines() == output_of(f"compare {command.group(1)}", tmp_path)


def test_a_table_is_checked_by_its_head_and_its_rows_order():
    source = ["| a | b |", "|---|---|", "| 1 | 2 |", "| 3 | 4 |", "", "| c |", "| 5 |"]
    assert in_order_under_its_head(["| a | b |", "|---|---|", "| 3 | 4 |"], source)
    assert not in_order_under_its_head(["| a | b |", "| 3 | 4 |", "| 1 | 2 |"], source)
    assert not in_order_under_its_head(["| a | b |", "| 5 |"], source)
    assert not in_order_under_its_head(["| x | b |", "| 1 | 2 |"], source)


# A run folder named in a sentence, and the numbers with decimals it states.
CITED_FOLDER = re.compile(r"`(docs/runs/[A-Za-z0-9_.\-]+)`")
DECIMAL = re.compile(r"(?<![\w.])\d[\d,]*\.\d+(?![\w])")
# The committed outputs a sentence's numbers may come from, in a run folder.
OUTPUTS = ("table.md", "break_even.md", "compare.md")


def cited_numbers(text: str) -> list[tuple[str, list[str], str]]:
    """``(number, folders, sentence)`` for each decimal number in a sentence
    of ``text``'s prose that names run folders."""
    found = []
    for para in re.split(r"\n\s*\n", text):
        if para.lstrip().startswith("|"):
            continue
        for sentence in re.split(r"(?<=[.:;])\s+(?=[A-Z*(])", " ".join(para.split())):
            folders = CITED_FOLDER.findall(sentence)
            numbers = DECIMAL.findall(CITED_FOLDER.sub("", sentence))
            found += [(n, folders, sentence) for n in numbers if folders]
    return found


def test_sentences_are_split_and_their_numbers_tied_to_the_folders_they_name():
    text = "TL-SS fell 2.8 times (`docs/runs/a`). SAC-PA 1.5, no folder.\n\n| 9.9 |"
    sentence = "TL-SS fell 2.8 times (`docs/runs/a`)."
    assert cited_numbers(text) == [("2.8", ["docs/runs/a"], sentence)]


NUMBERS = [
    (doc.name, number, folders, sentence)
    for doc in (*DOCS, *CITING)
    for number, folders, sentence in cited_numbers(doc.read_text())
]


@pytest.mark.parametrize(
    "doc, number, folders, sentence", NUMBERS, ids=[f"{d}:{n}" for d, n, _, _ in NUMBERS]
)
def test_every_number_beside_a_run_folder_is_in_its_committed_outputs(
    doc, number, folders, sentence
):
    assert in_committed_outputs(number, folders), f"{doc}: {sentence}"


def in_committed_outputs(number: str, folders: list[str]) -> bool:
    texts = [(ROOT / f / name) for f in folders for name in OUTPUTS]
    committed = " ".join(p.read_text() for p in texts if p.is_file()).replace(",", "")
    return number.replace(",", "") in committed


def test_a_changed_prose_number_is_caught():
    # The README's own sentence, with one digit of its figure changed.
    readme = (ROOT / "README.md").read_text()
    said = [(n, f, s) for n, f, s in cited_numbers(readme) if n == "0.7318"]
    assert said, "the README no longer states 0.7318 beside its folder"
    number, folders, sentence = said[0]
    assert in_committed_outputs(number, folders)
    changed = sentence.replace("0.7318", "0.7319")
    ((wrong, where, _),) = [c for c in cited_numbers(changed) if c[0] == "0.7319"]
    assert not in_committed_outputs(wrong, where)


def test_a_row_taken_from_another_table_is_caught(tmp_path):
    # A cited table of results.md, its last row swapped for the same row of another run.
    doc, found, rows = next(c for c in CITED if c[1] == "docs/runs/pendulum-heldout")
    lines = [line.strip() for line in output_of(found, tmp_path)]
    assert in_order_under_its_head(rows, lines)
    other = (RUNS / "pendulum-heldout-plain" / "table.md").read_text().splitlines()
    label = rows[-1].split("|")[1]
    (swapped,) = [r for r in other if r.split("|")[1:2] == [label] and r != rows[-1]][:1]
    assert not in_order_under_its_head([*rows[:-1], swapped], lines)


@pytest.mark.parametrize("folder", sorted(p.name for p in RUNS.iterdir() if p.is_dir()))
def test_every_committed_study_json_loads_as_its_study_s_config(folder):
    saved = json.loads((RUNS / folder / "study.json").read_text())
    spec = compare_cli.builtin_spec(saved["env"])
    config = StudyConfig.from_dict(saved, spec.task_cls)
    for phase in ("lss", "tlss", "sacpa"):
        assert config.phase(phase).validate() is not None
