"""What the byte codecs share besides rate control: external tool calls, a quiet OpenCV."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from collections.abc import Iterator


def run_tool(cmd: list[str], timeout_s: float) -> subprocess.CompletedProcess[bytes]:
    """Run an external codec binary: no shell, bounded time, output captured.

    The tool runs in its own session, so a timeout kills it with anything it spawned
    (a wrapper script's children would otherwise keep the pipes open).

    Raises
    ------
    RuntimeError
        One line naming the binary when it times out or cannot be started.
    """
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, start_new_session=True)
    except OSError as exc:
        raise RuntimeError(f"cannot run {cmd[0]}: {exc.strerror}") from None
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise RuntimeError(f"{cmd[0]} timed out after {timeout_s:g} s (codec.timeout_s)") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


@contextlib.contextmanager
def quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's own log while decoding: a damaged stream is expected here, and
    OpenJPEG would print two error lines per failed frame. (libjpeg's "Corrupt JPEG
    data" warnings bypass OpenCV's log: RateControlledCodec.decode takes them.)"""
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def stderr_tail(proc: subprocess.CompletedProcess[bytes]) -> str:
    """Last line of a tool's diagnostics, for a one-line error."""
    lines = (proc.stderr or proc.stdout or b"").decode(errors="replace").strip().splitlines()
    return lines[-1] if lines else f"exit status {proc.returncode}"
