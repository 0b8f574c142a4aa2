"""The tree passes ruff's lint and format check ([tool.ruff] in pyproject.toml): CI runs the lint through the suite."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("args", [["check"], ["format", "--check"]], ids=["lint", "format"])
def test_ruff(args):
    out = subprocess.run(
        [sys.executable, "-m", "ruff", *args, "src", "tests", "benchmarks"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, (
        f"ruff {' '.join(args)} failed; fix with `ruff check --fix` / `ruff format`:\n{out.stdout}"
    )
