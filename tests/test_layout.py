"""The code's layout rules that a reader relies on."""

import ast
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest

from safevf_jax import run_study

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "safevf_jax",
    "safevf_jax/study",
    "safevf_jax/studies",
    "safevf_jax/truth",
    "envs",
    "experiments",
)


def imported_names(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                yield node.module, alias.name
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            yield node.value.id, node.attr


def test_no_module_uses_another_modules_private_names():
    local = {p.stem for pkg in PACKAGES for p in (ROOT / pkg).glob("*.py")}
    local |= {pkg.rsplit("/", 1)[-1] for pkg in PACKAGES}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).glob("*.py"):
            for module, name in imported_names(path):
                owner = module.rsplit(".", 1)[-1]
                if owner in local and owner != path.stem and name.startswith("_"):
                    if not name.startswith("__"):
                        raise AssertionError(f"{path.relative_to(ROOT)} uses {module}.{name}")


def test_a_start_prints_nothing_but_its_output():
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.hovership", "--preset", "smoke", "--print-config"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert json.loads(proc.stdout)["preset"] == "smoke"
    # mujoco's import notices about its optional Warp backend are dropped.
    assert "Failed to import" not in proc.stdout + proc.stderr


def module_imports() -> dict[str, set[str]]:
    """Each project module and the project modules it imports, by dotted name
    (``from pkg import sub`` is an import of the submodule, not of ``pkg``)."""
    files = [p for pkg in ("safevf_jax", "envs", "experiments") for p in (ROOT / pkg).rglob("*.py")]

    def name(path: Path) -> str:
        dotted = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        return dotted.removesuffix(".__init__")

    known = {name(p) for p in files}
    graph = {}
    for path in files:
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in known and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & known
                deps |= subs if len(subs) == len(node.names) else {node.module, *subs}
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names} & known
        graph[name(path)] = deps
    return graph


STUDY_LAYER = ("safevf_jax.study.", "safevf_jax.study", "safevf_jax.studies")


def test_imports_are_acyclic_and_the_library_never_imports_the_studies():
    graph = module_imports()
    # No module reaches itself through its imports.
    for start in graph:
        seen, frontier = set(), set(graph[start])
        while frontier:
            module = frontier.pop()
            assert module != start, f"{start} imports itself back through {sorted(seen)}"
            if module not in seen:
                seen.add(module)
                frontier |= graph[module]
    for module, deps in graph.items():
        # The study layer (safevf_jax.study, and the built-in studies on it) sits on the library.
        if module.startswith("safevf_jax") and not module.startswith(STUDY_LAYER):
            assert not {d for d in deps if d.startswith((*STUDY_LAYER, "experiments"))}, module
        if module.startswith(("safevf_jax", "envs")):
            assert not {d for d in deps if d.startswith("experiments")}, module
        # An env is physics: it needs nothing of the library that learns on it.
        if module.startswith("envs"):
            assert not {d for d in deps if d.startswith("safevf_jax")}, module


def test_no_module_is_over_400_lines():
    for pkg in ("safevf_jax", "envs", "experiments"):
        for path in (ROOT / pkg).rglob("*.py"):
            assert len(path.read_text().splitlines()) <= 400, path.relative_to(ROOT)


# A function a reader takes in at once: its body on a screen, its call
# readable without counting arguments.
MAX_FUNCTION_LINES = 80
MAX_POSITIONAL = 5


def functions():
    for pkg in PACKAGES:
        for path in (ROOT / pkg).glob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    yield f"{path.relative_to(ROOT)}:{node.lineno} {node.name}", node


def positional(node) -> int:
    names = [a.arg for a in (*node.args.posonlyargs, *node.args.args)]
    return len(names) - (names[:1] in (["self"], ["cls"]))


def test_no_function_is_over_80_lines_or_takes_over_5_positional_arguments():
    long = [name for name, f in functions() if f.end_lineno - f.lineno + 1 > MAX_FUNCTION_LINES]
    wide = [name for name, f in functions() if positional(f) > MAX_POSITIONAL]
    assert long == [] and wide == []


class _Reached(Exception):
    """Raised where a study first asks for its training program."""


@pytest.mark.parametrize("phase", ["lss", "sacpa"])
def test_a_study_reaches_make_train_within_four_calls_of_run_study(phase, tmp_path, monkeypatch):
    from safevf_jax.studies import hovership
    from safevf_jax.study import phases

    calls = []

    def reached(*args, **kwargs):
        # stack()[0] is this function, which stands where make_train would.
        calls.append([frame.function for frame in inspect.stack()].index("run_study"))
        raise _Reached

    monkeypatch.setattr(phases, "make_train", reached)
    argv = ["--preset", "smoke", "--phase", phase, "--out", str(tmp_path), "--no-progress"]
    with pytest.raises(_Reached):
        run_study(hovership.SPEC, argv)
    assert calls and calls[0] <= 4


def test_a_test_imports_an_experiments_module_only_to_run_its_command_line():
    for path in sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "experiments":
                for alias in node.names:
                    name = alias.asname or alias.name
                    assert f"{name}.main" in path.read_text(), f"{path.name} imports {alias.name}"
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "experiments."
            ):
                assert [a.name for a in node.names] == ["main"], f"{path.name}: {node.module}"
