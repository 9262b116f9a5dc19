"""Benchmark: expert dataset collection, frames per second and megabytes per 1000 frames.

Drives the same planned episodes (``collect`` defaults: training towns, all weathers,
perturbations on) in one process as

- baseline: world + camera + expert with its labels (``last_plan``), nothing written
  (run before and after the collection, averaged: the shared machine's load drifts);
- collect: :func:`~tocd_bench.data.collect.record_episodes`, what ``tocd-bench collect``
  runs: the same driving plus PNG encoding and shard writing (hash, fsync) in a
  background thread, into a temporary folder.

Prints frames/s of each (wall clock), the writing overhead per frame, and the size of
the written shards per 1000 frames (frames and labels).

    .venv/bin/python bench/bench_collect.py [--episodes 8] [--slots 300]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from omegaconf import OmegaConf

from tocd_bench.config.schema import CollectConfig
from tocd_bench.contract import registry
from tocd_bench.data.collect import drive_episode, episode_plan, record_episodes
from tocd_bench.data.dataset import Dataset
from tocd_bench.loop.score import ScoreConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--slots", type=int, default=300, help="slots per episode")
    args = parser.parse_args()

    registry.discover([])
    world = registry.create("world", OmegaConf.create({"name": "pymunk_town"}))
    agent = registry.create("agent", OmegaConf.create({"name": "expert"}))
    agent.bind_world(world)
    names = {"world": "pymunk_town", "agent": "expert"}
    cc = CollectConfig(episodes=args.episodes, max_slots=args.slots)
    score = ScoreConfig()
    plan = episode_plan(world, cc)
    drive_episode(world, agent, names, plan[0], CollectConfig(max_slots=50), score)  # warm-up

    def baseline() -> tuple[float, int]:
        t0 = time.perf_counter()
        n = sum(drive_episode(world, agent, names, ep, cc, score).row["slots"] for ep in plan)
        return time.perf_counter() - t0, n

    t_base, frames = baseline()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        writer = record_episodes(world, agent, names, plan, cc, score, Path(tmp))
        manifest = writer.finish({}, {})
        t_coll = time.perf_counter() - t0
        t0 = time.perf_counter()
        read = sum(1 for _ in Dataset(tmp).samples())
        t_read = time.perf_counter() - t0
    t_base = 0.5 * (t_base + baseline()[0])  # before and after: the load drifts
    world.close()
    c = manifest["counts"]
    print(f"{frames} frames, {len(plan)} episodes of <= {args.slots} slots, "
          f"image {list(manifest['image']['shape'])}, {c['perturbed_slots']} perturbed")
    print(f"baseline (world + expert + labels, no writing): {frames / t_base:7.0f} frames/s")
    print(f"collect  (+ PNG, shards, hashes)              : {frames / t_coll:7.0f} frames/s "
          f"({1e3 * (t_coll - t_base) / frames:+.2f} ms/frame against the baseline)")
    print(f"size: {c['bytes'] / 1e6 / frames * 1e3:.1f} MB per 1000 frames "
          f"({c['image_bytes'] / frames / 1e3:.1f} KB/frame of PNG; raw frame "
          f"{3 * manifest['image']['shape'][0] * manifest['image']['shape'][1] / 1e3:.1f} KB)")
    print(f"read back (verify + decode, one pass)          : {read / t_read:7.0f} frames/s")


if __name__ == "__main__":
    main()
