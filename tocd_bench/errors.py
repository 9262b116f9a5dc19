"""Turning exceptions into the one-line messages users see."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class Interrupted(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C is, so that a job stopped either way records itself as
    interrupted and keeps what it finished."""

    def __init__(self, how: str = "Ctrl-C") -> None:
        super().__init__(how)
        self.how = how


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Within: SIGTERM raises :class:`Interrupted` (in the main thread; elsewhere no
    handler can be set, and nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise Interrupted("SIGTERM")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _own_line(exc: BaseException) -> str:
    msg = getattr(exc, "msg", None)  # OmegaConf errors keep the bare message here
    text = str(msg if isinstance(msg, str) and msg else exc).strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    key = getattr(exc, "full_key", None)
    if key and str(key) not in first:
        first = f"{first} (key {key})"
    return first


def one_line(exc: BaseException) -> str:
    """One line naming what went wrong: the message and the causes that add to it.

    Hydra wraps the real problem (a type error on one key, a missing option) in a
    composition error; both lines matter ("Error merging override x=abc" says
    which override, the cause says why), so the chain is joined with ": ".
    """
    parts: list[str] = []
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        line = _own_line(current)
        if line and not any(line in p for p in parts):
            parts.append(line)
        current = current.__cause__ or (
            None if current.__suppress_context__ else current.__context__)
    return ": ".join(parts)


def did_you_mean(name: str, choices: list[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(name, choices, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
