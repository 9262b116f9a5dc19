"""The paper's multipath OFDM channel (Appendix A), perfect CSI and zero-forcing."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput, PluginConfig, register_channel

from ._noise import as_symbols, check_snr_db, complex_noise

MODELS = ("frequency", "time")
# ZF divides by |H|^2; a floor keeps a (probability ~1e-20) spectral null finite.
H2_FLOOR = 1e-20


@dataclass
class OfdmConfig(PluginConfig):
    snr_db: float = 20.0  # [dB] Es/N0 per subcarrier, unit average symbol power
    n_sub: int = 12  # subcarriers per OFDM symbol
    n_path: int = 8  # channel taps [samples]
    gamma: float = 4.0  # delay-spread constant of the power profile [samples]
    cp: int = 3  # cyclic prefix [samples]
    model: str = "frequency"  # "frequency" (paper's equation) or "time" (IDFT, CP, convolution)


def check_ofdm_config(cfg: OfdmConfig) -> None:
    """Raise a one-line ``ValueError`` naming the first bad key of ``cfg``."""
    check_snr_db(cfg.snr_db)
    for key, low in (("n_sub", 1), ("n_path", 1), ("cp", 0)):
        value = getattr(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"channel.{key} must be an integer >= {low}, got {value!r}")
    g = cfg.gamma
    if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g) or g <= 0:
        raise ValueError(f"channel.gamma must be a finite number > 0, got {g!r}")
    if cfg.model not in MODELS:
        raise ValueError(f"channel.model must be one of {list(MODELS)}, got {cfg.model!r}")


@register_channel("ofdm", config=OfdmConfig)
class OfdmChannel(Channel):
    r"""Multipath OFDM with perfect CSI and zero-forcing equalisation (paper, Appendix A).

    Every call is one transmitted frame and draws a new channel: ``n_path`` taps
    :math:`h_i \sim \mathcal{CN}(0, \sigma_i^2)`, :math:`\sigma_i^2 \propto e^{-i/\gamma}`
    with :math:`\sum_i \sigma_i^2 = 1`, so each subcarrier's gain
    :math:`H[k] = \sum_i h_i e^{-2\pi j ik/N_\mathrm{sub}}` is Rayleigh with
    :math:`E|H[k]|^2 = 1`.

    Grid (symbol-major, Appendix A): the ``n`` symbols are zero-padded to
    :math:`N_\mathrm{sym} = \lceil n / N_\mathrm{sub} \rceil` OFDM symbols and reshaped
    row-major to ``[N_sym, N_sub]``: input symbol ``j * n_sub + k`` rides subcarrier ``k``
    of OFDM symbol ``j``. Outputs are flattened the same way and trimmed back to ``n``.

    SNR: ``snr_db`` is Es/N0 per subcarrier in the frequency domain,
    :math:`N_0 = 10^{-\mathrm{snr\_db}/10}`. Both models use unitary DFTs, so white
    time-domain noise of variance :math:`N_0` per sample is :math:`\mathcal{CN}(0, N_0)`
    per subcarrier after the receiver's DFT; both draw that noise in the frequency
    domain, consuming ``self.rng`` identically (taps, then noise), so with
    ``cp >= n_path - 1`` they agree sample for sample.

    Models (``model``):

    - ``"frequency"`` (default, the paper's equation):
      :math:`\check z_r[j,k] = H[k] z_r[j,k] + n_r[j,k]`.
    - ``"time"``: IDFT per OFDM symbol, cyclic prefix of ``cp`` samples, linear
      convolution of the whole stream with the taps, CP removal, DFT. With
      ``cp < n_path - 1`` (the paper's 3 < 7) the previous OFDM symbol leaks in
      (inter-symbol interference, a warning at construction). The receiver knows
      the taps (perfect CSI), so it counts the interference in ``noise_var``:
      sample m of a symbol misses the taps i > cp + m of its own cyclic extension and
      receives the previous symbol's instead, an error of :math:`2|h_i|^2` each;
      averaged over the symbol (Parseval: over subcarriers too) that is
      :math:`P_I = \frac{2}{N_{sub}} \sum_m \sum_{i > cp + m} |h_i|^2`, and
      ``noise_var`` is :math:`(N_0 + P_I) / |H[k]|^2` (an SINR, spread evenly over the
      subcarriers). The PHY abstraction and the demapper then see the error floor.

    Parameters
    ----------
    cfg : OfdmConfig
        ``snr_db`` [dB], ``n_sub``, ``n_path`` [samples], ``gamma`` [samples],
        ``cp`` [samples], ``model``.

    Input
    -----
    symbols : [n], complex64
        Channel symbols of unit average power.

    Output
    ------
    : ChannelOutput
        ``symbols`` [n] complex64 ZF-equalised symbols :math:`\check z / H`; ``csi`` [n]
        complex64 the :math:`H[k]` of each symbol's subcarrier; ``noise_var`` [n] float32
        :math:`N_0 / |H[k]|^2` (plus the interference of the time model, see above).
    """

    def __init__(self, cfg: OfdmConfig) -> None:
        super().__init__(cfg)
        check_ofdm_config(cfg)
        self.no = 10.0 ** (-cfg.snr_db / 10.0)
        profile = np.exp(-np.arange(cfg.n_path) / cfg.gamma)
        self.tap_power = profile / profile.sum()  # [n_path] sigma_i^2
        # [n_sub, n_path]; taps longer than a symbol alias onto it, as the DFT does.
        ki = np.outer(np.arange(cfg.n_sub), np.arange(cfg.n_path))
        self._dft = np.exp(-2j * np.pi * ki / cfg.n_sub)
        # [n_path] weight of |h_i|^2 in the ISI power: 2/n_sub per sample m with i > cp + m
        i, m = np.arange(cfg.n_path)[:, None], np.arange(cfg.n_sub)[None, :]
        self._isi_weights = 2.0 * (i > cfg.cp + m).sum(axis=1) / cfg.n_sub
        if cfg.model == "time" and cfg.cp < cfg.n_path - 1:
            warnings.warn(
                f"ofdm time model: cp={cfg.cp} < n_path-1={cfg.n_path - 1}, so OFDM symbols "
                "interfere (ISI); noise_var counts it, so expect an error floor",
                RuntimeWarning,
                stacklevel=2,
            )

    def at_snr(self, snr_db: float) -> OfdmChannel:
        return OfdmChannel(replace(self.cfg, snr_db=snr_db))

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        z = as_symbols(symbols)
        n, n_sub = z.shape[0], self.cfg.n_sub
        n_sym = -(-n // n_sub)
        grid = np.zeros(n_sym * n_sub, dtype=np.complex64)
        grid[:n] = z
        grid = grid.reshape(n_sym, n_sub)

        w = self.rng.standard_normal((2, self.cfg.n_path))
        taps = np.sqrt(self.tap_power / 2.0) * (w[0] + 1j * w[1])
        h = (self._dft @ taps).astype(np.complex64)  # [n_sub]
        noise = complex_noise(self.rng, (n_sym, n_sub), self.no)

        interference = 0.0
        if self.cfg.model == "time":
            rx = self._through_time_domain(grid, taps)
            interference = float(self._isi_weights @ np.abs(taps) ** 2)
        else:
            rx = h * grid
        rx += noise
        h2 = np.maximum(np.abs(h) ** 2, H2_FLOOR)
        rx *= np.conj(h) / h2
        return ChannelOutput(
            symbols=rx.reshape(-1)[:n],
            csi=np.tile(h, n_sym)[:n],
            noise_var=np.tile(((self.no + interference) / h2).astype(np.float32), n_sym)[:n],
        )

    def _through_time_domain(self, grid: np.ndarray, taps: np.ndarray) -> np.ndarray:
        """Noiseless received grid of the time-domain chain.

        Input
        -----
        grid : [N_sym, N_sub], complex64
            Frequency-domain symbols.
        taps : [n_path], complex128
            Channel impulse response.

        Output
        ------
        : [N_sym, N_sub], complex64
            Post-DFT samples before noise.
        """
        n_sym, n_sub = grid.shape
        if n_sym == 0:
            return grid.copy()
        cp = self.cfg.cp
        x = np.fft.ifft(grid, axis=1, norm="ortho")
        # Index modulo n_sub so that a prefix longer than the symbol still repeats it.
        x = x[:, np.arange(-cp, n_sub) % n_sub]
        stream = x.reshape(-1)
        # The tail past the last sample belongs to whatever is sent next.
        rx = np.convolve(stream, taps.astype(stream.dtype))[: stream.shape[0]]
        rx = rx.reshape(n_sym, n_sub + cp)[:, cp:]
        return np.fft.fft(rx, axis=1, norm="ortho").astype(np.complex64)
