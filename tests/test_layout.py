"""The code's layout rules that a reader relies on."""

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safevf_jax", "safevf_jax/study", "envs", "experiments")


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
