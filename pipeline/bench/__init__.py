"""Benchmarks (`fleetpipe bench ...`); each module measures, this one prints."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def print_table(title: str, columns: Sequence[str], rows: Iterable[Sequence[str]],
                notes: Sequence[str] = (), caption: str | None = None,
                min_width: int | None = None) -> None:
    """A rich table (first column left-aligned, the others right) and note lines below it."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, caption=caption)
    for i, name in enumerate(columns):
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    console = Console()
    if min_width is not None:
        console = Console(width=max(min_width, console.width))
    console.print(table)
    for line in notes:
        console.print(line)
