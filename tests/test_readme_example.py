"""The README's library example runs as written, so it cannot rot."""

import contextlib
import io
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def library_example() -> str:
    section = README.read_text().split("## Use it as a library", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_library_example_runs_and_shields(tmp_path, monkeypatch):
    code = library_example()
    assert len(code.strip().splitlines()) <= 30
    monkeypatch.chdir(tmp_path)
    namespace = {}
    with contextlib.redirect_stdout(io.StringIO()) as out:
        exec(compile(code, str(README), "exec"), namespace)
    assert out.getvalue()
    assert (tmp_path / "runs" / "demo" / "lss" / "config.json").is_file()
    supervisor, heights = namespace["supervisor"], namespace["heights"]
    shielded, proposed = namespace["shielded"], namespace["proposed"]
    has_safe = np.asarray(shielded.has_safe)
    # Where a safe action exists, the shield's is one; a safe proposal is kept as it is.
    safe = np.asarray(supervisor.safe_mask(heights, shielded.action))
    assert safe[has_safe].all()
    proposal_safe = np.asarray(supervisor.safe_mask(heights, proposed))
    np.testing.assert_array_equal(
        np.asarray(shielded.action)[proposal_safe], np.asarray(proposed)[proposal_safe]
    )
    # Four seeds of 2,000 steps learn that the lowest heights are doomed and the highest are not.
    viable = np.asarray(supervisor.viable(heights))
    assert not viable[:, 0].any() and viable[:, -1].all()
    assert has_safe.shape == (4, heights.shape[0]) and jnp.ndim(proposed) == 3
