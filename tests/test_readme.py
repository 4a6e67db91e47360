"""The README's first example runs and prints what the README says it prints."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_usage_example_runs_and_prints_its_numbers() -> None:
    text = README.read_text()
    usage = text[text.index("## Usage"):]
    block = re.search(r"```python\n(.*?)```", usage, re.S)
    assert block is not None
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block.group(1), "README.md", "exec"), {})  # noqa: S102
    lines = out.getvalue().splitlines()
    got = [float(re.search(r"J = ([0-9.]+)", ln).group(1)) for ln in lines]  # type: ignore[union-attr]
    gaps = [float(re.search(r"min gap = ([-0-9.]+)", ln).group(1)) for ln in lines]  # type: ignore[union-attr]
    claimed = re.search(r"prints `J` = ([0-9., ]+) with every gap at least ([0-9.]+) m", text)
    assert claimed is not None
    assert got == [float(v) for v in claimed.group(1).split(",")]
    assert min(gaps) == float(claimed.group(2))


def test_every_readme_python_block_runs() -> None:
    """Every ``python`` block of the README runs as printed (the ones that import the SB3
    side need the ``rl`` extra, as the README says)."""
    import pytest

    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        if "stable_baselines3" in code or "platoon_env.rl" in code:
            pytest.importorskip("stable_baselines3")
        with contextlib.redirect_stdout(io.StringIO()):
            exec(compile(code, f"README.md python block {i + 1}", "exec"), {})  # noqa: S102
