"""Analog channel symbols as the JSCC codecs carry them: reals <-> complex, LMMSE shrinkage."""

from __future__ import annotations

import numpy as np


def to_complex(x: np.ndarray) -> np.ndarray:
    """``[..., 2 l_z]`` reals -> ``[..., l_z]`` complex64 symbols."""
    pairs = np.ascontiguousarray(x, dtype=np.float32)
    return pairs.view(np.complex64)


def to_real(z: np.ndarray) -> np.ndarray:
    """``[..., l_z]`` complex symbols -> ``[..., 2 l_z]`` float32 reals."""
    return np.ascontiguousarray(z, dtype=np.complex64).view(np.float32)


def lmmse_gain(noise_var: np.ndarray) -> np.ndarray:
    r"""Per-real gain :math:`1 / (1 + \sigma^2_i)` that turns ZF-equalised symbols into the
    linear MMSE estimate of a unit-power symbol: a deeply faded subcarrier, whose ZF output
    is mostly amplified noise, then reaches the decoder near zero instead of huge.

    Input
    -----
    noise_var : [..., l_z], float32
        Effective noise variance of each symbol after equalisation.

    Output
    ------
    : [..., 2 l_z], float32, to multiply :func:`to_real` of the received symbols by
    """
    gain = (1.0 / (1.0 + np.asarray(noise_var, np.float32))).astype(np.float32)
    return np.repeat(gain, 2, axis=-1)
