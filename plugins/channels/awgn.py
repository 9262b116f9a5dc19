"""Complex additive white Gaussian noise channel (h = 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tocd_bench.base import Channel, ChannelOutput, PluginConfig
from tocd_bench.registry import register_channel

# Below -100 dB the noise power (1e10) stops meaning anything, and far below it
# overflows float32; above 200 dB it underflows. Neither is a channel anyone sweeps.
SNR_DB_RANGE = (-100.0, 200.0)


def check_snr_db(snr_db: float) -> float:
    """``snr_db`` as a float, or ``ValueError`` naming the key."""
    lo, hi = SNR_DB_RANGE
    if isinstance(snr_db, bool) or not isinstance(snr_db, (int, float)) or not math.isfinite(
        snr_db
    ):
        raise ValueError(f"channel.snr_db must be a finite number [dB], got {snr_db!r}")
    if not lo <= snr_db <= hi:
        raise ValueError(f"channel.snr_db must be in [{lo:g}, {hi:g}] dB, got {snr_db!r}")
    return float(snr_db)


def complex_noise(rng: np.random.Generator, shape: tuple[int, ...], var: float) -> np.ndarray:
    """Circularly-symmetric complex Gaussian noise CN(0, ``var``).

    Output
    ------
    : ``shape``, complex64
    """
    out = np.empty(shape, dtype=np.complex64)
    parts = out.view(np.float32)  # interleaved real, imaginary
    rng.standard_normal(out=parts, dtype=np.float32)
    parts *= np.float32(math.sqrt(var / 2.0))
    return out


def as_symbols(symbols: np.ndarray) -> np.ndarray:
    """The ``[n]`` complex64 view of a channel input, or ``ValueError``."""
    z = np.asarray(symbols)
    if z.ndim != 1:
        raise ValueError(f"a channel transmits a 1-D [n] symbol vector, got shape {z.shape}")
    return z.astype(np.complex64, copy=False)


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

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        z = as_symbols(symbols)
        n = z.shape[0]
        return ChannelOutput(
            symbols=z + complex_noise(self.rng, (n,), self.no),
            csi=np.ones(n, dtype=np.complex64),
            noise_var=np.full(n, self.no, dtype=np.float32),
        )
