"""``tocd-bench train [OVERRIDES...]``: fit a plugin's model (agent=tgcp, ...) on a dataset."""

from __future__ import annotations

from typing import Any

import typer

from tocd_bench.cli.run import add_hydra_command

EPILOG = (
    "Examples: tocd-bench train agent=tgcp train.data=data/train train.val_data=data/val | "
    "tocd-bench train train.data=data/train train.resume=outputs/.../last.pt"
)


def _train_task() -> Any:
    from tocd_bench.train.trainer import train_job

    return train_job


def register(app: typer.Typer) -> None:
    add_hydra_command(
        app, "train",
        "Train the model of a plugin (train.target, default the agent) on a collected "
        "dataset, validate on a held-out one, save resumable checkpoints, loss curves "
        "(CSV, PNG) and the recipe (Hydra overrides: key=value).",
        EPILOG, _train_task, config_name="train",
    )
