"""Every gcr table prints the names a user copies whole, at any terminal width and when piped."""

from __future__ import annotations

import io

import pytest
from rich.console import Console
from rich.text import Text

from gcr.cli import main
from gcr.envs import TASKS
from gcr.tables import needed_width, new_table, print_table


@pytest.mark.parametrize("columns", ["60", "80", "200"])
def test_gcr_tasks_prints_every_name_whole(columns, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", columns)
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert "…" not in out
    words = out.split()
    for spec in TASKS.values():
        assert spec.name in words and spec.simulator in "".join(words)
        for arm in spec.embodiments:  # --embodiment values: whole words, though the column wraps
            assert arm in words or f"{arm}," in words


def test_only_as_wide_as_needed():
    """Folding columns give way first; the table is widened past the terminal only for the names."""
    table = new_table(("name", "description"), names=("name",))
    table.add_row("x" * 30, "word " * 40)
    # 30 + the name's padding 2 + 8 folded + 2 padding + 3 borders
    assert needed_width(table, Console(width=20)) == 45
    for width, printed in ((20, 45), (100, 100)):
        out = io.StringIO()
        print_table(table, Console(width=width, file=out))
        lines = out.getvalue().splitlines()
        assert max(len(line) for line in lines) == printed
        assert "x" * 30 in out.getvalue() and "…" not in out.getvalue()


def test_a_name_cell_in_a_folding_column_counts_whole():
    table = new_table(("key", "value"), names=("key",), show_header=False)
    table.add_row("File", Text("/some/where/" + "y" * 50, no_wrap=True))
    table.add_row("Kinds", "expert (5), near_miss (3), random (1), video (2)")
    assert needed_width(table, Console(width=40)) == 5 + 2 + 62 + 2 + 3  # "Kinds", the path, paddings, borders
    with pytest.raises(ValueError, match="not columns"):
        new_table(("a",), names=("b",))
