"""Benchmark: per-frame cost of the image codecs at the default camera (96x256).

Frames come from the ``pymunk_town`` world, driven through every weather. Each codec
runs at its fixed default quality and rate-controlled to the paper's bandwidth ratios
(JPEG 0.232, JPEG2000 0.251, BPG 0.183) under the paper's link (5G LDPC 2048/6144,
64-QAM: 1024 channel symbols per 2048-bit block). Printed per configuration: encode and
decode time per frame (median, and p95 of the sum; CPU time of this process, threads
included, so that other processes on a shared machine do not count; wall alongside,
which is what counts for subprocess backends), encoder calls per frame, achieved ratio
l_z / l_x, the knob chosen, PSNR. A baseline measured in the same run heads the table:
the ``raw`` codec (bytes copy) and an OpenCV RGB<->BGR round trip.

    .venv/bin/python bench/bench_codecs.py [--frames 200] [--town test_town05] [--link]

``--link`` adds rows for a whole slot: encode -> digital link (``abstraction`` mode)
over the ``ofdm`` channel at 10 dB -> decode, the loop's digital path.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_world import make_driver  # noqa: E402 - sibling script, not a package

from tocd_bench.contract import (  # noqa: E402
    Codec,
    Payload,
    registry,  # noqa: E402
)

PAPER_RATIO = {"jpeg": 0.232, "jpeg2000": 0.251, "bpg": 0.183}


def paper_link(n_bytes: int) -> int:
    """Channel symbols for ``n_bytes`` under the paper's code and modulation."""
    return -(-8 * n_bytes // 2048) * 1024


def collect_frames(n: int, town: str) -> list[np.ndarray]:
    """``n`` camera frames, every 5th slot of driven episodes, cycling the weathers."""
    world = registry.create("world", "pymunk_town")
    _, reset, act = make_driver(world)
    weathers = world.weathers()
    per_episode = -(-n // len(weathers))
    frames: list[np.ndarray] = []
    episode = 0
    while len(frames) < n:
        obs, info = world.reset(episode, {"town": town, "route": episode % 4,
                                          "weather": weathers[episode % len(weathers)]})
        reset(info["route"])
        taken, slot, terminated = 0, 0, False
        while taken < per_episode and len(frames) < n and not terminated:
            obs, _, terminated, _, _ = world.step(act(obs))
            slot += 1
            if slot % 5 == 0:
                frames.append(obs.image)
                taken += 1
        episode += 1
    return frames


def make_codec(name: str, **kw) -> Codec:
    info = registry.get("codec", name)
    assert info.config is not None and info.cls is not None
    codec = info.cls(info.config(name=name, **kw))
    codec.bind_link(paper_link)
    return codec


def measure(label: str, codec: Codec, frames: list[np.ndarray], link=None, channel=None
            ) -> None:
    """Encode and decode every frame (first one untimed: warm-up); print one row."""
    calls = [0]
    if hasattr(codec, "encode_at"):
        inner = codec.encode_at

        def counted(image, k):
            calls[0] += 1
            return inner(image, k)

        codec.encode_at = counted
    codec.decode(codec.encode(frames[0]), None)
    calls[0] = 0
    enc, dec, total, wall, psnr, ratio, quality, lost = [], [], [], [], [], [], [], 0
    for image in frames:
        w0, t0 = time.perf_counter(), time.process_time()
        payload = codec.encode(image)
        t1 = time.process_time()
        if link is not None:
            data, _, csi = link.send(payload.data, channel)
            payload = Payload(data=data, meta=payload.meta)
        t2 = time.process_time()
        out = codec.decode(payload, None)
        t3, w3 = time.process_time(), time.perf_counter()
        enc.append(t1 - t0)
        dec.append(t3 - t2)
        total.append(t3 - t0)
        wall.append(w3 - w0)
        ratio.append(payload.meta.get("ratio", paper_link(len(payload.data)) / image.size))
        quality.append(payload.meta.get("quality", float("nan")))
        if out.ok:
            psnr.append(cv2.PSNR(out.image, image))
        else:
            lost += 1
    def ms(xs: list[float], pct: float = 50) -> float:
        return 1e3 * float(np.percentile(xs, pct))

    q = np.asarray(quality, dtype=float)
    knob = f"{np.nanmin(q):g}..{np.nanmedian(q):g}..{np.nanmax(q):g}" if np.isfinite(q).any() \
        else "-"
    print(f"  {label:34s} {ms(enc):6.2f} {ms(dec):6.2f} {ms(total):7.2f} {ms(total, 95):7.2f} "
          f"{ms(wall):7.2f} {calls[0] / len(frames):5.2f} {np.mean(ratio):6.3f} "
          f"{knob:>16s} {np.mean(psnr) if psnr else float('nan'):6.2f}"
          + (f"  lost {lost}/{len(frames)}" if lost else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--town", default="test_town05")
    ap.add_argument("--link", action="store_true", help="also time whole slots over OFDM")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):  # one core, as a vehicle's codec would get
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    registry.discover()
    frames = collect_frames(args.frames, args.town)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bpg = make_codec("bpg")
    print(f"{len(frames)} frames {frames[0].shape[0]}x{frames[0].shape[1]} from {args.town}, "
          f"all weathers; bpg backend: {bpg.backend}"
          + (f" ({caught[0].message})" if caught else ""))
    print(f"  {'configuration':34s} {'enc':>6s} {'dec':>6s} {'e+d':>7s} {'e+d95':>7s} "
          f"{'wall':>7s} {'calls':>5s} {'ratio':>6s} {'knob min..med..max':>16s} {'PSNR':>6s}")
    print(f"  {'':34s} {'[ms CPU, medians; e+d95: p95]':>36s} {'[ms]':>7s}")
    measure("baseline: raw (bytes copy)", make_codec("raw"), frames)

    class CvCopy(Codec):
        """RGB->BGR->RGB through OpenCV: the floor of any OpenCV codec call."""

        def encode(self, image):
            return Payload(data=cv2.cvtColor(image, cv2.COLOR_RGB2BGR).tobytes(),
                           meta={"shape": image.shape})

        def decode(self, payload, csi):
            from tocd_bench.contract import Decoded

            bgr = np.frombuffer(payload.data, np.uint8).reshape(payload.meta["shape"])
            return Decoded(image=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))

    measure("baseline: cv2 RGB<->BGR copy", CvCopy(registry.get("codec", "raw").config()),
            frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = [("jpeg quality=75", "jpeg", {}),
                ("jpeg target_ratio=0.232", "jpeg", {"target_ratio": 0.232}),
                ("jpeg2000 compression_ratio=20", "jpeg2000", {}),
                ("jpeg2000 target_ratio=0.251", "jpeg2000", {"target_ratio": 0.251}),
                ("bpg qp=29", "bpg", {}),
                ("bpg target_ratio=0.183", "bpg", {"target_ratio": 0.183})]
        for label, name, kw in rows:
            measure(label, make_codec(name, **kw), frames)
        if args.link:
            try:
                from tocd_bench.link import DigitalLink, LinkConfig

                link = DigitalLink(LinkConfig(mode="abstraction"))
                info = registry.get("channel", "ofdm")
                channel = info.cls(info.config(name="ofdm", snr_db=10.0))
                channel.seed(np.random.default_rng(0))
            except Exception as exc:  # noqa: BLE001 - the link is optional here
                print(f"  (no link rows: {type(exc).__name__}: {exc})")
                return
            print("  whole slot: encode + link (abstraction, ofdm 10 dB) + decode")
            for label, name, kw in rows[1::2]:
                measure("slot " + label, make_codec(name, **kw), frames, link, channel)


if __name__ == "__main__":
    main()
