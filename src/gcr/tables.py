"""Terminal tables that never cut a name.

rich fits a table to the terminal (80 columns when piped) and, when it runs out of room, cuts
cells with "…" — including task and file names, the one thing a user copies out of a table. gcr's
tables mark such columns as *names*: they are never wrapped or shortened; every other column folds
to make room, and when even that is not enough the table is printed wider than the terminal (the
terminal wraps the long lines, the names stay whole and copyable).
"""

from __future__ import annotations

from collections.abc import Iterable

#: A folding column keeps at least this many characters (or its widest cell, when narrower).
_MIN_FOLD = 8


def new_table(columns: Iterable[str], names: Iterable[str] = (), **table_options):
    """A rich ``Table`` with ``columns``; those in ``names`` are printed whole, the others fold.

    ``table_options`` go to ``rich.table.Table`` (title, show_header, box, ...).
    """
    from rich.table import Table

    names = set(names)
    table = Table(**table_options)
    for col in columns:
        if col in names:
            table.add_column(col, no_wrap=True)
        else:
            table.add_column(col, overflow="fold")
    unknown = names - {c.header for c in table.columns}
    if unknown:
        raise ValueError(f"name columns {sorted(unknown)} are not columns of the table")
    return table


def needed_width(table, console) -> int:
    """Columns the table needs for its name (``no_wrap``) columns and cells whole, with the rest folded narrow.

    A cell can be a name in a folding column: ``rich.text.Text(path, no_wrap=True)``.
    """
    from rich.measure import Measurement
    from rich.text import Text

    left, right = table.padding[3], table.padding[1]
    n = len(table.columns)
    width = (2 if table.box and table.show_edge else 0) + (n - 1 if table.box else 0)
    options = console.options.update_width(10_000)
    for i, col in enumerate(table.columns):
        cells = ([col.header] if table.show_header else []) + list(col.cells)
        widths = [Measurement.get(console, options, c).maximum for c in cells] or [1]
        whole = [w for w, c in zip(widths, cells) if col.no_wrap or (isinstance(c, Text) and c.no_wrap)]
        pad = (left if i or table.pad_edge else 0) + (right if i < n - 1 or table.pad_edge else 0)
        width += pad + max(whole + [min(max(widths), _MIN_FOLD)])
    return width


def print_table(table, console=None) -> None:
    """Print ``table`` on ``console`` (default: stdout), widened past the terminal when the names need it."""
    from rich.console import Console

    console = console or Console()
    need = needed_width(table, console)
    if need > console.width:
        console = Console(
            file=console.file, width=need, color_system=console.color_system, force_terminal=console.is_terminal
        )
    console.print(table)
