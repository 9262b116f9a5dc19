"""PHY abstraction: effective SNR of a code block (MIESM) and its BLER table.

MIESM (mutual-information effective SNR mapping): each symbol's post-equalisation
SNR gamma_i = 1 / noise_var_i is mapped to the BICM capacity per coded bit I(gamma_i) of
the QAM in use (:func:`tocd_bench.link.qam.bicm_curve`); the block's effective SNR is
the AWGN SNR of the same mean capacity, gamma_eff = I^-1(mean_i I(gamma_i)). No
calibration factor (beta = 1): BICM capacity already tracks how an LDPC code sees a
mix of reliable and unreliable bits, and ``bench/bench_link.py`` checks the result
against the bit-true chain over the OFDM channel. The block error probability is the
AWGN BLER at gamma_eff, interpolated linearly in dB from a table that the bit-true
chain calibrated for exactly this code, modulation and decoder
(``tocd-bench calibrate-link``); below the table it is 1, above it the last entry.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tocd_bench.link.qam import bicm_curve

TABLE_DIR = Path(__file__).parent


def table_name(code_k: int, code_n: int, bits_per_symbol: int) -> str:
    """File name of the shipped table for a code and modulation."""
    return f"bler_ldpc5g_{code_k}_{code_n}_qam{2**bits_per_symbol}.json"


@dataclass
class BlerTable:
    """Block error rate of the bit-true chain over AWGN.

    Parameters
    ----------
    snr_db : list[float]
        ``[s]`` Es/N0 grid [dB], increasing.
    bler : list[float]
        ``[s]`` measured block error rate (CRC failures / blocks).
    blocks : list[int]
        ``[s]`` blocks simulated per point.
    code_k, code_n, bits_per_symbol, num_iter, crc : int, int, int, int, str
        What the table is valid for.
    recipe : dict
        How it was made: command, seed, versions, date, run time.
    """

    snr_db: list[float]
    bler: list[float]
    blocks: list[int]
    code_k: int
    code_n: int
    bits_per_symbol: int
    num_iter: int
    crc: str
    recipe: dict = field(default_factory=dict)

    def lookup(self, snr_db: np.ndarray) -> np.ndarray:
        """Block error probability at ``[b]`` effective SNRs [dB] -> ``[b]`` float64."""
        grid = np.asarray(self.snr_db, dtype=np.float64)
        # The BLER of a fixed code cannot rise with SNR: flatten Monte-Carlo wiggles
        bler = np.minimum.accumulate(np.asarray(self.bler, dtype=np.float64))
        return np.interp(snr_db, grid, bler, left=1.0, right=bler[-1])

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=1) + "\n")

    @classmethod
    def load(cls, path: Path) -> BlerTable:
        return cls(**json.loads(Path(path).read_text()))


def effective_snr_db(noise_var: np.ndarray, bits_per_symbol: int) -> np.ndarray:
    """MIESM effective SNR of each block.

    Input
    -----
    noise_var : numpy.ndarray
        ``[b, s]`` post-equalisation noise variance of each block's symbols
        (unit-power symbols, so gamma_i = 1 / noise_var_i).

    Output
    ------
    snr_eff_db : numpy.ndarray
        ``[b]`` float64 effective Es/N0 [dB].
    """
    grid_db, mi = bicm_curve(bits_per_symbol)
    # Noise-free symbols sit at the top of the grid, where the capacity is 1
    snr_db = -10 * np.log10(np.maximum(noise_var.astype(np.float64), 1e-30))
    mean_mi = np.interp(snr_db, grid_db, mi).mean(axis=-1)
    # Invert on the strictly increasing part of the curve
    top = int(np.argmax(mi >= mi[-1]))
    return np.interp(mean_mi, mi[: top + 1], grid_db[: top + 1])
