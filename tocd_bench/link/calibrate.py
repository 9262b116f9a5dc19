"""Calibrate the PHY-abstraction table: BLER of the bit-true chain over AWGN."""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from importlib import metadata

import numpy as np

from tocd_bench.link import CRC_BITS, LinkConfig, _chain, check_code
from tocd_bench.link.abstraction import BlerTable


def calibrate(
    cfg: LinkConfig,
    snr_db: list[float],
    max_blocks: int = 1000,
    min_errors: int = 100,
    batch: int = 8,
    seed: int = 0,
    command: str = "",
    progress: Callable[[float, int, int], None] | None = None,
) -> BlerTable:
    """Measure the block error rate of ``cfg``'s bit-true chain over AWGN.

    Each SNR point runs batches of ``batch`` blocks until ``min_errors`` CRC failures
    or ``max_blocks`` blocks; the sweep stops after the first point without errors
    (the table then reads 0 above it).

    Parameters
    ----------
    cfg : LinkConfig
        Code, modulation, decoder (``mode`` is ignored).
    snr_db : list[float]
        Es/N0 grid [dB], increasing.
    progress : callable, optional
        Called as ``progress(snr_db, blocks_done, block_errors)`` after each batch.

    Output
    ------
    table : BlerTable
        The measured points and the recipe that made them.
    """
    check_code(cfg)
    if list(snr_db) != sorted(snr_db) or not snr_db:
        raise ValueError("the calibration SNR grid must be non-empty and increasing")
    chain = _chain(cfg.code_k, cfg.code_n, cfg.bits_per_symbol, cfg.num_iter, cfg.crc, cfg.threads)
    rng = np.random.default_rng(seed)
    payload_bits = cfg.code_k - CRC_BITS[cfg.crc]
    started = time.perf_counter()
    grid: list[float] = []
    bler: list[float] = []
    counts: list[int] = []
    for snr in snr_db:
        no = 10 ** (-snr / 10)
        done = errors = 0
        while done < max_blocks and errors < min_errors:
            size = min(batch, max_blocks - done)
            payload = rng.integers(0, 2, (size, payload_bits), dtype=np.uint8)
            x = chain.encode(payload)
            noise = rng.standard_normal((*x.shape, 2)) @ np.array([1, 1j]) * np.sqrt(no / 2)
            y = (x + noise).astype(np.complex64)
            decoded, ok = chain.decode(y, np.full(x.shape, no, dtype=np.float32))
            # A CRC miss (prob. ~2^-24) would count as a success here, as at a receiver
            errors += int((~ok).sum())
            done += size
            if progress is not None:
                progress(snr, done, errors)
        grid.append(float(snr))
        bler.append(errors / done)
        counts.append(done)
        if errors == 0:
            break
    recipe = {
        "command": command,
        "seed": seed,
        "max_blocks": max_blocks,
        "min_errors": min_errors,
        "channel": "AWGN, Es/N0 with unit-power symbols",
        "sionna": metadata.version("sionna-no-rt"),
        "torch": metadata.version("torch"),
        "python": platform.python_version(),
        "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "seconds": round(time.perf_counter() - started, 1),
    }
    return BlerTable(
        snr_db=grid,
        bler=bler,
        blocks=counts,
        code_k=cfg.code_k,
        code_n=cfg.code_n,
        bits_per_symbol=cfg.bits_per_symbol,
        num_iter=cfg.num_iter,
        crc=cfg.crc,
        recipe=recipe,
    )
