"""JPEG through OpenCV (libjpeg-turbo), fixed quality or fitted to a bandwidth ratio."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tocd_bench.contract import PluginConfig, RateControlledCodec, register_codec

from ._tools import quiet_opencv


@dataclass
class JpegConfig(PluginConfig):
    quality: int = 75  # libjpeg quality, 1 (smallest) .. 100 (best)
    target_ratio: float | None = None  # l_z / l_x per frame; null: use `quality`


@register_codec("jpeg", config=JpegConfig)
class JpegCodec(RateControlledCodec):
    """JPEG (OpenCV, 4:2:0, baseline Huffman); `target_ratio` fits the quality per frame.

    Input
    -----
    image : [H, W, 3] uint8 RGB.

    Output
    ------
    Payload.data is the complete JFIF stream (headers included); ``meta["quality"]`` is
    the quality used and ``meta["ratio"]`` the achieved l_z / l_x. A damaged stream
    decodes to whatever libjpeg makes of it (a damaged image), or fails (``ok=False``)
    when libjpeg rejects it or it yields another shape.
    """

    k_min, k_max = 1, 100

    def __init__(self, cfg: JpegConfig) -> None:
        if not 1 <= cfg.quality <= 100:
            raise ValueError(f"codec.quality must be in 1..100, got {cfg.quality}")
        super().__init__(cfg)

    def encode_at(self, image: np.ndarray, k: int) -> bytes:
        ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, k])
        if not ok:
            raise RuntimeError(f"OpenCV failed to JPEG-encode a {image.shape} frame")
        return buf.tobytes()

    def decode_bytes(self, data: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
        with quiet_opencv():
            bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return None if bgr is None else bgr[..., ::-1]
