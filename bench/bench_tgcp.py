"""Benchmark: TGCP inference per slot (batch 1 and batched) and training samples per second.

Inference, on real frames of a collected dataset, ``--threads`` torch threads:

- baseline: the network straight from the checkpoint (eager, BatchNorm unfused);
- agent: :meth:`TgcpAgent.act`, what the closed loop calls each slot (tensors from numpy,
  the network traced, frozen and optimised for inference on the current control step,
  TCP's controller and fusion), median and p90 over ``--slots``; and the same with
  ``agent.optimize=false`` (the eager network, BatchNorm folded); each agent warmed up and
  timed in a loop of its own;
- batched: the network on batches of 8 and 32 frames, ms per frame.

Training, ``tocd-bench train``'s loss + AdamW step on the agent's default network
(:mod:`_training_speed`: baseline batch reading, compute on a batch in memory, streamed),
and reading PNG against raw frames.

    .venv/bin/python bench/bench_tgcp.py [--data data/val] [--checkpoint PATH] [--steps 40]
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _training_speed import training_speed
from omegaconf import OmegaConf

from tocd_bench.contract import Delay, EdgeObservation, Measurements, registry
from tocd_bench.data.dataset import Dataset, reencode


def _ms(samples: list[float]) -> tuple[float, float]:
    a = np.sort(np.asarray(samples) * 1e3)
    return float(np.median(a)), float(a[int(0.9 * (len(a) - 1))])


def inference(data: Dataset, checkpoint: str | None, threads: int, slots: int) -> None:
    from tocd_bench_plugins.agents._tcp.network import TgcpNet
    from tocd_bench_plugins.agents.tgcp import TgcpNetConfig

    from tocd_bench.train import checkpoint as ckpt

    cfg = {"name": "tgcp", "threads": threads}
    if checkpoint:
        cfg["checkpoint"] = checkpoint
    world = registry.create("world", "pymunk_town")  # the ego the controller steers
    agent = registry.create("agent", OmegaConf.create(cfg))
    agent.bind_world(world)
    agent.reset(None)
    unoptimized = registry.create("agent", OmegaConf.create({**cfg, "optimize": False}))
    unoptimized.bind_world(world)
    unoptimized.reset(None)
    samples = list(itertools.islice(data.samples(), slots))
    blob = ckpt.load(agent.checkpoint_path, "agent", "tgcp")
    eager = TgcpNet(TgcpNetConfig(**blob["meta"]["net"]))
    ckpt.load_weights(eager, blob, agent.checkpoint_path)
    eager.eval()

    def tensors(batch: list[dict]) -> tuple[torch.Tensor, ...]:
        images = np.stack([s["image"] for s in batch])
        return (torch.from_numpy(images).permute(0, 3, 1, 2),
                torch.tensor([float(s["speed"]) for s in batch]),
                torch.tensor([int(s["command"]) for s in batch]),
                torch.from_numpy(np.stack([s["target_point"] for s in batch])))

    with torch.inference_mode():
        for s in samples[:10]:
            eager(*tensors([s]))
        times_eager = []
        for s in samples:
            t0 = time.perf_counter()
            eager(*tensors([s]))
            times_eager.append(time.perf_counter() - t0)
    observations = [EdgeObservation(
        now=0, delay=Delay(), image=s["image"],
        measurements=Measurements(speed=float(s["speed"]), command=int(s["command"]),
                                  target_point=s["target_point"],
                                  timestamp=int(s["timestamp"])))
        for s in samples]

    def act_times(acting: Any) -> list[float]:
        # a loop of its own, warmed up, as the closed loop runs one agent: the first calls of
        # a frozen graph profile and optimise it, and timed slot by slot between the other
        # agent's calls the optimised one ran twice as slow (docs/learning)
        for obs in observations[:10]:
            acting.act(obs)
        times = []
        for obs in observations:
            t0 = time.perf_counter()
            acting.act(obs)
            times.append(time.perf_counter() - t0)
        return times

    times_unoptimized, times_agent = act_times(unoptimized), act_times(agent)
    e50, e90 = _ms(times_eager)
    u50, u90 = _ms(times_unoptimized)
    a50, a90 = _ms(times_agent)
    print(f"inference, {threads} thread(s), {len(samples)} slots:")
    print(f"  baseline eager net, batch 1 : median {e50:5.2f} ms  p90 {e90:5.2f} ms")
    print(f"  agent.act, optimize=false   : median {u50:5.2f} ms  p90 {u90:5.2f} ms")
    print(f"  agent.act, batch 1          : median {a50:5.2f} ms  p90 {a90:5.2f} ms "
          f"(target <= 5 ms)")
    net = agent._net
    for b in (8, 32):
        batch = tensors((samples * (b // len(samples) + 1))[:b])
        with torch.inference_mode():
            net(*batch)
            t0 = time.perf_counter()
            reps = 5
            for _ in range(reps):
                net(*batch)
        per_frame = (time.perf_counter() - t0) / reps / b * 1e3
        print(f"  batched net, batch {b:2d}       : {per_frame:5.2f} ms per frame")


def reading(data: Dataset, batch_size: int = 32) -> None:
    """PNG frames against raw ones: reading batches alone, the same 4 shards copied both
    ways into a temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        first = range(min(4, len(data.shards)))
        sets = {}
        for encoding in ("png", "raw"):
            reencode(data, Path(tmp) / encoding, encoding, shards=first)
            sets[encoding] = Dataset(Path(tmp) / encoding)
        print(f"reading batches of {batch_size} (shard hash, frames), {len(first)} shards:")
        read = {}
        for encoding, label in (("png", "PNG frames (baseline)"), ("raw", "raw frames")):
            t0 = time.perf_counter()
            n = sum(len(b["image"]) for b in sets[encoding].batches(batch_size, mix=4))
            read[encoding] = n / (time.perf_counter() - t0)
            print(f"  {label:37s}: {read[encoding]:6.0f} samples/s")
        print(f"  {'raw speed-up':37s}: {read['raw'] / read['png']:6.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/val", help="a tocd-bench collect dataset")
    parser.add_argument("--checkpoint", default=None, help="default: the shipped one")
    parser.add_argument("--slots", type=int, default=300)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--batch-size", type=int, default=32)
    args = parser.parse_args()
    registry.discover([])
    data = Dataset(args.data)
    for threads in (1, 2):
        inference(data, args.checkpoint, threads, args.slots)
    torch.set_num_threads(2)
    from tocd_bench_plugins.agents._tcp.training import TgcpTraining
    from tocd_bench_plugins.agents.tgcp import TgcpConfig

    training_speed("tgcp", TgcpTraining(TgcpConfig()), data, args.steps, args.batch_size)
    reading(data, args.batch_size)


if __name__ == "__main__":
    main()
