"""``tocd-bench select-sections [OVERRIDES...]``: choose the paper's evaluation sections."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

HEADER = """\
# eval=paper: the paper's protocol, the road sections where TGCP drives a perfect score
# (paper, Experimental Setup), each driven in every weather, `repetitions` times.
# Written by `tocd-bench select-sections` ({command}); `selection` records how: the rule,
# the reference plugins and their versions (the agent's includes its checkpoint hash),
# every candidate with its scores. Do not edit by hand: run the command again.
"""


def default_out() -> Path:
    import tocd_bench.config

    return Path(tocd_bench.config.__file__).parent / "eval" / "paper.yaml"


def register(app: typer.Typer) -> None:
    @app.command(
        "select-sections",
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        epilog="Example: tocd-bench select-sections eval.workers=2",
    )
    def select_sections(
        ctx: typer.Context,
        out: Annotated[Path | None, typer.Option(
            "--out", help="Protocol file to write (default: the eval=paper preset).")] = None,
        runs: Annotated[Path, typer.Option(
            "--runs", help="Folder of the selection runs, one per town (resumable).")] = Path(
                "outputs/select-sections"),
    ) -> None:
        """Drive every one-junction section of the test towns' routes with TGCP (raw frames,
        ideal link, no delay) in all weathers x repetitions, town by town, and keep those
        it drives perfectly until they hold 600 m, two turns and a traffic light; write
        them as the eval=paper protocol. Hydra overrides (key=value) go to every run."""
        import yaml

        from tocd_bench.experiments.sections import select

        preset = select(list(ctx.args), runs)
        target = out or default_out()
        target.parent.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(preset, sort_keys=False, default_flow_style=None, width=160)
        target.write_text(HEADER.format(command=preset["selection"]["command"]) + text)
        t = preset["selection"]["totals"]
        met = "" if preset["selection"]["met"] else " (short of the rule's totals)"
        typer.echo(f"{len(preset['sections'])} sections, {t['length_m']:g} m, {t['turns']} "
                   f"turns, {t['lights']} lights from {', '.join(preset['selection']['towns'])}"
                   f"{met}: {target}")
