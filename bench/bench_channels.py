"""Benchmark: cost of one ``transmit`` (one frame) of the channel plugins, and the ISI floor.

Prints, per plugin and frame size, the median thread-CPU time of one call (other processes
on a shared machine do not count), then uncoded 64-QAM SER over OFDM for both models at the
paper's cp = 3 and at cp = n_path - 1, showing the error floor the time-domain model's
inter-symbol interference leaves.

    .venv/bin/python bench/bench_channels.py [--sizes 1024 12288 100000] [--repeat 50]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from tocd_bench_plugins.channels.awgn import AwgnChannel, AwgnConfig
from tocd_bench_plugins.channels.ofdm import OfdmChannel, OfdmConfig

from tocd_bench.contract import Channel

QAM_SCALE = np.sqrt(42.0)  # 64-QAM at unit average power


def cost_ms(channel: Channel, n: int, repeat: int) -> float:
    z = np.exp(2j * np.pi * np.random.default_rng(0).random(n)).astype(np.complex64)
    channel.transmit(z)
    times = []
    for _ in range(repeat):
        t0 = time.thread_time()
        channel.transmit(z)
        times.append(time.thread_time() - t0)
    return 1e3 * float(np.median(times))


def ser_64qam(channel: Channel, frames: int, per_frame: int) -> float:
    rng = np.random.default_rng(1)
    errors = 0
    for _ in range(frames):
        idx = rng.integers(0, 8, size=(per_frame, 2))
        lv = 2 * idx - 7
        y = channel.transmit(((lv[:, 0] + 1j * lv[:, 1]) / QAM_SCALE).astype(np.complex64))
        est = np.clip(np.rint((np.stack([y.symbols.real, y.symbols.imag], 1) * QAM_SCALE + 7) / 2),
                      0, 7)
        errors += int((est != idx).any(axis=1).sum())
    return errors / (frames * per_frame)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 12288, 100_000])
    parser.add_argument("--repeat", type=int, default=50)
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # the cp = 3 ISI warning, known here

    plugins: dict[str, Channel] = {
        "awgn": AwgnChannel(AwgnConfig(name="awgn")),
        "ofdm frequency": OfdmChannel(OfdmConfig(name="ofdm")),
        "ofdm time cp=3": OfdmChannel(OfdmConfig(name="ofdm", model="time")),
    }
    print("cost of one transmit [ms, thread CPU, median]")
    print(f"{'plugin':<16}" + "".join(f"{n:>12d}" for n in args.sizes))
    for name, ch in plugins.items():
        print(f"{name:<16}" + "".join(f"{cost_ms(ch, n, args.repeat):>12.3f}" for n in args.sizes))

    print("\nuncoded 64-QAM SER over OFDM, 1000 frames x 1200 symbols")
    print(f"{'snr_db':>6} {'frequency':>10} {'time cp=7':>10} {'time cp=3':>10}")
    for snr in (10.0, 20.0, 30.0, 40.0):
        row = [
            ser_64qam(OfdmChannel(OfdmConfig(name="ofdm", snr_db=snr, model=m, cp=cp)), 1000, 1200)
            for m, cp in (("frequency", 3), ("time", 7), ("time", 3))
        ]
        print(f"{snr:>6.0f} " + " ".join(f"{v:>10.4f}" for v in row))


if __name__ == "__main__":
    main()
