"""Rate control of a byte codec: a fixed quality, or each frame fitted to a bandwidth ratio.

The bandwidth compression ratio is the paper's l_z / l_x: l_z is the number of complex
channel symbols the link spends on the stream (after FEC and modulation, as told by
:meth:`Codec.bind_link`) and l_x = H * W * 3. A codec exposes one integer knob ``k`` in
``[k_min, k_max]`` whose stream grows with ``k`` (JPEG quality, OpenJPEG's X1000 rate,
51 - QP); per frame the search returns the largest ``k`` whose stream fits. Comparing
codecs at one bandwidth is then ``codec=a,b codec.target_ratio=0.05``.

A new byte codec subclasses :class:`RateControlledCodec`, gives its config a
``target_ratio: float | None = None`` field, and writes two methods::

    @register_codec("webp", config=WebpConfig)
    class WebpCodec(RateControlledCodec):
        k_min, k_max = 1, 100  # cfg.quality is the knob

        def encode_at(self, image, k): ...  # bytes of [H, W, 3] RGB at knob k
        def decode_bytes(self, data, shape): ...  # [H, W, 3] RGB, or None
"""

from __future__ import annotations

import abc
import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from typing import IO, Any, ClassVar

import numpy as np

from tocd_bench.contract.base import ChannelOutput, Codec, Decoded, Payload


def check_target_ratio(value: float | None) -> None:
    """One-line error for a ``codec.target_ratio`` that is not a finite number > 0 (an
    infinite one would search for the largest stream without end)."""
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise ValueError(f"codec.target_ratio must be a finite number > 0 (or null for a "
                         f"fixed quality), got {value}")


class RateControlledCodec(Codec):
    """A byte codec with a fixed quality or a per-frame fit to ``cfg.target_ratio``.

    Subclasses set ``k_min``, ``k_max`` and implement :meth:`encode_at` and
    :meth:`decode_bytes`; a knob other than ``cfg.quality`` maps through :meth:`fixed_k`
    and :meth:`quality_of`. The config needs a ``target_ratio`` field (null: fixed quality).

    ``Payload.meta`` carries ``shape`` (signalled losslessly, as an image header would),
    ``quality`` (the knob in its config unit) and, once a link is bound, ``ratio``
    (achieved l_z / l_x). What the decoder library prints while decoding (libjpeg's
    "Corrupt JPEG data: premature end of data segment") is kept off the terminal; a frame
    decoded with such warnings is ``Decoded.damaged``, which the loop counts.
    """

    payload = "bytes"
    delivers = "image"
    k_min: ClassVar[int]
    k_max: ClassVar[int]

    def __init__(self, cfg: Any) -> None:
        super().__init__(cfg)
        if not hasattr(cfg, "target_ratio"):
            raise TypeError(f"{type(cfg).__name__} needs a field `target_ratio: float | None "
                            "= None` to be rate controlled")
        check_target_ratio(cfg.target_ratio)
        self._last_k: int | None = None
        self._byte_cap: dict[int, int] = {}
        self._warnings: IO[bytes] | None = None

    def bind_link(self, symbols_for: Any) -> None:
        super().bind_link(symbols_for)
        self._byte_cap.clear()

    # -- hooks ---------------------------------------------------------------------------

    @abc.abstractmethod
    def encode_at(self, image: np.ndarray, k: int) -> bytes:
        """The stream of ``[H, W, 3]`` uint8 RGB at knob ``k`` (it grows with ``k``)."""

    @abc.abstractmethod
    def decode_bytes(self, data: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
        """Decoded ``[H, W, 3]`` uint8 RGB, or None when the decoder gives up; it may
        raise on a damaged stream (a failed frame)."""

    def fixed_k(self) -> int:
        """The knob of the configured fixed quality (default: ``cfg.quality``)."""
        return int(self.cfg.quality)

    def quality_of(self, k: int) -> float:
        """Knob ``k`` in the unit of the codec's quality key (reported in meta)."""
        return k

    def describe(self, k: int) -> str:
        """``k`` as the config would say it, e.g. ``quality 1``."""
        return f"quality {self.quality_of(k):g}"

    def start_k(self, image: np.ndarray, max_bytes: int) -> int:
        """First knob tried when no frame has been fitted yet."""
        return self.fixed_k()

    # -- codec ---------------------------------------------------------------------------

    def encode(self, image: np.ndarray) -> Payload:
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if self.cfg.target_ratio is None:
            k = self.fixed_k()
            data = self.encode_at(image, k)
        else:
            k, data = self._fit(image)
        meta: dict[str, Any] = {"shape": tuple(image.shape), "quality": self.quality_of(k)}
        if self.symbols_for is not None:
            meta["ratio"] = self.symbols_for(len(data)) / image.size
        return Payload(data=data, meta=meta)

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        shape = tuple(payload.meta.get("shape", ()))
        if payload.data is None or len(shape) != 3 or not payload.data:
            return Decoded(ok=False)
        try:
            with self._decoder_warnings() as warned:
                image = self.decode_bytes(bytes(payload.data), shape)  # type: ignore[arg-type]
        except Exception:  # noqa: BLE001 - any decoder error on a damaged stream is a failure
            return Decoded(ok=False)
        if image is None or image.shape != shape:
            return Decoded(ok=False)
        return Decoded(image=np.ascontiguousarray(image, dtype=np.uint8), damaged=warned[0])

    @contextlib.contextmanager
    def _decoder_warnings(self) -> Iterator[list[bool]]:
        """Within: file descriptor 2 goes to a scratch file (C libraries write there, not to
        ``sys.stderr``); yields ``[whether anything was written]``, set on exit."""
        warned = [False]
        try:
            saved = os.dup(2)
        except OSError:  # no stderr to take over
            yield warned
            return
        if self._warnings is None:
            self._warnings = tempfile.TemporaryFile()  # noqa: SIM115 - kept for every decode
        scratch = self._warnings
        scratch.seek(0)
        scratch.truncate()
        sys.stderr.flush()
        os.dup2(scratch.fileno(), 2)
        try:
            yield warned
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            warned[0] = os.fstat(scratch.fileno()).st_size > 0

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
                streams[k] = self.encode_at(image, k)
            return len(streams[k]) <= max_bytes

        k = self._last_k if self._last_k is not None else self.start_k(image, max_bytes)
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
        smallest = self.encode_at(image, self.k_min)
        floor = self.symbols_for(len(smallest)) / image.size
        raise ValueError(
            f"codec.target_ratio={self.cfg.target_ratio:g} is below what "
            f"{self.cfg.name or type(self).__name__} can reach for this image "
            f"(minimum ~{floor:.3f} at {self.describe(self.k_min)})"
        )
