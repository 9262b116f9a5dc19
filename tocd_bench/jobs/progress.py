"""The one progress-bar layout of every long command (rich, on stderr)."""

from __future__ import annotations

import time
from typing import Any

HEARTBEAT_S = 60.0  # [s] between the lines printed where stderr is not a terminal


def progress_bar(show: bool, fields: str) -> Any:
    """A rich ``Progress``: description, bar, ``done/total``, then ``fields`` (a format
    string over ``task.fields``, e.g. ``"episodes · DS {task.fields[ds]}"``), elapsed time.
    Disabled (draws nothing) unless ``show``. Where stderr is not a terminal (a job's log
    file), rich would draw the bar once, at the end; this one also prints it every
    ``HEARTBEAT_S``, so a log shows how far a long job has come."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    class LoggedProgress(Progress):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._last_line = time.monotonic()

        def update(self, task_id: Any, **kwargs: Any) -> None:
            super().update(task_id, **kwargs)
            self._heartbeat()

        def advance(self, task_id: Any, advance: float = 1) -> None:
            super().advance(task_id, advance)
            self._heartbeat()

        def _heartbeat(self) -> None:
            now = time.monotonic()
            if self.disable or self.console.is_terminal or now - self._last_line < HEARTBEAT_S:
                return
            self._last_line = now
            self.console.print(self.make_tasks_table(self.tasks))

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn(fields), TimeElapsedColumn())
    return LoggedProgress(*columns, console=Console(stderr=True), disable=not show,
                          transient=False)
