"""Pass-through codec: the frame travels as its raw pixel bytes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocd_bench.contract import ChannelOutput, Codec, Decoded, Payload, PluginConfig, register_codec


@dataclass
class RawConfig(PluginConfig):
    pass


@register_codec("raw", config=RawConfig)
class RawCodec(Codec):
    """Uncompressed RGB: l_x bytes per frame, decoded losslessly when the bytes survive."""

    payload = "bytes"
    delivers = "image"

    def encode(self, image: np.ndarray) -> Payload:
        return Payload(data=np.ascontiguousarray(image, dtype=np.uint8).tobytes(),
                       meta={"shape": image.shape})

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        shape = payload.meta["shape"]
        if payload.data is None or len(payload.data) != int(np.prod(shape)):
            return Decoded(ok=False)
        return Decoded(image=np.frombuffer(payload.data, dtype=np.uint8).reshape(shape))
