"""``tocd-bench protocol [WORLD]``: the towns, routes and weathers a world offers, and the
default evaluation protocol (what ``eval.towns``, ``eval.routes``, ``eval.weathers`` take)."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer


def describe(world_name: str) -> dict[str, Any]:
    """The world's splits, each town's routes, its weathers and the default protocol.

    Output
    ------
    dict
        ``world``, ``tau`` [s], ``towns`` (``{split: {town: [route ids]}}``; a training town
        lists its route count as ``routes: N``), ``weathers`` and ``default`` (the towns,
        routes per town, weathers, repetitions and episodes of ``tocd-bench run``), and
        ``paper``: the sections of ``eval=paper``, when that preset is this world's.
    """
    from tocd_bench.config.schema import EvalConfig
    from tocd_bench.contract import registry

    registry.discover([])
    world = registry.create("world", world_name)
    towns = {split: {t: world.routes(t) for t in world.towns(split)}
             for split in ("test", "train")}
    weathers = world.weathers()
    reps = EvalConfig().repetitions
    episodes = sum(len(r) for r in towns["test"].values()) * len(weathers) * reps
    info = {"world": world_name, "tau": world.tau, "towns": towns, "weathers": weathers,
            "default": {"towns": list(towns["test"]), "weathers": weathers,
                        "repetitions": reps, "episodes": episodes}}
    paper = _paper_preset()
    if paper is not None and paper["selection"]["reference"]["world"]["name"] == world_name:
        info["paper"] = {"sections": len(paper["sections"]),
                         "totals": paper["selection"]["totals"],
                         "towns": paper["selection"]["towns"],
                         "episodes": len(paper["sections"]) * len(paper["weathers"])
                         * paper["repetitions"]}
    return info


def _paper_preset() -> dict[str, Any] | None:
    import yaml

    from tocd_bench.cli.select_sections import default_out

    path = default_out()
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def register(app: typer.Typer) -> None:
    @app.command("protocol")
    def protocol(
        world: Annotated[str, typer.Argument(help="World plugin name.")] = "pymunk_town",
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    ) -> None:
        """List a world's towns (with their route ids) and weathers, and the default
        evaluation protocol, as eval.towns / eval.routes / eval.weathers take them."""
        info = describe(world)
        if as_json:
            print(json.dumps(info, indent=2))
            return
        from rich.console import Console
        from rich.markup import escape

        console = Console(highlight=False)
        console.print(f"[bold]{escape(world)}[/bold]: one slot is {info['tau']} s")
        for split, towns in info["towns"].items():
            console.print(f"{split} towns:")
            for town, routes in towns.items():
                shown = (", ".join(map(str, routes)) if len(routes) <= 8
                         else f"0..{len(routes) - 1} (seeded routes, for collect)")
                console.print(f"  {escape(town)}: routes {shown}")
        console.print("weathers: " + ", ".join(info["weathers"]))
        d = info["default"]
        console.print(f"default protocol (tocd-bench run): the {len(d['towns'])} test towns x "
                      f"their routes x {len(d['weathers'])} weathers x {d['repetitions']} "
                      f"repetitions = {d['episodes']} episodes")
        p = info.get("paper")
        if p:
            t = p["totals"]
            console.print(f"eval=paper (tocd-bench select-sections): {p['sections']} sections "
                          f"of {', '.join(p['towns'])}, {t['length_m']:g} m, {t['turns']} "
                          f"turns, {t['lights']} lights = {p['episodes']} episodes")
