"""``tocd-bench link [-m] [OVERRIDES...]``: link-level quality of codec x channel;
``tocd-bench plot PATHS --out FILE``: its figure from any records."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

import typer

from tocd_bench.cli.run import add_hydra_command

EPILOG = (
    "Examples: tocd-bench link codec=jpeg channel=awgn channel.snr_db=10 | "
    "tocd-bench link -m codec=jpeg,jpeg2000,bpg channel=ofdm channel.snr_db=0,5,10,15,20"
)
FIGURE = "link.png"  # written into a sweep's folder


def register(app: typer.Typer) -> None:
    add_hydra_command(
        app, "link",
        "Codec x channel without driving: PSNR, SSIM, ratio, block and frame failures on "
        "frames rendered from the world (Hydra overrides: key=value). A sweep also draws "
        "quality vs SNR and vs ratio into its folder (link.png).",
        EPILOG, _link_task, config_name="link", after=_plot_sweep,
    )

    @app.command("plot")
    def plot(
        paths: Annotated[
            list[Path], typer.Argument(help="Record files or folders searched for record.json")
        ],
        out: Annotated[Path, typer.Option("--out", "-o", help="PNG file to write")],
    ) -> None:
        """Figure of link-level records: PSNR and SSIM vs SNR, PSNR vs bandwidth ratio."""
        from tocd_bench.report.plots import plot_link
        from tocd_bench.report.results import read_records

        typer.echo(f"figure: {plot_link(read_records(paths), out)}")


def _link_task() -> Any:
    from tocd_bench.jobs.linklevel import link_job

    return link_job


def _plot_sweep(records: list[dict[str, Any]]) -> None:
    """Draw the sweep's figure into its folder (the common parent of its jobs' folders)."""
    from tocd_bench.report.plots import plot_link

    if not any(r.get("status") == "ok" for r in records):
        return
    jobs = [Path(r["_path"]).parent for r in records]
    sweep = Path(os.path.commonpath([j.parent for j in jobs]))
    typer.echo(f"figure: {plot_link(records, sweep / FIGURE)}", err=True)
