"""What the noisy channels share: the SNR check, complex Gaussian noise, the input check."""

from __future__ import annotations

import math

import numpy as np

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
