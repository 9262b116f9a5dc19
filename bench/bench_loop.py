"""Closed-loop slots per second with each codec over OFDM (PHY abstraction), expert driving.

    .venv/bin/python bench/bench_loop.py [--slots 600] [--snr 10]

The baseline, measured in the same run, is the raw codec over the ideal channel
(no link simulation). Each row drives the same episode (test_town05, route 0,
ClearNoon) for ``--slots`` slots and prints wall slots/s and the per-stage cost.
Targets (issue 3): JPEG <= 5 ms per slot, JPEG2000 and BPG <= 20 ms per slot.
"""

from __future__ import annotations

import argparse
import time

from tocd_bench.contract import Delay, registry
from tocd_bench.link import DigitalLink, LinkConfig
from tocd_bench.loop.closed_loop import ClosedLoop
from tocd_bench.loop.score import ScoreConfig

ROWS = [
    ("raw", {}, "ideal"),
    ("jpeg", {"target_ratio": 0.232}, "ofdm"),
    ("jpeg2000", {"target_ratio": 0.251}, "ofdm"),
    ("bpg", {"target_ratio": 0.183}, "ofdm"),
]


def run(codec: str, params: dict, channel: str, snr: float, slots: int) -> dict:
    info = registry.get("codec", codec)
    codec_cfg = info.config(name=codec, **params)
    chan_info = registry.get("channel", channel)
    chan_cfg = chan_info.config(name=channel, **({"snr_db": snr} if channel != "ideal" else {}))
    names = {"world": "pymunk_town", "codec": codec, "channel": channel, "agent": "expert"}
    loop = ClosedLoop(
        world=registry.create("world", "pymunk_town"), codec=registry.create("codec", codec_cfg),
        channel=registry.create("channel", chan_cfg), agent=registry.create("agent", "expert"),
        names=names, link=DigitalLink(LinkConfig(mode="abstraction")), delay=Delay(),
        failure_policy="hold", score=ScoreConfig(), max_slots=slots,
    )
    t0 = time.perf_counter()
    row = loop.run_episode("test_town05", 0, "ClearNoon", 0, base_seed=0)
    wall = time.perf_counter() - t0
    return {"slots/s": row["slots"] / wall, "ms/slot": 1e3 * wall / row["slots"],
            "ratio": row["link"]["bandwidth_ratio"], "FER": row["link"]["frame_failure_rate"],
            **{f"{k} ms": v for k, v in row["timing_ms_per_slot"].items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=600)
    ap.add_argument("--snr", type=float, default=10.0, help="OFDM Es/N0 [dB]")
    args = ap.parse_args()
    registry.discover()
    results = {}
    for codec, params, channel in ROWS:
        results[codec] = run(codec, params, channel, args.snr, args.slots)
        backend = getattr(registry.create("codec", codec), "backend", "")
        label = f"{codec}{' (' + backend + ')' if backend else ''} / {channel}"
        r = results[codec]
        stages = "  ".join(f"{k} {v:6.2f}" for k, v in r.items() if k.endswith(" ms"))
        print(f"{label:28s} {r['slots/s']:7.0f} slots/s {r['ms/slot']:6.2f} ms/slot "
              f"ratio {r['ratio']:.3f} FER {r['FER']:.2f} | {stages}")
    base = results["raw"]["ms/slot"]
    for codec in results:
        extra = results[codec]["ms/slot"] - base
        print(f"{codec:10s} adds {extra:6.2f} ms per slot to raw/ideal ({base:.2f} ms)")


if __name__ == "__main__":
    main()
