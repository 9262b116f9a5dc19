"""Shared machinery of the image codecs: rate control to a bandwidth ratio, and tool calls.

Rate control follows the paper's bandwidth compression ratio l_z / l_x: l_z is the number
of complex channel symbols the link spends on the stream (after FEC and modulation, as
told by :meth:`Codec.bind_link`) and l_x = H * W * 3. A codec exposes one integer knob
``k`` in ``[k_min, k_max]`` whose stream grows with ``k`` (JPEG quality, OpenJPEG's
X1000 rate, 51 - QP); per frame the search returns the largest ``k`` whose stream fits.
"""

from __future__ import annotations

import abc
import contextlib
import math
import os
import signal
import subprocess
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np

from tocd_bench.contract import ChannelOutput, Codec, Decoded, Payload


def check_target_ratio(value: float | None) -> None:
    """One-line error for a ``codec.target_ratio`` that is not a finite number > 0 (an
    infinite one would search for the largest stream without end)."""
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise ValueError(f"codec.target_ratio must be a finite number > 0 (or null for a "
                         f"fixed quality), got {value}")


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
    data" warnings bypass OpenCV's log and still reach stderr.)"""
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


class RateControlledCodec(Codec):
    """A byte codec with a fixed quality or a per-frame fit to ``cfg.target_ratio``.

    Subclasses implement :meth:`_encode_k` and :meth:`_decode_bytes` and say how the
    integer knob maps to their config (:meth:`_fixed_k`, :meth:`_quality`).

    ``Payload.meta`` carries ``shape`` (signalled losslessly, as an image header would),
    ``quality`` (the knob in its config unit) and, once a link is bound, ``ratio``
    (achieved l_z / l_x).
    """

    payload = "bytes"
    delivers = "image"
    k_min: ClassVar[int]
    k_max: ClassVar[int]

    def __init__(self, cfg: Any) -> None:
        super().__init__(cfg)
        check_target_ratio(cfg.target_ratio)
        self._last_k: int | None = None
        self._byte_cap: dict[int, int] = {}

    def bind_link(self, symbols_for: Any) -> None:
        super().bind_link(symbols_for)
        self._byte_cap.clear()

    # -- hooks ---------------------------------------------------------------------------

    @abc.abstractmethod
    def _encode_k(self, image: np.ndarray, k: int) -> bytes:
        """Encode ``[H, W, 3]`` uint8 RGB at knob ``k``."""

    @abc.abstractmethod
    def _decode_bytes(self, data: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
        """Decoded ``[H, W, 3]`` uint8 RGB, or None when the decoder gives up."""

    @abc.abstractmethod
    def _fixed_k(self) -> int:
        """The knob of the configured fixed quality."""

    @abc.abstractmethod
    def _quality(self, k: int) -> float:
        """Knob ``k`` in the unit of the codec's quality key (reported in meta)."""

    def _describe(self, k: int) -> str:
        """``k`` as the config would say it, e.g. ``quality 1``."""
        return f"quality {self._quality(k):g}"

    def _start_k(self, image: np.ndarray, max_bytes: int) -> int:
        """First knob tried when no frame has been fitted yet."""
        return self._fixed_k()

    # -- codec ---------------------------------------------------------------------------

    def encode(self, image: np.ndarray) -> Payload:
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if self.cfg.target_ratio is None:
            k = self._fixed_k()
            data = self._encode_k(image, k)
        else:
            k, data = self._fit(image)
        meta: dict[str, Any] = {"shape": tuple(image.shape), "quality": self._quality(k)}
        if self.symbols_for is not None:
            meta["ratio"] = self.symbols_for(len(data)) / image.size
        return Payload(data=data, meta=meta)

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        shape = tuple(payload.meta.get("shape", ()))
        if payload.data is None or len(shape) != 3 or not payload.data:
            return Decoded(ok=False)
        try:
            image = self._decode_bytes(bytes(payload.data), shape)  # type: ignore[arg-type]
        except Exception:  # noqa: BLE001 - any decoder error on a damaged stream is a failure
            return Decoded(ok=False)
        if image is None or image.shape != shape:
            return Decoded(ok=False)
        return Decoded(image=np.ascontiguousarray(image, dtype=np.uint8))

    # -- rate control --------------------------------------------------------------------

    def _max_bytes(self, n_values: int) -> int:
        """Largest stream [bytes] whose channel symbols stay within target_ratio * l_x."""
        cap = self._byte_cap.get(n_values)
        if cap is None:
            if self.symbols_for is None:
                raise RuntimeError("codec.target_ratio needs the link: call bind_link() first")
            budget = self.cfg.target_ratio * n_values
            lo, hi = 0, 1
            while self.symbols_for(hi) <= budget:
                lo, hi = hi, 2 * hi
            while hi - lo > 1:  # symbols_for(lo) <= budget < symbols_for(hi)
                mid = (lo + hi) // 2
                lo, hi = (mid, hi) if self.symbols_for(mid) <= budget else (lo, mid)
            cap = self._byte_cap[n_values] = lo
        return cap

    def _fit(self, image: np.ndarray) -> tuple[int, bytes]:
        """Largest knob whose stream fits, searched from the last frame's choice.

        Consecutive frames are alike, so the previous knob usually fits and the next one
        up does not: two encodes. Otherwise gallop (steps 1, 2, 4, ...) to bracket the
        boundary, then bisect. Streams are assumed to grow with ``k``; where an encoder
        is not monotone the result still fits, it may just not be the very best.
        """
        max_bytes = self._max_bytes(image.size)
        streams: dict[int, bytes] = {}

        def fits(k: int) -> bool:
            if k not in streams:
                streams[k] = self._encode_k(image, k)
            return len(streams[k]) <= max_bytes

        k = self._last_k if self._last_k is not None else self._start_k(image, max_bytes)
        k = int(np.clip(k, self.k_min, self.k_max))
        step = 1
        if fits(k):
            good, bad = k, self.k_max + 1
            while good < self.k_max:
                cand = min(good + step, self.k_max)
                if not fits(cand):
                    bad = cand
                    break
                good, step = cand, 2 * step
        else:
            bad = k
            while True:
                if bad == self.k_min:
                    self._raise_unreachable(image)
                cand = max(bad - step, self.k_min)
                if fits(cand):
                    good = cand
                    break
                bad, step = cand, 2 * step
        while bad - good > 1:
            mid = (good + bad) // 2
            good, bad = (mid, bad) if fits(mid) else (good, mid)
        self._last_k = good
        return good, streams[good]

    def _raise_unreachable(self, image: np.ndarray) -> None:
        assert self.symbols_for is not None
        smallest = self._encode_k(image, self.k_min)
        floor = self.symbols_for(len(smallest)) / image.size
        raise ValueError(
            f"codec.target_ratio={self.cfg.target_ratio:g} is below what "
            f"{self.cfg.name or type(self).__name__} can reach for this image "
            f"(minimum ~{floor:.3f} at {self._describe(self.k_min)})"
        )
