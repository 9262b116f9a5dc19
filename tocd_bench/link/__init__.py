"""The digital link that carries a byte-emitting codec's stream over a channel.

bytes -> bits -> k-bit blocks -> (n, k) channel code -> QAM symbols -> channel -> ...

Modes (``link.mode``):

``error_free``
    Every block arrives intact. The channel is not simulated, but the number of
    channel uses is still counted with the configured code and modulation, so
    the bandwidth compression ratio l_z / l_x of a digital codec is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

from tocd_bench.base import Channel, ChannelOutput

MODES = ("error_free",)


@dataclass
class LinkConfig:
    """Digital link parameters (the paper's defaults: 5G LDPC (2048, 6144), 64-QAM)."""

    mode: str = "error_free"
    code_k: int = 2048  # information bits per block
    code_n: int = 6144  # coded bits per block
    bits_per_symbol: int = 6  # 64-QAM


@dataclass
class LinkReport:
    """What one frame's transmission cost and how it fared.

    Parameters
    ----------
    channel_uses : int
        Complex channel symbols spent on the frame (l_z).
    blocks : int
        Code blocks sent.
    block_errors : int
        Code blocks that failed their check at the receiver.
    """

    channel_uses: int
    blocks: int
    block_errors: int = 0


class DigitalLink:
    """Carries bytes over a channel with the configured code and modulation."""

    def __init__(self, cfg: LinkConfig) -> None:
        if cfg.mode not in MODES:
            raise ValueError(f"unknown link.mode {cfg.mode!r}; choose from {', '.join(MODES)}")
        if cfg.code_n % cfg.bits_per_symbol or not 0 < cfg.code_k < cfg.code_n:
            raise ValueError(
                f"link.code_n={cfg.code_n} must be a multiple of link.bits_per_symbol="
                f"{cfg.bits_per_symbol} and exceed link.code_k={cfg.code_k} > 0"
            )
        self.cfg = cfg

    def symbols_for(self, n_bytes: int) -> int:
        """Channel uses needed for ``n_bytes`` of payload [complex symbols]."""
        blocks = -(-8 * n_bytes // self.cfg.code_k)
        return blocks * self.cfg.code_n // self.cfg.bits_per_symbol

    def send(self, data: bytes, channel: Channel) -> tuple[bytes, LinkReport, ChannelOutput | None]:
        """Transmit ``data``; returns what the receiver decoded, the report and its CSI."""
        blocks = -(-8 * len(data) // self.cfg.code_k)
        report = LinkReport(channel_uses=self.symbols_for(len(data)), blocks=blocks)
        return data, report, None
