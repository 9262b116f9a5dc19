"""Benchmark: would driving episodes in lockstep, batching the agent's network, pay?

Vectorised environments step N episodes together and run the policy once on the N
observations. For the closed loop that pays only if the network costs less per frame in
a batch, and it keeps records identical only if a frame's outputs do not depend on the
batch it is in (the loop is chaotic: a last-bit difference in a steer changes the episode).
On frames rendered by ``pymunk_town``, for the shipped ``tgcp`` network as the agent runs
it (traced, frozen, one torch thread), this prints per batch size the time per frame
against batch 1 (the baseline, in the same run) and the largest difference of its
outputs from the same frames run one at a time.

    .venv/bin/python bench/bench_lockstep.py [--frames 64] [--reps 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_codecs import collect_frames  # noqa: E402 - sibling script, not a package

from tocd_bench.contract import registry  # noqa: E402

BATCHES = (1, 2, 4, 8, 16)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    registry.discover()
    world = registry.create("world", "pymunk_town")
    agent = registry.create("agent", "tgcp")
    agent.bind_world(world)
    agent.reset(None)
    net = agent._acting  # what TgcpAgent.act runs each slot
    frames = np.stack(collect_frames(args.frames, "test_town05"))
    n = len(frames)
    inputs = (torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous(),
              torch.full((n,), 5.0), torch.full((n,), 4, dtype=torch.int64),
              torch.tensor([[20.0, 0.0]]).repeat(n, 1))

    def run(b: int) -> list[torch.Tensor]:
        outs = [net(*(x[i:i + b] for x in inputs)) for i in range(0, n - n % b, b)]
        return [torch.cat([o[k] for o in outs]) for k in range(3)]

    print(f"tgcp acting network, 1 torch thread, {n} frames of test_town05 (96x256)")
    print(f"  {'batch':>5} {'ms/frame':>9} {'vs batch 1':>11} {'max |diff| from batch 1':>24}")
    with torch.inference_mode():
        single = run(1)
        base = None
        for b in BATCHES:
            run(b)  # warm up this shape
            t0 = time.perf_counter()
            for _ in range(args.reps):
                out = run(b)
            per_frame = (time.perf_counter() - t0) / args.reps / (n - n % b) * 1e3
            base = base or per_frame
            diff = max(float((o - s[:len(o)]).abs().max()) for o, s in zip(out, single,
                                                                            strict=True))
            print(f"  {b:>5} {per_frame:>9.2f} {base / per_frame:>10.2f}x {diff:>24.2e}")


if __name__ == "__main__":
    main()
