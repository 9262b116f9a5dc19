"""Noiseless channel: h = 1, no noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput, PluginConfig, register_channel


@dataclass
class IdealConfig(PluginConfig):
    pass


@register_channel("ideal", config=IdealConfig)
class IdealChannel(Channel):
    """Every symbol arrives as sent (h = 1, noise variance 0)."""

    noiseless = True

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        n = symbols.shape[0]
        return ChannelOutput(
            symbols=symbols.astype(np.complex64, copy=False),
            csi=np.ones(n, dtype=np.complex64),
            noise_var=np.zeros(n, dtype=np.float32),
        )
