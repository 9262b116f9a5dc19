"""``tocd-bench run [-m] [OVERRIDES...]``: one driving job, or a Hydra sweep."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

EPILOG = (
    "Examples: tocd-bench run eval.towns=[test_town05] eval.repetitions=1 | "
    "tocd-bench run -m codec=raw delay.uplink=0,5,10 hydra/launcher=joblib"
)


class RunFailed(RuntimeError):
    """The job ran but failed; its record holds the error."""


def register(app: typer.Typer) -> None:
    @app.command(
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        epilog=EPILOG,
    )
    def run(
        ctx: typer.Context,
        multirun: bool = typer.Option(
            False, "-m", "--multirun", help="Sweep: comma-separated values, Hydra launchers."
        ),
        cfg: bool = typer.Option(False, "--cfg", help="Print the composed config and exit."),
        fmt: str = typer.Option("rich", "--format", help="Table format: rich|markdown|csv|json."),
    ) -> None:
        """Drive the evaluation protocol for one configuration (Hydra overrides: key=value)."""
        from tocd_bench import hydra_app

        overrides = list(ctx.args)
        if cfg:
            typer.echo(hydra_app.show_config(overrides))
            return
        from tocd_bench.runner import drive_job

        launch_and_print(drive_job, overrides, multirun, fmt)


def launch_and_print(
    task: Callable[[Any], str],
    overrides: list[str],
    multirun: bool,
    fmt: str,
    config_name: str = "run",
    after: Callable[[list[dict[str, Any]]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``task`` (one job or a sweep), print the ranked table; returns the records.

    ``after(records)`` runs next (e.g. to draw a figure), failed sweep points included.
    A single failed job raises :class:`RunFailed` (one line); failed sweep points are
    listed on stderr and make the command exit 1 after the table.
    """
    from tocd_bench import hydra_app
    from tocd_bench.results import read_records
    from tocd_bench.tables import print_table

    folders = hydra_app.launch(task, overrides, multirun=multirun, config_name=config_name)
    records = read_records([Path(f) for f in folders])
    failed = [r for r in records if r.get("status") != "ok"]
    if not multirun and failed:
        raise RunFailed(f"{failed[0].get('error')} (record in {folders[0]})")
    print_table(records, fmt=fmt)
    if after is not None:
        after(records)
    for r in failed:
        typer.echo(f"failed job: {r.get('error')}", err=True)
    if failed:
        raise typer.Exit(1)
    return records
