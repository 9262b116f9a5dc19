"""``tocd-bench collect [OVERRIDES...]``: record an expert dataset for behaviour cloning."""

from __future__ import annotations

from typing import Any

import typer

from tocd_bench.cli.run import add_hydra_command

EPILOG = (
    "Examples: tocd-bench collect | "
    "tocd-bench collect collect.episodes=400 collect.max_slots=null collect.out=data/expert"
)


def _collect_task() -> Any:
    from tocd_bench.data.collect import collect_job

    return collect_job


def register(app: typer.Typer) -> None:
    add_hydra_command(
        app, "collect",
        "Drive the expert through the training towns (routes, weathers, seeds, steering "
        "perturbations) and record a streamed, hashed dataset of frames, m_t, actions, "
        "waypoints and future actions (Hydra overrides: key=value; collect.out=PATH, "
        "default the job's run dir).",
        EPILOG, _collect_task, config_name="collect",
    )
