"""The digital link that carries a byte-emitting codec's stream over a channel.

bytes -> bits -> blocks of k - 24 payload bits + CRC24B -> 5G NR LDPC (k, n) with
rate matching -> 2^m-QAM -> channel (equalised symbols, post-ZF noise variance per
symbol) -> APP demapper -> BP decoder -> CRC check -> bits -> bytes.

Errors are detected as a real receiver does: every block carries the 24-bit CRC of
38.212 Sec. 5.1 (``CRC24B``, the code-block CRC) inside its k information bits, so a
block holds k - 24 payload bits (2024 = 253 bytes for the paper's k = 2048) and
:meth:`DigitalLink.symbols_for` charges for the CRC. The last block is zero-padded.
A block whose CRC fails is counted and still delivered, wrong bits included: the
image decoder gets the stream a receiver without retransmissions would get.

Modes (``link.mode``):

``error_free``
    Every block arrives intact. The channel is not simulated, but the channel uses
    are counted with the configured code and modulation, so the bandwidth
    compression ratio l_z / l_x of a digital codec is exact.
``bit_true``
    Every block is encoded, mapped, sent, demapped and decoded with Sionna
    (:mod:`tocd_bench.link.sionna_chain`; ~25-40 ms per block on one core). Sionna is
    imported on the first frame (~4.5 s).
``abstraction``
    PHY abstraction (:mod:`tocd_bench.link.abstraction`): the frame's symbols go
    through the channel, each block's effective SNR (MIESM) gives its error
    probability from a BLER table calibrated with the bit-true chain over AWGN, and
    the outcome is drawn from the link's RNG. A failed block delivers the hard
    decisions of its systematic bits: the payload bits are laid on the block's
    symbols as 38.212's output interleaver lays the first coded bits (bit i of the
    rate-matched sequence on bit position i // (n/m) of symbol i % (n/m)), the rest of
    each block is random parity, and the receiver slices the actual received symbols.
    This ignores that 5G punctures the first 2Z systematic bits and that BP corrects
    some errors even when the block fails; the decoder sees a stream corrupted at the
    raw bit error rate of its own channel realisation.

Parameters are checked against what the 5G NR LDPC code (38.212 Sec. 5.3.2, 5.4.2)
supports before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput

if TYPE_CHECKING:
    from tocd_bench.link.abstraction import BlerTable
    from tocd_bench.link.sionna_chain import SionnaChain

MODES = ("error_free", "bit_true", "abstraction")
CRC_BITS = {"CRC24A": 24, "CRC24B": 24, "CRC24C": 24, "CRC16": 16, "CRC11": 11, "CRC6": 6}
MAX_N = 316 * 384  # 38.212: largest lifted mother code of BG1 (N = 66 Z, Z <= 384)


@dataclass
class LinkConfig:
    """Digital link parameters (the paper's defaults: 5G LDPC (2048, 6144), 64-QAM)."""

    mode: str = "abstraction"  # error_free | bit_true | abstraction
    code_k: int = 2048  # information bits per block, CRC included
    code_n: int = 6144  # coded bits per block after rate matching
    bits_per_symbol: int = 6  # QAM order m (64-QAM)
    num_iter: int = 20  # BP decoder iterations
    crc: str = "CRC24B"  # per-block CRC polynomial (38.212 Sec. 5.1)
    table: str = ""  # abstraction BLER table [path]; "" = the shipped one for this code
    threads: int = 1  # torch threads while coding; 1 is fastest on a shared 2-core CPU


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


def check_code(cfg: LinkConfig) -> None:
    """Raise a one-line ``ValueError`` if the 5G NR LDPC code cannot be built from ``cfg``."""
    k, n, m = cfg.code_k, cfg.code_n, cfg.bits_per_symbol
    keys = f"link.code_k={k}, link.code_n={n}"
    if cfg.crc not in CRC_BITS:
        raise ValueError(f"unknown link.crc {cfg.crc!r}; choose from {', '.join(CRC_BITS)}")
    if not isinstance(m, int) or m < 2 or m > 12 or m % 2:
        raise ValueError(f"link.bits_per_symbol={m} must be an even QAM order in 2..12")
    if not isinstance(k, int) or not isinstance(n, int) or not CRC_BITS[cfg.crc] < k <= 8448:
        raise ValueError(
            f"{keys}: the 5G NR LDPC code needs {CRC_BITS[cfg.crc] + 1} <= code_k <= 8448 "
            f"(the {cfg.crc} takes {CRC_BITS[cfg.crc]} bits)"
        )
    if not 0 < n <= MAX_N or n % m:
        raise ValueError(f"{keys}: code_n must be in 1..{MAX_N} and a multiple of m={m}")
    rate = k / n
    if not 1 / 5 <= rate <= 0.95:
        raise ValueError(f"{keys}: code rate k/n = {rate:.3f} is outside the 5G range [1/5, 0.95]")
    # Base-graph choice of 38.212 Sec. 6.2.2 (as Sionna's LDPC5GEncoder makes it)
    bg2 = k <= 292 or (k <= 3824 and rate <= 0.67) or rate <= 0.25
    if bg2 and k > 3840:
        raise ValueError(f"{keys}: base graph 2 (rate <= 0.25) supports code_k <= 3840")
    if not bg2 and rate < 1 / 3:
        raise ValueError(f"{keys}: base graph 1 (code_k > 3824) needs rate k/n >= 1/3")


@lru_cache(maxsize=4)
def _chain(k: int, n: int, m: int, num_iter: int, crc: str, threads: int) -> SionnaChain:
    from tocd_bench.link.sionna_chain import SionnaChain

    return SionnaChain(k, n, m, num_iter, crc, threads)


def load_table(cfg: LinkConfig) -> BlerTable:
    """The abstraction's BLER table for ``cfg``; one-line error when there is none."""
    from tocd_bench.link.abstraction import TABLE_DIR, BlerTable, table_name

    path = (
        Path(cfg.table)
        if cfg.table
        else TABLE_DIR / table_name(cfg.code_k, cfg.code_n, cfg.bits_per_symbol)
    )
    if not path.is_file():
        raise ValueError(
            f"no PHY-abstraction table for link.code_k={cfg.code_k}, link.code_n={cfg.code_n}, "
            f"link.bits_per_symbol={cfg.bits_per_symbol} ({path} not found): make one with "
            f"`tocd-bench calibrate-link --k {cfg.code_k} --n {cfg.code_n} "
            f"--m {cfg.bits_per_symbol} --out FILE` and set link.table=FILE, "
            "or use link.mode=bit_true"
        )
    table = BlerTable.load(path)
    want = (cfg.code_k, cfg.code_n, cfg.bits_per_symbol, cfg.num_iter, cfg.crc)
    have = (table.code_k, table.code_n, table.bits_per_symbol, table.num_iter, table.crc)
    if want != have:
        raise ValueError(
            f"link.table {path} was calibrated for (k, n, m, num_iter, crc) = {have}, not {want}"
        )
    return table


class DigitalLink:
    """Carries bytes over a channel with the configured code and modulation.

    Parameters
    ----------
    cfg : LinkConfig
        Mode, code, modulation and decoder.
    """

    def __init__(self, cfg: LinkConfig) -> None:
        if cfg.mode not in MODES:
            raise ValueError(f"unknown link.mode {cfg.mode!r}; choose from {', '.join(MODES)}")
        check_code(cfg)
        if cfg.num_iter < 1:
            raise ValueError(f"link.num_iter={cfg.num_iter} must be >= 1")
        self.cfg = cfg
        self.payload_bits = cfg.code_k - CRC_BITS[cfg.crc]
        self.block_symbols = cfg.code_n // cfg.bits_per_symbol
        self.table = load_table(cfg) if cfg.mode == "abstraction" else None
        self.rng = np.random.default_rng(0)

    def seed(self, rng: np.random.Generator) -> None:
        """Re-seed the abstraction's draws (block outcomes, parity filler); once per episode."""
        self.rng = rng

    def blocks_for(self, n_bytes: int) -> int:
        """Code blocks needed for ``n_bytes`` of payload."""
        return -(-8 * n_bytes // self.payload_bits)

    def symbols_for(self, n_bytes: int) -> int:
        """Channel uses needed for ``n_bytes`` of payload [complex symbols]."""
        return self.blocks_for(n_bytes) * self.block_symbols

    def send(self, data: bytes, channel: Channel) -> tuple[bytes, LinkReport, ChannelOutput | None]:
        """Transmit ``data``.

        Output
        ------
        received : bytes
            What the receiver decoded, ``len(data)`` bytes (wrong where blocks failed).
        report : LinkReport
            Channel uses, blocks and failed blocks.
        csi : ChannelOutput | None
            The channel's output for the frame's ``[blocks * n / m]`` symbols
            (``None`` in ``error_free`` mode, over a noiseless channel or for an
            empty frame).
        """
        blocks = self.blocks_for(len(data))
        report = LinkReport(channel_uses=blocks * self.block_symbols, blocks=blocks)
        if self.cfg.mode == "error_free" or blocks == 0 or channel.noiseless:
            return data, report, None
        bits = np.zeros(blocks * self.payload_bits, dtype=np.uint8)
        bits[: 8 * len(data)] = np.unpackbits(np.frombuffer(data, dtype=np.uint8))
        payload = bits.reshape(blocks, self.payload_bits)
        if self.cfg.mode == "bit_true":
            received, failed, out = self._bit_true(payload, channel)
        else:
            received, failed, out = self._abstraction(payload, channel)
        report.block_errors = int(failed.sum())
        return np.packbits(received.reshape(-1))[: len(data)].tobytes(), report, out

    def _transmit(self, symbols: np.ndarray, channel: Channel) -> ChannelOutput:
        out = channel.transmit(symbols.reshape(-1))
        if not (np.isfinite(out.symbols).all() and np.isfinite(out.noise_var).all()):
            raise ValueError("returned NaN or Inf symbols; check its config (e.g. snr_db)")
        if out.symbols.shape != (symbols.size,) or out.noise_var.shape != (symbols.size,):
            raise ValueError(
                f"channel returned {out.symbols.shape} symbols and {out.noise_var.shape} noise "
                f"variances for {symbols.size} sent"
            )
        return out

    def _bit_true(
        self, payload: np.ndarray, channel: Channel
    ) -> tuple[np.ndarray, np.ndarray, ChannelOutput]:
        c = self.cfg
        chain = _chain(c.code_k, c.code_n, c.bits_per_symbol, c.num_iter, c.crc, c.threads)
        out = self._transmit(chain.encode(payload), channel)
        shape = (payload.shape[0], self.block_symbols)
        received, ok = chain.decode(out.symbols.reshape(shape), out.noise_var.reshape(shape))
        return received, ~ok, out

    def _abstraction(
        self, payload: np.ndarray, channel: Channel
    ) -> tuple[np.ndarray, np.ndarray, ChannelOutput]:
        from tocd_bench.link.abstraction import effective_snr_db
        from tocd_bench.link.qam import hard_bits, map_bits

        assert self.table is not None
        m, s, blocks = self.cfg.bits_per_symbol, self.block_symbols, payload.shape[0]
        coded = self.rng.integers(0, 2, (blocks, self.cfg.code_n), dtype=np.uint8)
        coded[:, : self.payload_bits] = payload
        # 38.212 output interleaver: coded bit i goes to bit i // s of symbol i % s
        symbols = map_bits(coded.reshape(blocks, m, s).transpose(0, 2, 1).reshape(blocks, -1), m)
        out = self._transmit(symbols, channel)
        snr = effective_snr_db(out.noise_var.reshape(blocks, s), m)
        failed = self.rng.random(blocks) < self.table.lookup(snr)
        received = payload.copy()
        if failed.any():
            sliced = hard_bits(out.symbols.reshape(blocks, s)[failed], m)
            sliced = sliced.reshape(-1, s, m).transpose(0, 2, 1).reshape(-1, self.cfg.code_n)
            received[failed] = sliced[:, : self.payload_bits]
        return received, failed, out
