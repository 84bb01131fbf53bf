"""The evidence the docs cite. Every result table of the README and of
docs/results.md names where its rows come from: a committed run folder
(``docs/runs/<name>/``), whose ``table.md`` must hold each row, or a command of
the study tools over committed folders, which the test runs and whose output
must hold each row. A table of docs/method-choices.md or docs/performance.md
may instead take its figures from a committed command output
(``docs/evidence/<file>``), which must state each one, or, where that output
was not kept, name the commit its rows were recorded at. Each folder's
``table.md`` is what the report makes of its ``results.json``."""

import contextlib
import io
import json
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from experiments import break_even as break_even_cli
from experiments import compare as compare_cli
from experiments import rerun as rerun_cli
from safevf_jax.studies import builtin_spec
from safevf_jax.study import report
from safevf_jax.study.config import StudyConfig
from safevf_jax.study.records import RECORDS, record_of

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "docs" / "runs"
DOCS = (ROOT / "README.md", ROOT / "docs" / "results.md")
# Docs whose tables are checked where they cite a source; the others are method notes.
CITING = (ROOT / "docs" / "method-choices.md",)
# Docs of benchmark figures, whose outputs are not committed: each table names its command.
BENCHMARKS = (ROOT / "docs" / "performance.md",)
RUN_FOLDER = re.compile(r"Run folder: `(docs/runs/[^`/]+)`")
# A command's output, committed where no run folder holds it (benchmarks, searches).
EVIDENCE = ROOT / "docs" / "evidence"
FIGURES_FROM = re.compile(r"[Ff]igures from `(docs/evidence/[^`]+)`")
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
    """Each table of ``text`` with the prose since the table before it. A
    table is a run of lines that begin with ``|`` whose second line is its
    separator; a prose line that happens to begin with ``|x|`` is prose."""
    found, rows, prose = [], [], []
    for line in text.splitlines() + [""]:
        if line.lstrip().startswith("|"):
            rows.append(line.strip())
            continue
        if len(rows) > 1 and SEPARATOR.match(rows[1]):
            found.append((" ".join(prose).strip(), rows))
            rows, prose = [], []
        prose += rows + [line.strip()]
        rows = []
    return found


SEPARATOR = re.compile(r"\|\s*:?-{3,}")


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
    named += [(m.start(), m.group(1)) for m in FIGURES_FROM.finditer(prose)]
    named += [(m.start(), f"{m.group(1)} {m.group(2)}") for m in ROWS_FROM.finditer(prose)]
    return max(named)[1] if named else None


def result_tables(doc: Path) -> list[tuple[str | None, list[str]]]:
    """The tables of ``doc`` that report results: all of docs/results.md's,
    the README's under "## Results"."""
    return tables(result_text(doc))


def cited() -> list[tuple[str, str, list[str]]]:
    return [
        (doc.name, found, rows)
        for doc in (*DOCS, *CITING, *BENCHMARKS)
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
    """The committed folders and files a source names."""
    return [a for a in shlex.split(found) if a.startswith(("docs/runs/", "docs/evidence/"))]


def test_every_result_table_names_committed_runs_that_exist():
    unnamed = [
        (doc.name, rows[0]) for doc in DOCS for found, rows in result_tables(doc) if found is None
    ]
    assert unnamed == []
    named = [folders(found) for _, found, _ in CITED]
    assert all(named) and all((ROOT / f).exists() for group in named for f in group)


# A method note's or benchmark's table from a run whose output was not kept
# (a past sweep, a before-and-after of a change): it names the commit its rows
# were recorded at. No result table of README.md or results.md may be one.
UNKEPT = re.compile(r"\(output not kept; rows recorded by commit `([0-9a-f]{7,40})`\)")


def unchecked_tables(doc: Path) -> list[tuple[str, str | None]]:
    """``(head, commit)`` for each table of ``doc`` with no committed source:
    the commit its prose (or the table's before it, with no prose between)
    names as its rows' record, or None."""
    found, commit, text = [], None, result_text(doc)
    for (checked, rows), (said, _) in zip(tables(text), tables_with_prose(text), strict=True):
        named = UNKEPT.search(said)
        commit = named.group(1) if named else (None if said else commit)
        if checked is None:
            found.append((rows[0], commit))
    return found


@pytest.mark.parametrize("doc", DOCS, ids=lambda d: d.name)
def test_every_result_table_is_checked_against_a_committed_source(doc):
    assert unchecked_tables(doc) == []


def test_a_method_note_table_without_its_output_names_the_commit_of_its_rows():
    unnamed = [
        (doc.name, head)
        for doc in (*CITING, *BENCHMARKS)
        for head, commit in unchecked_tables(doc)
        if commit is None
    ]
    assert unnamed == []


def full_history() -> bool:
    shallow = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--is-shallow-repository"],
        capture_output=True,
        text=True,
    )
    return shallow.returncode == 0 and shallow.stdout.strip() == "false"


def doc_at(commit: str, doc: Path) -> str | None:
    """``doc`` as it was at ``commit``; None where it was not there."""
    shown = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{commit}:{doc.relative_to(ROOT)}"],
        capture_output=True,
        text=True,
    )
    return shown.stdout if shown.returncode == 0 else None


def unkept_rows(doc: Path) -> list[tuple[str, list[str]]]:
    """``(commit, rows)`` of each table of ``doc`` whose output was not kept."""
    found, commit, text = [], None, result_text(doc)
    for (checked, rows), (said, _) in zip(tables(text), tables_with_prose(text), strict=True):
        named = UNKEPT.search(said)
        commit = named.group(1) if named else (None if said else commit)
        if checked is None and commit:
            found.append((commit, rows))
    return found


