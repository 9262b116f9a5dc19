"""``tocd-bench run [-m] [OVERRIDES...]``: one driving job, or a Hydra sweep."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

EPILOG = (
    "Examples: tocd-bench run 'eval.towns=[test_town05]' eval.repetitions=1 | "
    "tocd-bench run -m codec=raw delay.uplink=0,5,10 hydra/launcher=joblib"
)


class RunFailed(RuntimeError):
    """The job ran but failed; its record holds the error."""


def add_hydra_command(
    app: typer.Typer,
    name: str,
    doc: str,
    epilog: str,
    task: Callable[[], Callable[[Any], str]],
    config_name: str,
    after: Callable[[list[dict[str, Any]]], None] | None = None,
) -> None:
    """Add ``tocd-bench NAME [-m] [--cfg] [OVERRIDES...]`` running ``task()`` through Hydra.

    ``task`` returns the Hydra task function; it is called only when the command
    runs, so heavy imports stay out of ``--help``. ``after`` runs on a sweep's records.
    """
    from rich.markup import escape

    def command(
        ctx: typer.Context,
        multirun: bool = typer.Option(
            False, "-m", "--multirun", help="Sweep: comma-separated values, Hydra launchers."
        ),
        cfg: bool = typer.Option(False, "--cfg", help="Print the composed config and exit."),
        fmt: str = typer.Option("rich", "--format", help="Table format: rich|markdown|csv|json."),
    ) -> None:
        from tocd_bench.jobs import hydra_app

        overrides = list(ctx.args)
        if cfg:
            typer.echo(hydra_app.show_config(overrides, config_name=config_name))
            return
        launch_and_print(task(), overrides, multirun, fmt, config_name=config_name,
                         after=after if multirun else None)

    command.__doc__ = doc
    app.command(
        name,
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        epilog=escape(epilog),  # rich markup would take [test_town05] for a style
    )(command)


def _drive_task() -> Callable[[Any], str]:
    from tocd_bench.jobs.runner import drive_job

    return drive_job


def register(app: typer.Typer) -> None:
    add_hydra_command(
        app, "run",
        "Drive the evaluation protocol for one configuration (Hydra overrides: key=value).",
        EPILOG, _drive_task, config_name="run",
    )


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
    from tocd_bench.jobs import hydra_app
    from tocd_bench.report.results import read_records
    from tocd_bench.report.tables import print_table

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
