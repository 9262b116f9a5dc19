"""``tocd-bench table``: a ranked table over result records."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from tocd_bench.report.tables import FORMATS

DEFAULT_PATHS = ("outputs", "multirun")
HELP = (
    "Rank configurations by mean driving score, from the records of runs and sweeps.\n\n"
    "Columns of driving records: DS driving score (mean ± 95 % confidence half-width, n/a under"
    " 5 episodes, too few for an interval); RC route completion [%]; IP infraction penalty (the"
    " product of the infractions' factors); counts of collisions with pedestrians (ped), "
    "vehicles (veh) and static objects (static), red lights run (red), stop signs (stop), "
    "stretches driven outside the route's lanes (lane), route deviations of more than 30 m "
    "(dev), episodes ended blocked (blocked: standing 60 s) or at the route timeout (timeout); "
    "n episodes; failed jobs. A count column that is zero everywhere is left out."
)


def default_paths() -> list[Path]:
    """Hydra's default output folders (``outputs``, ``multirun``) that exist here."""
    return [Path(p) for p in DEFAULT_PATHS if Path(p).exists()]


def register(app: typer.Typer) -> None:
    @app.command("table", help=HELP)
    def table(
        paths: Annotated[
            list[Path] | None,
            typer.Argument(
                help="Record files or folders searched for record.json "
                "[default: outputs, multirun]",
                show_default=False,
            ),
        ] = None,
        by: Annotated[
            str | None,
            typer.Option(
                "--by",
                help="Comma-separated dotted config keys to group by [default: the keys that vary]",
                show_default=False,
            ),
        ] = None,
        sort: Annotated[
            str | None,
            typer.Option(
                "--sort",
                help="Metric (driving_score, route_completion, ...) or config key to rank by "
                "[default: driving_score]",
                show_default=False,
            ),
        ] = None,
        fmt: Annotated[
            str,
            typer.Option("--format", "-f", help=f"Output format: {', '.join(FORMATS)}"),
        ] = "rich",
        show_failed: Annotated[
            bool,
            typer.Option("--show-failed",
                         help="List the jobs that did not finish (failed, interrupted, or "
                         "stopped with only partial/ episodes) and why."),
        ] = False,
    ) -> None:
        """Rank configurations by mean driving score, from the records of runs and sweeps."""
        from tocd_bench.report.results import read_records, unfinished
        from tocd_bench.report.tables import print_table

        if fmt not in FORMATS:
            raise ValueError(f"unknown --format {fmt!r}; choose from {', '.join(FORMATS)}")
        if not paths:
            paths = default_paths()
            if not paths:
                raise FileNotFoundError(
                    "no results folder here (looked for outputs/ and multirun/); "
                    "pass PATHS or run `tocd-bench run` first"
                )

        def warn(exc: Exception) -> None:
            print(f"warning: skipped {exc}", file=sys.stderr)

        records = read_records(paths, on_error=warn)
        if not records:
            raise FileNotFoundError(f"no result records under {', '.join(map(str, paths))}")
        keys = [k.strip() for k in by.split(",") if k.strip()] if by else None
        print_table(records, by=keys, sort=sort, fmt=fmt)
        stopped = unfinished(paths, records)
        if show_failed:
            for folder, state, reason in stopped:
                print(f"{state}: {folder}: {reason}", file=sys.stderr)
        elif stopped:
            print(f"{len(stopped)} job(s) did not finish (tocd-bench table --show-failed "
                  "lists them)", file=sys.stderr)
