"""Every command answers a bad argument with its error alone: one line, exit status 2."""

import importlib

import pytest

COMMANDS = {
    "experiments.compare": ["--last", "0", "docs/runs/hopper-quick"],
    "experiments.bracket": ["--nope"],
    "experiments.bench": ["--nope"],
    "experiments.break_even": ["--nope"],
    "experiments.truth": ["cartpole", "--points", "2"],
    "experiments.search_miss": ["--nope"],
    "safevf_jax.study.plots": ["--nope"],
}


@pytest.mark.parametrize("module, argv", COMMANDS.items(), ids=list(COMMANDS))
def test_a_bad_argument_is_one_line_and_exit_2(module, argv, capsys):
    main = importlib.import_module(module).main
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert "usage:" not in err[0]
