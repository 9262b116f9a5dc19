"""Complex additive white Gaussian noise channel (h = 1)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput, PluginConfig, register_channel

from ._noise import as_symbols, check_snr_db, complex_noise


@dataclass
class AwgnConfig(PluginConfig):
    snr_db: float = 10.0  # [dB] Es/N0 relative to the average symbol power P = 1


@register_channel("awgn", config=AwgnConfig)
class AwgnChannel(Channel):
    r"""Complex AWGN, h = 1: y = z + n with n ~ CN(0, N0).

    :math:`N_0 = 10^{-\mathrm{snr\_db}/10}`: ``snr_db`` is Es/N0 for input symbols of
    unit average power. The channel is flat, so there is nothing to equalise.

    Parameters
    ----------
    cfg : AwgnConfig
        ``snr_db`` [dB].

    Input
    -----
    symbols : [n], complex64
        Channel symbols of unit average power.

    Output
    ------
    : ChannelOutput
        ``symbols`` [n] complex64 received symbols, ``csi`` [n] complex64 all ones,
        ``noise_var`` [n] float32 all :math:`N_0`.
    """

    def __init__(self, cfg: AwgnConfig) -> None:
        super().__init__(cfg)
        self.no = 10.0 ** (-check_snr_db(cfg.snr_db) / 10.0)

    def at_snr(self, snr_db: float) -> AwgnChannel:
        return AwgnChannel(replace(self.cfg, snr_db=snr_db))

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        z = as_symbols(symbols)
        n = z.shape[0]
        return ChannelOutput(
            symbols=z + complex_noise(self.rng, (n,), self.no),
            csi=np.ones(n, dtype=np.complex64),
            noise_var=np.full(n, self.no, dtype=np.float32),
        )