def figures_missing_from(rows: list[str], text: str) -> list[str]:
    """The figures of a table's rows that ``text`` does not state."""
    plain = text.replace(",", "")
    return [
        n
        for n in table_numbers(rows)
        if not re.search(rf"(?<![\d.]){re.escape(n.replace(',', ''))}(?!\d)", plain)
    ]


@pytest.mark.skipif(not full_history(), reason="no full git history here")
def test_an_unkept_table_s_figures_are_those_its_doc_recorded_by_the_commit_it_names():
    unkept = [
        (doc, commit, rows) for doc in (*CITING, *BENCHMARKS) for commit, rows in unkept_rows(doc)
    ]
    assert len(unkept) >= 13
    for doc, commit, rows in unkept:
        recorded = doc_at(commit, doc)
        assert recorded is not None, (doc.name, commit)
        assert figures_missing_from(rows, recorded) == [], (doc.name, commit, rows[0])
    # A figure changed since its record is caught.
    doc, commit, rows = unkept[0]
    changed = [*rows[:2], rows[2] + " 987.654 |", *rows[3:]]
    assert figures_missing_from(changed, doc_at(commit, doc)) == ["987.654"]


def test_the_parser_finds_a_source_only_for_the_table_after_it():
    text = (
        "Run folder: `docs/runs/a`.\n\n| x |\n|---|\n\n| w |\n|---|\n\nno folder\n\n"
        "| y |\n|---|\n\n|x| < 1 is prose\n\n"
        "Rows from `python -m experiments.compare\ndocs/runs/b --last 3`:\n\n| z |\n|---|\n"
    )
    assert tables(text) == [
        ("docs/runs/a", ["| x |", "|---|"]),
        ("docs/runs/a", ["| w |", "|---|"]),
        (None, ["| y |", "|---|"]),
        ("compare docs/runs/b --last 3", ["| z |", "|---|"]),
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
    # Each phase entry is its record's, key for key.
    for phase in RECORDS:
        if phase in results:
            assert record_of(results, phase).to_json() == results[phase]


@pytest.mark.parametrize(
    "doc, found, rows", CITED, ids=[f"{d}:{f[:40]}:{r[0][:30]}" for d, f, r in CITED]
)
def test_every_cited_table_is_a_table_of_its_source_in_its_order(doc, found, rows, tmp_path):
    if found.startswith("docs/evidence/"):
        absent = [n for n in table_numbers(rows) if not in_committed_outputs(n, [found])]
        assert absent == [], f"{doc} cites {found}, which does not print {absent}"
        return
    lines = [line.strip() for line in output_of(found, tmp_path)]
    assert in_order_under_its_head(rows, lines), f"{doc} cites {found}, whose tables lack it"


# A figure of a table: a number, with its thousands' commas and decimals.
FIGURE = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?(?![\w])")


def table_numbers(rows: list[str]) -> list[str]:
    """The figures of a table's body, its first column (the row's label) aside."""
    cells = [cell for row in rows[2:] for cell in row.strip("|").split("|")[1:]]
    return [n.rstrip(",") for cell in cells for n in FIGURE.findall(cell)]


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
CITED_FOLDER = re.compile(r"`(docs/(?:runs|evidence)/[A-Za-z0-9_.\-]+)`")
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
    for doc in (*DOCS, *CITING, *BENCHMARKS)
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
    """Whether a committed output of ``folders`` states ``number``: a run
    folder's outputs, or a committed command output under docs/evidence/."""
    texts = [ROOT / f for f in folders if f.startswith("docs/evidence/")]
    texts += [(ROOT / f / name) for f in folders for name in OUTPUTS]
    committed = " ".join(p.read_text() for p in texts if p.is_file()).replace(",", "")
    return (
        re.search(rf"(?<![\d.]){re.escape(number.replace(',', ''))}(?!\d)", committed) is not None
    )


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
    spec = builtin_spec(saved["env"])
    config = StudyConfig.from_dict(saved, spec.task_cls)
    for phase in ("lss", "tlss", "sacpa"):
        assert config.phase(phase).validate() is not None
        # Every saved field is a field still, and reads back as saved.
        written = config.phase(phase).to_dict()
        assert set(saved[phase]) <= set(written)
        assert {k: written[k] for k in saved[phase]} == saved[phase]


def test_a_changed_benchmark_figure_is_caught():
    # performance.md's first table, one figure of its first row changed.
    doc, found, rows = next(
        c for c in CITED if c[:2] == ("performance.md", "docs/evidence/bench.txt")
    )
    assert all(in_committed_outputs(n, [found]) for n in table_numbers(rows))
    changed = [*rows[:2], rows[2].replace("2.771", "2.772"), *rows[3:]]
    assert rows != changed
    assert [n for n in table_numbers(changed) if not in_committed_outputs(n, [found])] == ["2.772"]


@pytest.mark.parametrize("path", sorted(EVIDENCE.iterdir()), ids=lambda p: p.name)
def test_a_committed_output_names_its_command_and_a_doc_cites_it(path):
    if path.suffix == ".json":
        assert path.with_suffix(".txt").is_file()
        return
    assert re.match(r"Output of `python -m experiments\.\w+", path.read_text())
    cited = " ".join(doc.read_text() for doc in (*DOCS, *CITING, *BENCHMARKS))
    assert f"`docs/evidence/{path.name}`" in cited
