"""``tocd-bench reproduce``: the paper's four experiments, their figures, tables and report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command(
        "reproduce",
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        epilog="Examples: tocd-bench reproduce --scale quick eval.workers=2 | "
               "tocd-bench reproduce --only snr,delay hydra/launcher=joblib",
    )
    def reproduce(
        ctx: typer.Context,
        scale: Annotated[str, typer.Option(
            "--scale", help="quick: a few points, 1 weather x 1 repetition (~15 min); paper: every "
                            "point on eval=paper.")] = "quick",
        only: Annotated[str, typer.Option(
            "--only", help="Comma-separated experiments: bandwidth,snr,selection,delay.")] = "",
        out: Annotated[Path | None, typer.Option(
            "--out", help="Output folder (default: reproduce/<scale>); run again to resume.")
        ] = None,
    ) -> None:
        """Run every point of the paper's experiments (bandwidth ratio, SNR, selected JSCC
        symbols, delay) as Hydra sweeps, resuming finished and stopped points, then write
        the figures (PNG, PDF), ranked tables (markdown, CSV) and REPORT.md into --out.
        Series whose plugins do not exist yet are listed as not available. Hydra overrides
        (key=value) go to every point."""
        from tocd_bench.experiments.reproduce import run, write_outputs

        folder = out or Path("reproduce") / scale
        chosen = run(scale, [n for n in only.split(",") if n], folder, list(ctx.args),
                     say=lambda line: typer.echo(line, err=True))
        written, failed = write_outputs(folder, chosen)
        for path in written:
            typer.echo(str(path))
        if failed:  # the report lists them with their errors
            typer.echo(f"{failed} point(s) failed: {folder / 'REPORT.md'} lists them", err=True)
            raise typer.Exit(1)
