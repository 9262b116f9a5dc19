"""Training throughput of a :class:`~tocd_bench.train.trainer.Trainable`, shared by the benches.

Baseline: reading batches alone (:meth:`Dataset.batches`: shard hash, PNG decode); compute:
the loss + AdamW step on one batch held in memory; streamed: what a training run sustains,
the batches read between steps (``train.prefetch=0``) or by a thread 4 batches ahead
(``train.prefetch=4``); compute again with the weights' moving average updated after each
step (``train.ema_decay``).
"""

from __future__ import annotations

import itertools
import time

import torch

from tocd_bench.contract import Trainable
from tocd_bench.data.dataset import Dataset
from tocd_bench.train.trainer import prefetch, weights_average


def training_speed(label: str, trainable: Trainable, data: Dataset, steps: int,
                   batch_size: int) -> None:
    """Print the rates [samples/s] of ``steps`` steps of batch ``batch_size``."""
    t0 = time.perf_counter()
    source = data.batches(batch_size, shuffle=True, mix=8, drop_last=True)
    batches = list(itertools.islice(source, steps))  # and the streamed runs' shards cached
    read = len(batches) * batch_size / (time.perf_counter() - t0)
    print(f"{label} training, batch {batch_size}, {steps} steps, {torch.get_num_threads()} "
          "thread(s):")
    print(f"  {'baseline batch reading':37s}: {read:6.0f} samples/s")
    torch.manual_seed(0)
    model = trainable.model().train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    average = weights_average(model, 0.999)

    def step(batch: dict, average=None) -> None:
        loss = trainable.loss(model, batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if average is not None:
            average.update_parameters(model)

    step(batches[0])  # warm-up
    for mean, how in ((None, "compute (batch in memory)"), (average, "compute + moving average")):
        t0 = time.perf_counter()
        for _ in range(steps):
            step(batches[0], average=mean)
        compute = steps * batch_size / (time.perf_counter() - t0)
        print(f"  {how:37s}: {compute:6.0f} samples/s")
    for ahead in (0, 4):
        t0 = time.perf_counter()
        source = data.batches(batch_size, shuffle=True, mix=8, drop_last=True)
        for batch in itertools.islice(prefetch(source, ahead) if ahead else source, steps):
            step(batch)
        pipeline = steps * batch_size / (time.perf_counter() - t0)
        how = "a thread reads ahead" if ahead else "read between steps"
        print(f"  {f'streamed, {how}':37s}: {pipeline:6.0f} samples/s")


def compute_rate(model: torch.nn.Module, trainable: Trainable, batch: dict, steps: int,
                 lr: float = 1e-4) -> float:
    """Samples/s of ``steps`` steps of ``trainable``'s loss + AdamW (on the parameters that
    need a gradient) on one batch held in memory, after a warm-up step."""
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr)

    def step() -> None:
        loss = trainable.loss(model, batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * len(batch["image"]) / (time.perf_counter() - t0)
