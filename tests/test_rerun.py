"""A rerun beside its committed run (``experiments.compare --rerun``)."""

import json
import shutil
from pathlib import Path

from experiments import compare as compare_cli

RUN = Path(__file__).resolve().parents[1] / "docs" / "runs" / "pendulum-heldout-nofilter"


def copy(tmp_path, name: str, change=None) -> Path:
    path = tmp_path / name
    shutil.copytree(RUN, path)
    if change is not None:
        results = json.loads((path / "results.json").read_text())
        change(results)
        (path / "results.json").write_text(json.dumps(results))
    return path


def test_a_rerun_equal_to_the_bit_says_so(tmp_path, capsys):
    assert compare_cli.main(["--rerun", str(RUN), str(copy(tmp_path, "same"))]) == 0
    out = capsys.readouterr().out
    assert "Every shared per-seed entry is equal to the bit." in out
    assert "| tlss | 27 | 27 | 0 (0 overlap) |" in out


def test_a_rerun_within_the_intervals_agrees_and_one_beyond_them_exits_1(tmp_path, capsys):
    def nudge(results):
        results["tlss"]["final_return"][0] += 1e-3

    def move(results):
        results["tlss"]["final_return"] = [v + 1e4 for v in results["tlss"]["final_return"]]

    assert compare_cli.main(["--rerun", str(RUN), str(copy(tmp_path, "nudged", nudge))]) == 0
    out = capsys.readouterr().out
    assert "| tlss | 27 | 26 | 1 (1 overlap) |" in out
    assert "| tlss | final_return |" in out and out.rstrip().endswith("| yes |")
    assert compare_cli.main(["--rerun", str(RUN), str(copy(tmp_path, "moved", move))]) == 1
    assert capsys.readouterr().out.rstrip().endswith("| **no** |")


def test_a_rerun_of_other_seeds_is_one_line_exit_2(tmp_path, capsys):
    def other_seeds(results):
        results["config"]["run"]["base_seed"] = 3

    assert compare_cli.main(["--rerun", str(RUN), str(copy(tmp_path, "o", other_seeds))]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must use the same seeds" in err[0]
