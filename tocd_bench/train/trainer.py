"""``tocd-bench train``: fit a plugin's model on a collected dataset.

The core owns the loop: streaming batches (between steps, or read ahead by a thread
while PyTorch computes), AdamW with linear warm-up and cosine decay, gradient clipping,
validation on a held-out set, resumable checkpoints, loss curves (CSV and PNG) and
progress. What is trained, and how a batch becomes a loss, comes from the plugin:
its :meth:`~tocd_bench.contract.Plugin.trainable` returns a :class:`Trainable`. The core
names no plugin.

Outputs in ``train.out`` (default: the job's run dir)::

    last.pt       resumable checkpoint (weights, optimizer, step, history, RNG, and the
                  weights' moving average with ``train.ema_decay``)
    model.pt      the final weights only (their moving average with ``train.ema_decay``):
                  what a plugin loads (``agent.checkpoint=...``)
    recipe.json   command, config, seed, dataset hashes, git commit, wall time
    curves.csv    step, split (train | val), lr, samples/s and every loss term
    curves.png    the same as a figure
"""

from __future__ import annotations

import dataclasses
import json
import math
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tocd_bench.config.schema import TrainConfig
from tocd_bench.contract import Trainable
from tocd_bench.data.dataset import Dataset, open_datasets
from tocd_bench.jobs.runner import Job, build_plugins, run_job, to_dataclass
from tocd_bench.report.results import atomic_write, collect_versions
from tocd_bench.train import checkpoint

if TYPE_CHECKING:
    import torch

LAST, MODEL, RECIPE, CURVES_CSV, CURVES_PNG = (
    "last.pt", "model.pt", "recipe.json", "curves.csv", "curves.png")


# what fixes the optimisation trajectory: a resume must keep them (out, resume, val_*,
# log_every, threads, prefetch may change)
RESUME_MUST_MATCH = ("target", "epochs", "max_steps", "batch_size", "lr", "weight_decay",
                     "warmup_steps", "min_lr_ratio", "grad_clip", "mix", "ema_decay",
                     "seed")


def check_config(tc: TrainConfig) -> None:
    if not tc.data:
        raise ValueError("train.data is not set: give a dataset folder from `tocd-bench "
                         "collect`, e.g. train.data=data/train")
    for key in ("lr", "weight_decay", "min_lr_ratio", "grad_clip"):
        if not math.isfinite(getattr(tc, key)):
            raise ValueError(f"train.{key} must be a finite number, got {getattr(tc, key)}")
    if tc.grad_clip < 0:
        raise ValueError(f"train.grad_clip must be >= 0 (0: off), got {tc.grad_clip}")
    for key in ("epochs", "batch_size", "log_every", "val_every", "mix"):
        if getattr(tc, key) < 1:
            raise ValueError(f"train.{key} must be >= 1, got {getattr(tc, key)}")
    if tc.prefetch < 0:
        raise ValueError(f"train.prefetch must be >= 0, got {tc.prefetch}")
    if tc.resume and tc.init:
        raise ValueError("train.resume and train.init are exclusive: resume continues a run, "
                         "init starts a new one from its weights")
    if tc.max_steps is not None and tc.max_steps < 1:
        raise ValueError(f"train.max_steps must be >= 1 or null, got {tc.max_steps}")
    if not tc.lr > 0 or tc.weight_decay < 0 or tc.warmup_steps < 0:
        raise ValueError("train.lr must be > 0, train.weight_decay and warmup_steps >= 0")
    if tc.ema_decay is not None and not 0 < tc.ema_decay < 1:
        raise ValueError(f"train.ema_decay must be in (0, 1) or null, got {tc.ema_decay}")


def lr_at(step: int, total: int, tc: TrainConfig) -> float:
    """Learning rate of optimiser step ``step`` (0-based) of ``total``."""
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    span = max(total - tc.warmup_steps, 1)
    progress = min((step - tc.warmup_steps) / span, 1.0)
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return tc.lr * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * cosine)


