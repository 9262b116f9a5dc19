"""The one progress-bar layout of every long command (rich, on stderr)."""

from __future__ import annotations

from typing import Any


def progress_bar(show: bool, fields: str) -> Any:
    """A rich ``Progress``: description, bar, ``done/total``, then ``fields`` (a format
    string over ``task.fields``, e.g. ``"episodes · DS {task.fields[ds]}"``), elapsed time.
    Disabled (draws nothing) unless ``show``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn(fields), TimeElapsedColumn())
    return Progress(*columns, console=Console(stderr=True), disable=not show, transient=False)
