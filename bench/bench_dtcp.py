"""Benchmark: the paper's pair per slot, JSCC-VIB on the vehicle and at the edge and DTCP,
against raw frames + TGCP (the baseline, measured in the same run), one torch thread.

Frames are rendered by ``pymunk_town`` (test_town05, every weather); each configuration
runs over all of them, warmed up, and prints the median and p90 [ms] of each stage per
slot: encode (vehicle), the OFDM channel at 20 dB, decode (edge), the agent's act.

    .venv/bin/python bench/bench_dtcp.py [--frames 200] [--selected 1024]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_codecs import collect_frames  # noqa: E402 - sibling script, not a package

from tocd_bench.contract import Delay, EdgeObservation, Measurements, registry  # noqa: E402


def _ms(samples: list[float]) -> str:
    a = np.sort(np.asarray(samples) * 1e3)
    return f"{np.median(a):6.2f} / {a[int(0.9 * (len(a) - 1))]:6.2f}"


def measure(label: str, codec_cfg: dict, agent_name: str, frames: list[np.ndarray]) -> None:
    world = registry.create("world", "pymunk_town")
    codec = registry.create("codec", OmegaConf.create(codec_cfg))
    channel = registry.create("channel", OmegaConf.create({"name": "ofdm", "snr_db": 20.0}))
    channel.seed(np.random.default_rng(0))
    agent = registry.create("agent", OmegaConf.create({"name": agent_name}))
    agent.bind_world(world)
    agent.reset(None)
    times: dict[str, list[float]] = {"encode": [], "channel": [], "decode": [], "agent": []}
    for i, image in enumerate([*frames[:10], *frames]):
        t0 = time.perf_counter()
        payload = codec.encode(image)
        t1 = time.perf_counter()
        out = channel.transmit(payload.symbols) if payload.symbols is not None else None
        if out is not None:
            payload.symbols = out.symbols
        t2 = time.perf_counter()
        decoded = codec.decode(payload, out) if payload.symbols is not None else None
        t3 = time.perf_counter()
        agent.act(EdgeObservation(
            now=0, delay=Delay(), image=image if decoded is None else decoded.image,
            latent=None if decoded is None else decoded.latent,
            measurements=Measurements(speed=4.0, command=4, target_point=np.array([20.0, 0.0]),
                                      timestamp=0)))
        t4 = time.perf_counter()
        if i >= 10:  # warmed up
            for key, (a, b) in {"encode": (t0, t1), "channel": (t1, t2), "decode": (t2, t3),
                                "agent": (t3, t4)}.items():
                times[key].append(b - a)
    total = [sum(v) for v in zip(*times.values(), strict=True)]
    print(f"  {label:<34}" + "".join(f"{_ms(v):>17}" for v in times.values())
          + f"{_ms(total):>17}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--selected", type=int, default=1024)
    args = ap.parse_args()
    torch.set_num_threads(1)
    registry.discover()
    frames = collect_frames(args.frames, "test_town05")
    print(f"per slot, 1 torch thread, {len(frames)} frames of test_town05 (96x256); "
          "median / p90 [ms]")
    print(f"  {'configuration':<34}" + "".join(f"{k:>17}" for k in
                                                 ("encode", "OFDM 20 dB", "decode", "agent",
                                                  "total")))
    measure("baseline: raw + tgcp", {"name": "raw"}, "tgcp", frames)
    measure(f"jscc_vib (l={args.selected}) + dtcp",
            {"name": "jscc_vib", "selected": args.selected}, "dtcp", frames)


if __name__ == "__main__":
    main()
