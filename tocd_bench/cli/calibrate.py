"""``tocd-bench calibrate-link``: regenerate the PHY-abstraction BLER table."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

DEFAULT_SNR = "5.5:8.5:0.25"


def parse_grid(text: str) -> list[float]:
    """``"a:b:step"`` (inclusive) or ``"x,y,z"`` -> increasing Es/N0 values [dB]."""
    import numpy as np

    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            return [round(v, 6) for v in np.arange(start, stop + step / 2, step)]
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(
            f"--snr {text!r} must be START:STOP:STEP (STEP > 0) or a comma-separated list [dB]"
        ) from None
    if values != sorted(values):
        raise ValueError(f"--snr {text!r} must be increasing")
    return values


def register(app: typer.Typer) -> None:
    @app.command("calibrate-link")
    def calibrate_link(
        snr: Annotated[
            str, typer.Option("--snr", help="Es/N0 grid [dB]: START:STOP:STEP or a,b,c")
        ] = DEFAULT_SNR,
        blocks: Annotated[int, typer.Option("--blocks", help="Most blocks per SNR point")] = 1000,
        min_errors: Annotated[
            int, typer.Option("--min-errors", help="Stop a point after this many block errors")
        ] = 100,
        k: Annotated[int, typer.Option("--k", help="Information bits per block, CRC incl.")] = 2048,
        n: Annotated[int, typer.Option("--n", help="Coded bits per block")] = 6144,
        m: Annotated[int, typer.Option("--m", help="Bits per QAM symbol")] = 6,
        num_iter: Annotated[int, typer.Option("--iter", help="BP decoder iterations")] = 20,
        crc: Annotated[str, typer.Option("--crc", help="Per-block CRC")] = "CRC24B",
        seed: Annotated[int, typer.Option("--seed", help="Seed of bits and noise")] = 0,
        out: Annotated[
            Path | None,
            typer.Option(
                "--out",
                help="Table file [default: the shipped table of this code in tocd_bench/link/]",
                show_default=False,
            ),
        ] = None,
    ) -> None:
        """Measure the bit-true chain's BLER over AWGN and write the abstraction's table."""
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        from tocd_bench.link import LinkConfig
        from tocd_bench.link.abstraction import TABLE_DIR, table_name
        from tocd_bench.link.calibrate import calibrate

        grid = parse_grid(snr)
        if blocks < 1 or min_errors < 1:
            raise ValueError("--blocks and --min-errors must be >= 1")
        cfg = LinkConfig(
            mode="bit_true", code_k=k, code_n=n, bits_per_symbol=m, num_iter=num_iter, crc=crc
        )
        path = out if out is not None else TABLE_DIR / table_name(k, n, m)
        console = Console(stderr=True)
        with Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            "{task.fields[errors]} errors",
            TimeElapsedColumn(),
            console=console,
        ) as bar:
            tasks = {
                s: bar.add_task(f"{s:5.2f} dB", total=blocks, errors=0, visible=False) for s in grid
            }

            def progress(point: float, done: int, errors: int) -> None:
                finished = errors >= min_errors or done >= blocks
                bar.update(
                    tasks[point],
                    completed=blocks if finished else done,
                    errors=errors,
                    visible=True,
                    description=f"{point:5.2f} dB ({done} blocks)",
                )

            command = shlex.join(["tocd-bench", *sys.argv[1:]]) if sys.argv else ""
            table = calibrate(
                cfg, grid, blocks, min_errors, seed=seed, command=command, progress=progress
            )
        table.save(path)
        for s, b, count in zip(table.snr_db, table.bler, table.blocks, strict=True):
            console.print(f"{s:6.2f} dB  BLER {b:.4f}  ({count} blocks)")
        console.print(f"wrote {path} in {table.recipe['seconds']} s")
