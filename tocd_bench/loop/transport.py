"""One frame from the vehicle to the edge: codec -> digital link or channel -> decoder.

The closed loop (:mod:`tocd_bench.loop.closed_loop`) and the link-level mode
(:mod:`tocd_bench.jobs.linklevel`) both send frames through :class:`Transport`, so a
frame fares the same whether a car is driving or not. Byte payloads go through the
:class:`~tocd_bench.link.DigitalLink` (FEC, modulation, channel); symbol payloads
(analog JSCC) go to the channel directly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput, Codec, Decoded
from tocd_bench.link import DigitalLink

STAGES = ("encode", "link", "decode")


class PluginRuntimeError(RuntimeError):
    """A plugin raised or returned garbage during an episode."""


def plugin_error(names: dict[str, str], kind: str, exc: BaseException) -> PluginRuntimeError:
    """The one-line error for a plugin of ``kind`` that raised ``exc``."""
    return PluginRuntimeError(f"{kind} plugin {names[kind]!r} raised {type(exc).__name__}: {exc}")


@dataclass
class Transfer:
    """How one frame fared.

    Parameters
    ----------
    decoded : Decoded
        What the edge obtained (``ok=False``: the decoder gave up).
    csi : ChannelOutput | None
        The channel's output for the frame (``None`` over an error-free link).
    channel_uses : int
        Complex channel symbols spent on the frame (l_z).
    blocks : int
        Code blocks sent (0 for symbol payloads).
    block_errors : int
        Code blocks that failed their CRC at the receiver.
    meta : dict
        The codec's payload side information (``quality``, ``ratio`` ...).
    stage_s : dict[str, float]
        Wall time of each stage of :data:`STAGES` [s].
    """

    decoded: Decoded
    csi: ChannelOutput | None
    channel_uses: int
    blocks: int = 0
    block_errors: int = 0
    meta: dict[str, Any] = field(default_factory=dict)
    stage_s: dict[str, float] = field(default_factory=dict)


class Transport:
    """Sends frames of one (codec, channel, link) configuration.

    Parameters
    ----------
    codec, channel
        Built plugins.
    link : DigitalLink
        Carries byte payloads; byte codecs are told its symbol cost (rate control).
    names : dict[str, str]
        Plugin name per kind, for error messages.
    """

    def __init__(
        self, codec: Codec, channel: Channel, link: DigitalLink, names: dict[str, str]
    ) -> None:
        if codec.payload == "bytes":
            codec.bind_link(link.symbols_for)
        self.codec, self.channel, self.link, self.names = codec, channel, link, names

    def send(self, image: np.ndarray) -> Transfer:
        """Encode ``image`` (``[H, W, 3]`` uint8), transmit it and decode what arrives.

        Raises
        ------
        PluginRuntimeError
            One line naming the plugin that raised or returned NaN symbols.
        """
        clock = time.perf_counter
        t0 = clock()
        try:
            payload = self.codec.encode(image)
        except Exception as exc:
            raise plugin_error(self.names, "codec", exc) from exc
        t1 = clock()
        csi: ChannelOutput | None = None
        blocks = block_errors = 0
        try:
            if payload.symbols is not None:
                csi = self.channel.transmit(payload.symbols)
                if not (np.isfinite(csi.symbols).all() and np.isfinite(csi.noise_var).all()):
                    raise PluginRuntimeError(
                        f"channel plugin {self.names['channel']!r} returned NaN or Inf symbols; "
                        "check its config (e.g. snr_db)"
                    )
                payload.symbols = csi.symbols
                channel_uses = int(payload.symbols.shape[0])
            else:
                assert payload.data is not None, "a codec payload carries data or symbols"
                payload.data, report, csi = self.link.send(payload.data, self.channel)
                channel_uses, blocks = report.channel_uses, report.blocks
                block_errors = report.block_errors
        except PluginRuntimeError:
            raise
        except Exception as exc:
            raise plugin_error(self.names, "channel", exc) from exc
        t2 = clock()
        try:
            decoded = self.codec.decode(payload, csi)
        except Exception as exc:
            raise plugin_error(self.names, "codec", exc) from exc
        t3 = clock()
        return Transfer(
            decoded=decoded, csi=csi, channel_uses=channel_uses, blocks=blocks,
            block_errors=block_errors, meta=payload.meta,
            stage_s={"encode": t1 - t0, "link": t2 - t1, "decode": t3 - t2},
        )
