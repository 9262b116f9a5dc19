"""Benchmark: bit-true vs PHY-abstraction link over the OFDM channel.

Sends ``--frames`` frames of ``--blocks`` code blocks (5G LDPC (2048, 6144), 64-QAM,
CRC24B; 20 blocks ~ one JPEG frame at the paper's ratio) per Es/N0 point from 0 to
20 dB through the ``ofdm`` channel plugin (a local Rayleigh block-fading model when it
is missing), in both modes with common random numbers: frame ``i`` at a given SNR sees
the same channel taps and noise in both modes, so the frame failure rates (FER: a frame
fails when any of its blocks fails) differ only through the abstraction's error. Prints
FER and BLER per point, the largest FER gap (target <= 0.05) and the cost per frame
of each mode (target: abstraction >= 50x faster). Timings are process CPU time, so
other jobs on a shared machine count less.

    .venv/bin/python bench/bench_link.py [--frames 30] [--blocks 20] [--docs]

``--docs`` writes ``docs/link/bler_awgn.png`` (the shipped calibration table) and
``docs/link/fer_ofdm.png`` (FER vs SNR, both modes).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tocd_bench.contract import Channel, ChannelOutput, PluginConfig
from tocd_bench.link import DigitalLink, LinkConfig, load_table

DOCS = Path(__file__).resolve().parents[1] / "docs" / "link"
# Sionna over AWGN, 256 codewords each (STACK-NOTES): Es/N0 [dB] -> BLER
REFERENCE = {6.0: 1.0, 6.25: 0.97, 6.5: 0.83, 6.75: 0.41, 7.0: 0.15, 7.5: 0.004, 8.0: 0.0}


@dataclass
class FadingConfig(PluginConfig):
    snr_db: float = 10.0  # [dB]


class BlockRayleigh(Channel):
    """Fallback: one Rayleigh gain per 12 subcarriers, i.i.d. per subcarrier, ZF."""

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        n, no = symbols.shape[0], 10 ** (-self.cfg.snr_db / 10)
        h = (self.rng.standard_normal(12) + 1j * self.rng.standard_normal(12)) / np.sqrt(2)
        h = np.tile(h, -(-n // 12))[:n].astype(np.complex64)
        noise = (self.rng.standard_normal(n) + 1j * self.rng.standard_normal(n)) * np.sqrt(no / 2)
        return ChannelOutput(
            (symbols + noise / h).astype(np.complex64), h, (no / np.abs(h) ** 2).astype(np.float32)
        )


def make_channel(snr_db: float) -> tuple[Channel, str]:
    try:
        from tocd_bench_plugins.channels.ofdm import OfdmChannel, OfdmConfig
    except ImportError:
        return BlockRayleigh(FadingConfig(snr_db=snr_db)), "local block Rayleigh (12 subcarriers)"
    return OfdmChannel(OfdmConfig(snr_db=snr_db)), "ofdm plugin (frequency model, defaults)"


def run_mode(
    mode: str, snrs: list[float], frames: int, n_bytes: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """FER ``[s]``, BLER ``[s]`` and CPU seconds per frame of one mode."""
    link = DigitalLink(LinkConfig(mode=mode))
    data_rng = np.random.default_rng(1)
    fer, bler = np.zeros(len(snrs)), np.zeros(len(snrs))
    cpu = 0.0
    for s, snr in enumerate(snrs):
        failed = errors = blocks = 0
        channel, _ = make_channel(snr)
        for i in range(frames):
            ss = np.random.SeedSequence([i, int(round(snr * 100))])
            channel_ss, link_ss = ss.spawn(2)
            channel.seed(np.random.default_rng(channel_ss))
            link.seed(np.random.default_rng(link_ss))
            data = data_rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
            t0 = time.process_time()
            _, report, _ = link.send(data, channel)
            cpu += time.process_time() - t0
            failed += report.block_errors > 0
            errors += report.block_errors
            blocks += report.blocks
        fer[s], bler[s] = failed / frames, errors / blocks
        print(f"  {mode:11s} {snr:5.1f} dB  FER {fer[s]:.3f}  BLER {bler[s]:.4f}", flush=True)
    return fer, bler, cpu / (frames * len(snrs))


def plot(
    snrs: list[float], fer: dict[str, np.ndarray], frames: int, blocks: int, name: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    DOCS.mkdir(parents=True, exist_ok=True)
    table = load_table(LinkConfig())
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.semilogy(table.snr_db, np.maximum(table.bler, 1e-4), "o-", label="calibration (this repo)")
    ax.semilogy(
        list(REFERENCE), np.maximum(list(REFERENCE.values()), 1e-4), "x--", label="STACK-NOTES"
    )
    ax.set(xlabel="Es/N0 [dB]", ylabel="BLER (0 drawn at 1e-4)", ylim=(5e-5, 1.5))
    ax.set_title("5G LDPC (2048, 6144) + CRC24B, 64-QAM, 20 it., AWGN", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(DOCS / "bler_awgn.png", dpi=120)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for mode, marker in (("bit_true", "o-"), ("abstraction", "x--")):
        ax.plot(snrs, fer[mode], marker, label=mode)
    ax.set(xlabel="Es/N0 [dB]", ylabel="frame failure rate")
    ax.set_title(f"{name}: {frames} frames x {blocks} blocks per point", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(DOCS / "fer_ofdm.png", dpi=120)
    print(f"wrote {DOCS / 'bler_awgn.png'} and {DOCS / 'fer_ofdm.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="frames per SNR point")
    parser.add_argument("--blocks", type=int, default=20, help="code blocks per frame")
    parser.add_argument("--step", type=float, default=2.0, help="SNR step [dB] over 0-20 dB")
    parser.add_argument("--docs", action="store_true", help="write the PNGs to docs/link/")
    args = parser.parse_args()
    snrs = [float(v) for v in np.arange(0.0, 20.0 + args.step / 2, args.step)]
    n_bytes = DigitalLink(LinkConfig()).payload_bits // 8 * args.blocks
    _, name = make_channel(10.0)
    print(f"channel: {name}; {args.frames} frames x {args.blocks} blocks ({n_bytes} bytes)")
    DigitalLink(LinkConfig(mode="bit_true")).send(b"warm-up", make_channel(30.0)[0])
    fer, cost = {}, {}
    for mode in ("abstraction", "bit_true"):
        fer[mode], _, cost[mode] = run_mode(mode, snrs, args.frames, n_bytes)
    gap = np.abs(fer["bit_true"] - fer["abstraction"])
    print(f"{'Es/N0 [dB]':>10s} {'FER bit_true':>12s} {'FER abstr.':>10s} {'|gap|':>6s}")
    for s, snr in enumerate(snrs):
        print(f"{snr:10.1f} {fer['bit_true'][s]:12.3f} {fer['abstraction'][s]:10.3f} {gap[s]:6.3f}")
    speedup = cost["bit_true"] / cost["abstraction"]
    print(
        f"max FER gap {gap.max():.3f} (target <= 0.05: {'PASS' if gap.max() <= 0.05 else 'FAIL'})"
    )
    print(
        f"CPU per {args.blocks}-block frame: bit_true {cost['bit_true'] * 1e3:.1f} ms, "
        f"abstraction {cost['abstraction'] * 1e3:.2f} ms, speed-up {speedup:.0f}x "
        f"(target >= 50x: {'PASS' if speedup >= 50 else 'FAIL'})"
    )
    if args.docs:
        plot(snrs, fer, args.frames, args.blocks, name)


if __name__ == "__main__":
    main()
