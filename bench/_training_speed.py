"""Training throughput of a :class:`~tocd_bench.training.Trainable`, shared by the benches.

Baseline: reading batches alone (:meth:`Dataset.batches`: shard hash, PNG decode); compute:
the loss + AdamW step on one batch held in memory; pipeline: streaming with the trainer's
prefetch thread, i.e. what a training run sustains.
"""

from __future__ import annotations

import itertools
import time

import torch

from tocd_bench.dataset import Dataset
from tocd_bench.training import Trainable, prefetch


def training_speed(label: str, trainable: Trainable, data: Dataset, steps: int,
                   batch_size: int) -> None:
    """Print the three rates [samples/s] of ``steps`` steps of batch ``batch_size``."""
    torch.manual_seed(0)
    model = trainable.model().train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step(batch: dict) -> None:
        loss = trainable.loss(model, batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    t0 = time.perf_counter()
    source = data.batches(batch_size, shuffle=True, mix=8, history=trainable.history)
    batches = list(itertools.islice(source, steps))
    read = len(batches) * batch_size / (time.perf_counter() - t0)
    step(batches[0])  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step(batches[0])
    compute = steps * batch_size / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    source = prefetch(data.batches(batch_size, shuffle=True, seed=1, mix=8, drop_last=True,
                                   history=trainable.history))
    for batch in itertools.islice(source, steps):
        step(batch)
    pipeline = steps * batch_size / (time.perf_counter() - t0)
    print(f"{label} training, batch {batch_size}, {steps} steps, {torch.get_num_threads()} "
          "thread(s):")
    print(f"  baseline batch reading      : {read:6.0f} samples/s")
    print(f"  compute (batch in memory)   : {compute:6.0f} samples/s")
    print(f"  pipeline (streamed)         : {pipeline:6.0f} samples/s")
