"""Square QAM in NumPy for the PHY abstraction: points, hard decisions, BICM capacity.

The bit-true chain maps and demaps with Sionna; this module only serves the
abstraction, which must not pay Sionna's import (~4.5 s). The constellation is the
one of 3GPP TS 38.211 Sec. 5.1 that ``sionna.phy.mapping.qam`` builds (point ``i``
carries the bits of ``i``, MSB first; even bits set the in-phase Gray-PAM, odd bits
the quadrature one), and a test checks the two agree point for point.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def pam_levels(bits_per_dim: int) -> np.ndarray:
    """Gray-labelled PAM amplitudes of 38.211, unnormalised.

    Output
    ------
    levels : numpy.ndarray
        ``[2**bits_per_dim]`` float64, ``levels[j]`` is the amplitude labelled by the
        binary digits of ``j`` (MSB first), in {+-1, +-3, ...}.
    """
    # 38.211: a(b0 b1 ...) = (1 - 2 b0) (2^(L-1) - a(b1 ...)), a(b) = 1 - 2 b for L = 1
    levels = np.array([1.0, -1.0])
    for depth in range(2, bits_per_dim + 1):
        inner = 2 ** (depth - 1) - levels
        levels = np.concatenate([inner, -inner])
    return levels


def qam_points(bits_per_symbol: int) -> np.ndarray:
    """The unit-power 38.211 QAM constellation.

    Output
    ------
    points : numpy.ndarray
        ``[2**bits_per_symbol]`` complex128, point ``i`` labelled by the bits of ``i``.
    """
    half = bits_per_symbol // 2
    pam = pam_levels(half).astype(np.float64)
    labels = np.arange(2**bits_per_symbol)
    bits = (labels[:, None] >> np.arange(bits_per_symbol - 1, -1, -1)) & 1
    weights = 1 << np.arange(half - 1, -1, -1)
    i_idx = bits[:, 0::2] @ weights
    q_idx = bits[:, 1::2] @ weights
    points = pam[i_idx] + 1j * pam[q_idx]
    return points / np.sqrt(np.mean(np.abs(points) ** 2))


def map_bits(bits: np.ndarray, bits_per_symbol: int) -> np.ndarray:
    """Map ``[..., n * m]`` {0, 1} bits onto ``[..., n]`` complex64 QAM symbols."""
    groups = bits.reshape(*bits.shape[:-1], -1, bits_per_symbol).astype(np.int64)
    labels = groups @ (1 << np.arange(bits_per_symbol - 1, -1, -1))
    return qam_points(bits_per_symbol)[labels].astype(np.complex64)


def hard_bits(symbols: np.ndarray, bits_per_symbol: int) -> np.ndarray:
    """Nearest-point decisions: ``[..., n]`` complex symbols -> ``[..., n * m]`` uint8 bits."""
    half = bits_per_symbol // 2
    levels = pam_levels(half)
    levels = levels / np.sqrt(2 * np.mean(levels**2))  # the unit-power QAM's amplitudes
    order = np.argsort(levels)
    edges = (levels[order][1:] + levels[order][:-1]) / 2
    symbols = np.asarray(symbols)
    bits = np.empty((*symbols.shape, bits_per_symbol), dtype=np.uint8)
    shifts = np.arange(half - 1, -1, -1)
    # Square QAM: the nearest point is the nearest amplitude in each dimension
    for offset, part in ((0, symbols.real), (1, symbols.imag)):
        label = order[np.searchsorted(edges, part)]
        bits[..., offset::2] = (label[..., None] >> shifts) & 1
    return bits.reshape(*symbols.shape[:-1], -1)


@lru_cache(maxsize=8)
def bicm_curve(bits_per_symbol: int) -> tuple[np.ndarray, np.ndarray]:
    """BICM capacity of the Gray QAM over AWGN, normalised to [0, 1] per coded bit.

    Square Gray QAM is two independent PAMs, so the capacity is that of one PAM
    with per-dimension SNR equal to Es/N0, integrated exactly with Gauss-Hermite
    quadrature.

    Output
    ------
    snr_db : numpy.ndarray
        ``[s]`` float64 grid of Es/N0 [dB], -20 to 40 in 0.1 dB steps.
    mi : numpy.ndarray
        ``[s]`` float64 mutual information per coded bit, increasing in ``snr_db``.
    """
    half = bits_per_symbol // 2
    pam = pam_levels(half).astype(np.float64)
    pam /= np.sqrt(np.mean(pam**2))  # unit power per dimension
    labels = (np.arange(pam.size)[:, None] >> np.arange(half - 1, -1, -1)) & 1  # [p, half]
    nodes, weights = np.polynomial.hermite.hermgauss(80)
    weights = weights / np.sqrt(np.pi)
    snr_db = np.arange(-20.0, 40.0 + 1e-9, 0.1)
    mi = np.empty_like(snr_db)
    for s, es_n0 in enumerate(10 ** (snr_db / 10)):
        sigma = np.sqrt(1 / es_n0)  # signal and noise both halve per dimension
        y = pam[:, None] + np.sqrt(2) * sigma * nodes[None, :]  # [p, g]
        # log p(y | x') up to a constant, [p, g, p']
        logp = -((y[:, :, None] - pam[None, None, :]) ** 2) / (2 * sigma**2)
        log_all = np.logaddexp.reduce(logp, axis=-1)  # [p, g]
        loss = 0.0
        for j in range(half):
            same = labels[:, j][:, None] == labels[:, j][None, :]  # [p, p']
            log_same = np.logaddexp.reduce(np.where(same[:, None, :], logp, -np.inf), axis=-1)
            loss += np.mean((log_all - log_same) @ weights) / np.log(2)
        mi[s] = 1 - loss / half
    return snr_db, np.maximum.accumulate(np.clip(mi, 0.0, 1.0))