def weights_average(model: torch.nn.Module, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """An exponential moving average of ``model``'s weights and buffers (BatchNorm
    statistics), to update after each optimiser step. Its decay ramps up as
    ``min(decay, (1 + n) / (10 + n))`` after n updates, so that a short fine-tune averages
    its own steps rather than the weights it started from; integer buffers (batch counts)
    follow the model."""
    import torch

    def average(means: list[torch.Tensor], nows: list[torch.Tensor], n: torch.Tensor) -> None:
        # called once per dtype group, so a group is all float or all integer
        if not means[0].is_floating_point():
            torch._foreach_copy_(means, nows)
            return
        n = float(n)
        torch._foreach_lerp_(means, nows, 1 - min(decay, (1 + n) / (10 + n)))

    return torch.optim.swa_utils.AveragedModel(model, multi_avg_fn=average, use_buffers=True)


def prefetch(source: Iterator[dict[str, np.ndarray]], depth: int = 4
              ) -> Iterator[dict[str, np.ndarray]]:
    """Run ``source`` in a thread (PNG decoding releases the GIL), ``depth`` batches ahead."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def work() -> None:
        try:
            for item in source:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.2)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put(exc)

    thread = threading.Thread(target=work, name="batch-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()


def _scalars(terms: dict[str, Any]) -> dict[str, float]:
    return {k: float(v.detach()) if hasattr(v, "detach") else float(v) for k, v in terms.items()}


class Trainer:
    """One training run of ``trainable`` on ``data`` (validated on ``val``), into ``out``."""

    def __init__(self, trainable: Trainable, tc: TrainConfig, data: Dataset,
                 val: Dataset | None, out: Path, recipe: dict[str, Any],
                 progress: bool = True) -> None:
        import torch

        self.t, self.tc, self.data, self.val, self.out = trainable, tc, data, val, out
        self.recipe = recipe
        self.show = progress
        if tc.threads is not None:
            torch.set_num_threads(int(tc.threads))
        torch.manual_seed(tc.seed)
        self.model = trainable.model()
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=tc.lr,
                                     weight_decay=tc.weight_decay)
        self.average = None if tc.ema_decay is None else weights_average(self.model,
                                                                          tc.ema_decay)
        self.selection = self._select()
        n_train = len(data) if self.selection is None else sum(map(len, self.selection))
        per_epoch = n_train // tc.batch_size
        if per_epoch < 1:
            raise ValueError(f"the dataset has {n_train} samples, fewer than one batch of "
                             f"{tc.batch_size}: lower train.batch_size or collect more")
        self.per_epoch = per_epoch
        self.samples = n_train
        self.total = min(tc.max_steps or per_epoch * tc.epochs, per_epoch * tc.epochs)
        self.step = 0
        self.history: list[dict[str, Any]] = []
        self.elapsed = 0.0  # [s] training wall time, carried over resumes

    def _select(self) -> list[np.ndarray] | None:
        """The training slots per shard (``None``: all), from the trainable's rule; shard
        i draws from its own generator (``seed``, i), so a resume re-selects the same."""
        if not self.t.select_fields:
            return None
        out = []
        for i in range(len(self.data.shards)):
            fields = self.data.read_fields(i, self.t.select_fields)
            mask = self.t.select(fields, np.random.default_rng([self.tc.seed, i]))
            out.append(np.flatnonzero(mask))
        return out

    # ---------------------------------------------------------------- checkpoints

    def resume(self, path: Path) -> None:
        import torch

        blob = checkpoint.load(path, self.t.kind, self.t.plugin, self.t.meta(),
                               hint="resume from a last.pt of the same config")
        state = blob.get("training")
        if not isinstance(state, dict):
            raise checkpoint.CheckpointError(f"checkpoint {path} holds weights only (a "
                                             "model.pt); resume needs a last.pt")
        want = self.data.content_hash
        if state.get("dataset_hash") != want:
            raise checkpoint.CheckpointError(
                f"checkpoint {path} was trained on dataset {str(state.get('dataset_hash'))[:12]}"
                f", train.data is {want[:12]}: resume with the same dataset")
        recipe = blob.get("recipe", {})
        saved = {f"train.{k}": v for k, v in recipe.get("train_config", {}).items()
                 if k in RESUME_MUST_MATCH}
        now = {f"train.{k}": getattr(self.tc, k) for k in RESUME_MUST_MATCH}
        kind = self.t.kind
        for k, v in recipe.get("config", {}).get(kind, {}).items():
            saved[f"{kind}.{k}"] = v
        for k, v in self.recipe.get("config", {}).get(kind, {}).items():
            now[f"{kind}.{k}"] = v
        changed = [k for k in saved if k in now and checkpoint.plain(saved[k]) !=
                   checkpoint.plain(now[k])]
        if changed:
            k = changed[0]
            raise checkpoint.CheckpointError(
                f"checkpoint {path} was trained with {k}={saved[k]!r}, this run has "
                f"{now[k]!r}: resume with the same train.* and {kind}.* settings")
        checkpoint.load_weights(self.model, blob, path)
        try:
            self.opt.load_state_dict(state["optimizer"])
            self.step, self.history = int(state["step"]), list(state["history"])
            self.elapsed = float(state.get("elapsed_s", 0.0))
            torch.set_rng_state(state["torch_rng"])
            if self.average is not None:
                self.average.load_state_dict(state["average"])
        except (KeyError, ValueError, TypeError, RuntimeError) as exc:
            raise checkpoint.CheckpointError(f"checkpoint {path}: bad training state "
                                             f"({exc})") from exc

    def init_weights(self, path: Path) -> None:
        """Start from every weight of checkpoint ``path``, of the same plugin and meta; the
        optimiser, schedule and step start afresh."""
        blob = checkpoint.load(path, self.t.kind, self.t.plugin, self.t.meta(),
                               hint="start from a model.pt of the same plugin and sizes")
        checkpoint.load_weights(self.model, blob, path)

    def _save_last(self) -> None:
        import torch

        training = {"optimizer": self.opt.state_dict(), "step": self.step,
                    "history": self.history, "elapsed_s": self.elapsed,
                    "torch_rng": torch.get_rng_state(),
                    "dataset_hash": self.data.content_hash}
        if self.average is not None:
            training["average"] = self.average.state_dict()
        checkpoint.save(self.out / LAST, self.t.kind, self.t.plugin, self.t.meta(),
                        self.model.state_dict(), self._recipe(), training)

    @property
    def weights(self) -> torch.nn.Module:
        """The model that validation reads and ``model.pt`` holds: the moving average with
        ``train.ema_decay``, else the trained model itself."""
        return self.model if self.average is None else self.average.module

    def _recipe(self) -> dict[str, Any]:
        return {**self.recipe, "steps": self.step, "train_wall_time_s": round(self.elapsed, 1),
                "train_samples": self.samples}

    # ---------------------------------------------------------------- loop

    def _batches(self) -> Iterator[dict[str, np.ndarray]]:
        """Training batches from the current step on (epoch e shuffles with seed + e), read
        ``train.prefetch`` batches ahead by a thread, or between steps."""
        tc = self.tc
        epoch, skip = divmod(self.step, self.per_epoch)
        while True:
            source = self.data.batches(tc.batch_size, shuffle=True, seed=tc.seed * 1000 + epoch,
                                       mix=tc.mix, drop_last=True, skip=skip * tc.batch_size,
                                       selection=self.selection)
            yield from prefetch(source, tc.prefetch) if tc.prefetch else source
            epoch, skip = epoch + 1, 0

    def validate(self) -> dict[str, float]:
        import torch

        assert self.val is not None
        sums: dict[str, float] = {}
        n = 0
        model = self.weights
        model.eval()
        with torch.inference_mode():
            for i, batch in enumerate(self.val.batches(self.tc.batch_size)):
                if self.tc.val_batches is not None and i >= self.tc.val_batches:
                    break
                b = len(batch["image"])
                for k, v in _scalars(self.t.loss(model, batch)).items():
                    sums[k] = sums.get(k, 0.0) + v * b
                n += b
        self.model.train()
        return {k: v / max(n, 1) for k, v in sums.items()}

    def fit(self) -> dict[str, Any]:
        """Train to ``total`` steps; returns the last validation (or training) row."""
        import torch

        from tocd_bench.jobs.progress import progress_bar

        tc = self.tc
        self.model.train()
        window: dict[str, float] = {}
        count, t_log = 0, time.perf_counter()
        last_val: dict[str, Any] | None = None
        with progress_bar(self.show, "steps · {task.fields[info]}") as bar:
            task = bar.add_task(f"train · {self.t.plugin}", total=self.total,
                                completed=self.step, info="")
            batches = self._batches()
            while self.step < self.total:
                t0 = time.perf_counter()
                batch = next(batches)
                lr = lr_at(self.step, self.total, tc)
                for group in self.opt.param_groups:
                    group["lr"] = lr
                terms = self.t.loss(self.model, batch)
                loss = terms["total"]
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss is {float(loss)} at step {self.step}: lower "
                                             "train.lr or check the dataset")
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                if tc.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc.grad_clip)
                self.opt.step()
                if self.average is not None:
                    self.average.update_parameters(self.model)
                self.step += 1
                self.elapsed += time.perf_counter() - t0
                for k, v in _scalars(terms).items():
                    window[k] = window.get(k, 0.0) + v
                count += 1
                if self.step % tc.log_every == 0 or self.step == self.total:
                    now = time.perf_counter()
                    rate = count * tc.batch_size / max(now - t_log, 1e-9)
                    row = {"step": self.step, "split": "train", "lr": lr,
                           "samples_per_s": round(rate, 1),
                           **{k: v / count for k, v in window.items()}}
                    self.history.append(row)
                    window, count, t_log = {}, 0, now
                    write_curves(self.history, self.out, figure=False)
                    info = f"loss {row['total']:.3f} · {rate:.0f} samples/s"
                    if last_val:
                        info += f" · val {last_val['total']:.3f}"
                    bar.update(task, info=info)
                if self.step % tc.val_every == 0 or self.step == self.total:
                    if self.val is not None:
                        last_val = {"step": self.step, "split": "val", "lr": lr,
                                    **self.validate()}
                        self.history.append(last_val)
                    self._save_last()
                    write_curves(self.history, self.out)
                    t_log = time.perf_counter()  # the rate counts training, not this
                bar.update(task, completed=self.step)
            batches.close()  # stops the prefetch thread now, not when collected
        checkpoint.save(self.out / MODEL, self.t.kind, self.t.plugin, self.t.meta(),
                        self.weights.state_dict(), self._recipe())
        atomic_write(self.out / RECIPE,
                     (json.dumps(self._recipe(), indent=1, default=str) + "\n").encode())
        train_rows = [r for r in self.history if r["split"] == "train"]
        final = {"step": self.step, "train_total": train_rows[-1]["total"] if train_rows else None}
        if last_val:
            final.update({f"val_{k}": v for k, v in last_val.items()
                          if k not in ("step", "split", "lr")})
        return final


def write_curves(history: list[dict[str, Any]], out: Path, figure: bool = True) -> None:
    """``curves.csv`` (one row per log or validation) and, with ``figure``, ``curves.png``
    (every loss term vs step)."""
    import csv
    import io

    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    atomic_write(out / CURVES_CSV, text.getvalue().encode())
    if not figure:
        return

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [k for k in keys if k not in ("step", "split", "lr", "samples_per_s")]
    fig, axes = plt.subplots(1, len(terms), figsize=(3.2 * len(terms), 3.0), squeeze=False)
    for ax, term in zip(axes[0], terms, strict=True):
        for split, style in (("train", "-"), ("val", "o-")):
            rows = [r for r in history if r["split"] == split and term in r]
            if rows:
                ax.plot([r["step"] for r in rows], [r[term] for r in rows], style,
                        label=split, ms=3)
        ax.set_title(term)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    atomic_write(out / CURVES_PNG, buffer.getvalue())


# ------------------------------------------------------------------ the job


def train_job(cfg: DictConfig) -> str:
    """Hydra task of ``tocd-bench train``; returns the job's output folder (its record,
    kind ``train``, is written there even on failure)."""
    return run_job(cfg, "train", {"train.seed": int(cfg.train.seed)}, _train)


def resolve_target(target: str | None, built: dict[str, Any], named: set[str]) -> str:
    """The plugin kind ``tocd-bench train`` trains: ``train.target``, or else the one kind
    chosen on the command line (``codec=jscc_ae``) whose plugin can train, else the agent.

    Raises
    ------
    ValueError
        One line when the kind is unknown or the choice is ambiguous.
    """
    from tocd_bench.contract import Plugin

    if target is not None:
        if target not in built:
            raise ValueError(f"train.target={target!r} is not a plugin kind; choose from "
                             f"{sorted(built)}")
        return target
    can_train = [k for k in sorted(named & set(built))
                 if type(built[k]).trainable is not Plugin.trainable]
    if len(can_train) > 1:
        raise ValueError(f"both {' and '.join(can_train)} can be trained: set train.target="
                         f"{can_train[0]} (or {', '.join(can_train[1:])})")
    return can_train[0] if can_train else "agent"


def _train(cfg: DictConfig, job: Job) -> None:
    from hydra.core.hydra_config import HydraConfig

    tc = to_dataclass(TrainConfig, cfg.train)
    check_config(tc)
    built = build_plugins(cfg, job)
    overrides = list(HydraConfig.get().overrides.task)
    named = {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}
    tc = dataclasses.replace(tc, target=resolve_target(tc.target, built, named))
    plugin = built[tc.target]
    trainable = plugin.trainable(built)
    if trainable is None:
        raise ValueError(f"{tc.target} {job.choices[tc.target]!r} has nothing to train; pick a "
                         f"trainable {tc.target} (tocd-bench plugins {tc.target})")
    trainable.kind, trainable.plugin = tc.target, job.choices[tc.target]
    data = open_datasets(tc.data if isinstance(tc.data, str) else list(tc.data))
    val = Dataset(tc.val_data) if tc.val_data else None
    for d in (data, val):
        if d is not None:
            trainable.check(d)
    out = Path(tc.out) if tc.out else job.out
    out.mkdir(parents=True, exist_ok=True)
    recipe = {
        "command": " ".join(["tocd-bench train", *overrides]),
        "config": OmegaConf.to_container(cfg, resolve=True),
        "seed": tc.seed,
        "dataset": {"folder": str(data.folder), "content_hash": data.content_hash,
                    "samples": len(data), "parts": data.manifest.get("parts")},
        "init": None if not tc.init else {"path": str(tc.init),
                                          "digest": checkpoint.digest(Path(tc.init))},
        "val_dataset": None if val is None else {"folder": str(tc.val_data),
                                                 "content_hash": val.content_hash,
                                                 "samples": len(val)},
        "git_commit": job.git_commit,
        "versions": collect_versions(),
        "train_config": dataclasses.asdict(tc),
    }
    trainer = Trainer(trainable, tc, data, val, out, recipe, progress=job.progress)
    if tc.resume:
        trainer.resume(Path(tc.resume))
    elif tc.init:
        trainer.init_weights(Path(tc.init))
    final = trainer.fit()
    if tc.install:
        from tocd_bench.train.install import install

        target, *others = install(out / MODEL, Path(tc.install), trainable,
                                  tc.install_companions)
        job.extra["installed"] = str(target)
        if others:
            job.extra["installed_companions"] = [str(p) for p in others]
    job.episodes.append(final)
    job.extra["training"] = {"target": tc.target, "out": str(out), "steps": trainer.step,
                             "wall_time_s": round(trainer.elapsed, 1),
                             "samples_per_s": round(trainer.step * tc.batch_size /
                                                    max(trainer.elapsed, 1e-9), 1),
                             "model": str(out / MODEL)}
