"""JPEG 2000 through OpenCV's OpenJPEG encoder, fixed rate or fitted to a bandwidth ratio."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tocd_bench.contract import PluginConfig, RateControlledCodec, register_codec

from ._tools import quiet_opencv


@dataclass
class Jpeg2000Config(PluginConfig):
    # OpenJPEG's rate: raw bytes (H*W*3) / stream bytes, 1 .. 1000; sent to OpenCV as
    # IMWRITE_JPEG2000_COMPRESSION_X1000 = round(1000 / compression_ratio)
    compression_ratio: float = 20.0
    target_ratio: float | None = None  # l_z / l_x per frame; null: use `compression_ratio`


@register_codec("jpeg2000", config=Jpeg2000Config)
class Jpeg2000Codec(RateControlledCodec):
    """JPEG 2000 (OpenCV / OpenJPEG, 9/7 wavelet, one quality layer, JP2 file).

    The knob is OpenCV's integer ``IMWRITE_JPEG2000_COMPRESSION_X1000`` = X in 1..1000,
    which OpenCV turns into OpenJPEG's ``tcp_rates[0] = 1000 / X``: the stream targets
    about H*W*3 * X / 1000 bytes. ``compression_ratio`` r maps to X = round(1000 / r), so
    the ratios actually reachable are 1000 / X; ``meta["quality"]`` reports that
    effective ratio (1000 / X). With ``target_ratio`` the search runs over X.

    Input
    -----
    image : [H, W, 3] uint8 RGB.

    Output
    ------
    Payload.data is the whole JP2 file (boxes and codestream headers included).
    """

    k_min, k_max = 1, 1000

    def __init__(self, cfg: Jpeg2000Config) -> None:
        if not 1.0 <= cfg.compression_ratio <= 1000.0:
            raise ValueError(
                f"codec.compression_ratio must be in 1..1000, got {cfg.compression_ratio}"
            )
        super().__init__(cfg)

    def fixed_k(self) -> int:
        return int(np.clip(round(1000.0 / self.cfg.compression_ratio), 1, 1000))

    def quality_of(self, k: int) -> float:
        return 1000.0 / k

    def describe(self, k: int) -> str:
        return f"compression_ratio {self.quality_of(k):g}"

    def start_k(self, image: np.ndarray, max_bytes: int) -> int:
        # OpenJPEG aims at the requested size, so the byte budget predicts X directly
        return int(1000 * max_bytes // image.size)

    def encode_at(self, image: np.ndarray, k: int) -> bytes:
        ok, buf = cv2.imencode(".jp2", image[..., ::-1],
                               [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000, k])
        if not ok:
            raise RuntimeError(f"OpenCV failed to JPEG2000-encode a {image.shape} frame")
        return buf.tobytes()

    def decode_bytes(self, data: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
        with quiet_opencv():
            bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return None if bgr is None else bgr[..., ::-1]
