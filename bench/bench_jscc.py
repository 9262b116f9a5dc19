"""Benchmark: deep JSCC codecs (JSCC-AE, JSCC-VAE): encode/decode, training, closed loop.

On real frames of a collected dataset, with the shipped checkpoints (or ``--checkpoint``):

- encode and decode ms per frame at batch 1 (``Codec.encode`` / ``decode``, what the loop
  calls) and batched (8 and 32 frames); baseline: JPEG encode + decode of the same frames
  at its default quality, timed in the same run;
- training samples per second (the codec's loss over the OFDM channel + AdamW step, one
  batch in memory, and streamed from the dataset); baseline: reading batches alone;
- closed-loop slots per second of ``tocd-bench run`` with TGCP driving on each codec over
  OFDM (one short episode), against ``codec=raw channel=ideal``.

    .venv/bin/python bench/bench_jscc.py [--data data/val] [--steps 30]
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _training_speed import training_speed
from omegaconf import OmegaConf

from tocd_bench.contract import registry
from tocd_bench.data.dataset import Dataset

CODECS = ("jscc_ae", "jscc_vae")


def _ms(seconds: list[float]) -> str:
    a = np.sort(np.asarray(seconds) * 1e3)
    return f"median {np.median(a):6.2f} ms  p90 {a[int(0.9 * (len(a) - 1))]:6.2f} ms"


def codec_speed(name: str, frames: np.ndarray) -> None:
    codec = registry.create("codec", OmegaConf.create({"name": name}))
    channel = registry.create("channel", OmegaConf.create({"name": "ofdm", "snr_db": 10.0}))
    channel.seed(np.random.default_rng(0))
    payload = codec.encode(frames[0])  # loads the checkpoint
    enc, dec = [], []
    for image in frames:
        t0 = time.perf_counter()
        payload = codec.encode(image)
        t1 = time.perf_counter()
        received = channel.transmit(payload.symbols)
        payload.symbols = received.symbols
        t2 = time.perf_counter()
        codec.decode(payload, received)
        dec.append(time.perf_counter() - t2)
        enc.append(t1 - t0)
    print(f"{name}, batch 1, {len(frames)} frames, {torch.get_num_threads()} thread(s):")
    print(f"  encode : {_ms(enc)}")
    print(f"  decode : {_ms(dec)}")
    for b in (8, 32):
        batch = np.ascontiguousarray((list(frames) * (b // len(frames) + 1))[:b])
        z = codec.encode_batch(batch)
        nv = np.full(z.shape, 0.1, np.float32)
        t0 = time.perf_counter()
        z = codec.encode_batch(batch)
        t1 = time.perf_counter()
        codec.decode_batch(z, nv)
        t2 = time.perf_counter()
        print(f"  batch {b:2d}: encode {(t1 - t0) / b * 1e3:5.2f} ms/frame, decode "
              f"{(t2 - t1) / b * 1e3:5.2f} ms/frame")


def jpeg_baseline(frames: np.ndarray) -> None:
    codec = registry.create("codec", OmegaConf.create({"name": "jpeg"}))
    enc, dec = [], []
    for image in frames:
        t0 = time.perf_counter()
        payload = codec.encode(image)
        t1 = time.perf_counter()
        codec.decode(payload, None)
        dec.append(time.perf_counter() - t1)
        enc.append(t1 - t0)
    print(f"baseline jpeg (quality 75), batch 1: encode {_ms(enc)}; decode {_ms(dec)}")


def closed_loop(slots: int) -> None:
    exe = Path(sys.executable).with_name("tocd-bench")
    protocol = ["agent=tgcp", "eval.towns=[test_town05]", "eval.routes=[0]",
                "eval.weathers=[ClearNoon]", "eval.repetitions=1", f"loop.max_slots={slots}",
                "progress=false"]
    points = [("raw", "ideal"), *((c, "ofdm") for c in CODECS)]
    print(f"closed loop, tgcp, one episode of up to {slots} slots:")
    with tempfile.TemporaryDirectory() as tmp:
        for codec, channel in points:
            out = Path(tmp) / codec
            subprocess.run([str(exe), "run", *protocol, f"codec={codec}", f"channel={channel}",
                            f"hydra.run.dir={out}"], check=True, capture_output=True)
            rec = json.loads((out / "record.json").read_text())
            ep = rec["episodes"][0]
            rate = ep["slots"] / ep["wall_time_s"]
            stages = ", ".join(f"{k} {v:.2f}" for k, v in ep["timing_ms_per_slot"].items())
            label = "baseline " if codec == "raw" else ""
            print(f"  {label}{codec:8s} over {channel:5s}: {rate:6.0f} slots/s ({stages} ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/val", help="a tocd-bench collect dataset")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--slots", type=int, default=400)
    args = parser.parse_args()
    registry.discover([])
    data = Dataset(args.data)
    frames = np.stack([s["image"] for s in itertools.islice(data.samples(), args.frames)])
    torch.set_num_threads(1)
    jpeg_baseline(frames)
    for name in CODECS:
        codec_speed(name, frames)
    torch.set_num_threads(2)
    channel = registry.create("channel", OmegaConf.create({"name": "ofdm"}))
    for name in CODECS:
        codec = registry.create("codec", OmegaConf.create({"name": name}))
        training_speed(name, codec.trainable({"channel": channel}), data, args.steps,
                       args.batch_size)
    closed_loop(args.slots)


if __name__ == "__main__":
    main()
