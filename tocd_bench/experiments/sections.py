"""Sections of the fixed test routes, and the paper's rule for choosing them.

The paper evaluates on "road sections where TGCP achieves a perfect driving score of 100".
A candidate section holds one junction of a route: it runs from the middle of the lane
before the junction to the middle of the lane after it (the route's own start and end for
the first and last). A section is kept when the reference agent scores 100 in every
weather and repetition on it; the kept sections of the first test towns that together
make a protocol worth driving (:data:`ENOUGH`) are the protocol.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tocd_bench.contract import Route, World

LANEFOLLOW = 4  # navigation command off junctions (CARLA RoadOption numbering)
TURN_NAMES = {1: "left", 2: "right", 3: "straight"}
PERFECT = 100.0  # [DS] what the reference agent must score on every episode of a section


@dataclass(frozen=True)
class Enough:
    """What the kept sections must hold together, so that every experiment has its cases
    (the delay experiment needs turns for DTCP's fusion to switch branches)."""

    length_m: float = 600.0
    turns: int = 2  # junction turns, left or right
    lights: int = 1  # traffic-light stop lines


ENOUGH = Enough()


@dataclass(frozen=True)
class Section:
    """One junction of a route, lane middle to lane middle.

    Parameters
    ----------
    town, route :
        The fixed route it is cut from.
    start, end : float
        [m] along the route.
    turn : str
        What the route does at its junction: ``left``, ``right`` or ``straight``.
    lights : int
        Traffic-light stop lines inside it.
    """

    town: str
    route: int
    start: float
    end: float
    turn: str
    lights: int

    @property
    def length(self) -> float:
        return self.end - self.start

    def config(self) -> dict[str, Any]:
        """As ``eval.sections`` takes it."""
        return {"town": self.town, "route": self.route, "start": self.start, "end": self.end}


def cut(town: str, route_id: int, route: Route) -> list[Section]:
    """``route`` cut into one-junction sections at the middles of the lanes between its
    junctions (a junction being a run of turn commands, its approach included)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.points, axis=0),
                                                        axis=1))])
    on = np.concatenate([[0], (route.commands != LANEFOLLOW).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(on))
    spans = list(zip(edges[::2], edges[1::2] - 1, strict=True))  # first, last point index
    if not spans:
        return []
    cuts = [0.0] + [round(float(s[b] + s[a2]) / 2, 1)
                    for (_, b), (a2, _) in zip(spans[:-1], spans[1:], strict=True)]
    cuts.append(float(np.floor(s[-1] * 10) / 10))  # never past the route's end
    out = []
    for k, (a, _) in enumerate(spans):
        start, end = cuts[k], cuts[k + 1]
        lights = int(np.sum((route.stop_lines >= start) & (route.stop_lines < end)))
        out.append(Section(town, route_id, start, end,
                           TURN_NAMES.get(int(route.commands[a]), "straight"), lights))
    return out


def candidates(world: World, town: str) -> list[Section]:
    """Every one-junction section of ``town``'s fixed routes, in route order."""
    return [sec for r in world.routes(town) for sec in cut(town, r, world.route(town, r))]


def totals(sections: Iterable[Section]) -> dict[str, float]:
    """Length [m], junction turns (left or right) and stop lines of ``sections``."""
    secs = list(sections)
    return {"length_m": round(sum(s.length for s in secs), 1),
            "turns": sum(s.turn in ("left", "right") for s in secs),
            "lights": sum(s.lights for s in secs)}


def enough(sections: Iterable[Section], need: Enough = ENOUGH) -> bool:
    t = totals(sections)
    return t["length_m"] >= need.length_m and t["turns"] >= need.turns and \
        t["lights"] >= need.lights


def scores_by_section(episodes: Sequence[dict[str, Any]]) -> dict[tuple, list[float]]:
    """Driving scores of a selection run's episodes, by (town, route, start, end)."""
    out: dict[tuple, list[float]] = {}
    for e in episodes:
        key = (e["town"], int(e["route"]), float(e["span"][0]), float(e["span"][1]))
        out.setdefault(key, []).append(float(e["driving_score"]))
    return out


def judged(sections: Sequence[Section], scores: dict[tuple, list[float]],
           episodes_each: int) -> list[dict[str, Any]]:
    """One row per candidate: the section, its scores' minimum and mean, and whether the
    rule keeps it (all ``episodes_each`` episodes at :data:`PERFECT`)."""
    rows = []
    for sec in sections:
        got = scores.get((sec.town, sec.route, sec.start, sec.end), [])
        rows.append({**asdict(sec), "length_m": round(sec.length, 1), "episodes": len(got),
                     "min_ds": round(min(got), 2) if got else None,
                     "mean_ds": round(sum(got) / len(got), 2) if got else None,
                     "kept": len(got) == episodes_each and min(got) >= PERFECT})  # unrounded
    return rows


# ------------------------------------------------------------------ the selection run

REFERENCE = ("agent=tgcp", "codec=raw", "channel=ideal")  # the paper's reference: TGCP on
# raw frames over an ideal link, no delay (the run config's default delay)
RULE = (f"one-junction sections of the test towns' fixed routes (lane middle to lane middle) "
        f"where the reference agent scores {PERFECT:g} in every weather and repetition; the "
        f"kept sections of the first test towns, in order, that together reach "
        f"{ENOUGH.length_m:g} m, {ENOUGH.turns} junction turns and {ENOUGH.lights} "
        "traffic light")


def select(overrides: Sequence[str], runs: Any) -> dict[str, Any]:
    """Drive every candidate section of the test towns, town by town, with the reference
    agent (``overrides`` after :data:`REFERENCE`), until the kept ones are
    :func:`enough`; returns the ``eval`` preset: the kept sections, the weathers,
    repetitions and seed they were judged on, and ``selection`` (how).

    Each town's candidates are one ``tocd-bench run`` job in ``runs/<town>``, so a stopped
    selection goes on where it stopped.
    """
    from pathlib import Path

    from omegaconf import OmegaConf

    from tocd_bench.contract import registry
    from tocd_bench.jobs import hydra_app
    from tocd_bench.jobs.runner import drive_job
    from tocd_bench.report.results import read_records

    base = [*REFERENCE, *overrides]
    cfg = hydra_app.compose(base)
    world = registry.create("world", cfg.world)
    weathers = list(cfg.eval.weathers) if cfg.eval.weathers is not None else world.weathers()
    each = len(weathers) * int(cfg.eval.repetitions)
    rows: list[dict[str, Any]] = []
    kept: list[Section] = []
    towns: list[str] = []
    versions: dict[str, Any] = {}
    for town in world.towns("test"):
        secs = candidates(world, town)
        listed = ",".join("{" + ",".join(f"{k}:{v}" for k, v in s.config().items()) + "}"
                          for s in secs)
        folder = Path(runs) / town
        (done,) = hydra_app.launch(drive_job, [*base, f"eval.sections=[{listed}]",
                                               f"hydra.run.dir={folder}"], multirun=False)
        (record,) = read_records([Path(done)])
        if record.get("status") != "ok":
            raise RuntimeError(f"the selection run in {folder} failed: {record.get('error')}")
        versions = record["versions"]["plugins"]
        judged_rows = judged(secs, scores_by_section(record["episodes"]), each)
        rows += judged_rows
        kept += [s for s, r in zip(secs, judged_rows, strict=True) if r["kept"]]
        towns.append(town)
        if enough(kept):
            break
    return {
        "sections": [s.config() for s in kept],
        "weathers": weathers,
        "repetitions": int(cfg.eval.repetitions),
        "seed": int(cfg.eval.seed),
        "selection": {
            "command": " ".join(["tocd-bench", "select-sections", *overrides]),
            "rule": RULE,
            "enough": asdict(ENOUGH),
            "met": enough(kept),
            "reference": {kind: {"name": versions[kind]["name"],
                                 "version": versions[kind]["version"]}
                          for kind in ("world", "codec", "channel", "agent")},
            "delay": OmegaConf.to_container(cfg.delay),
            "towns": towns,
            "totals": totals(kept),
            "candidates": rows,
        },
    }
