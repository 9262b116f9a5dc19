"""Where a driving record loses its score: each infraction kind by the place it happened.

A route's driving score is its route completion times the product of its infractions'
penalty factors, so each kind's share can be read off the record: recompute every route's
score with the penalties of that kind (at that place) set to 1. Places are read from the
``pymunk_town`` map: ``bend`` inside the junction of a node where two roads meet (no
lights), ``intersection`` inside one of three or more roads, ``lane`` elsewhere; inside
means within the node's junction radius + 2 m. The last row sets route completion to 100 %
(the blocked and timed-out routes finished).

    .venv/bin/python scripts/tools/infraction_places.py runs/base_full/record.json
"""

from __future__ import annotations

import argparse
import collections
from typing import Any

import numpy as np
from tocd_bench_plugins.worlds.pymunk_town.towns import get_town

from tocd_bench.report.results import RecordError, read_drive_record

MARGIN = 2.0  # [m] beyond the junction radius that still counts as inside


def place(town: str, position: list[float]) -> str:
    """``bend``, ``intersection`` or ``lane`` for a world position [m] in ``town``."""
    t = get_town(town)
    inside = np.flatnonzero(np.linalg.norm(t.nodes - np.asarray(position), axis=1)
                            < t.radius + MARGIN)
    if not len(inside):
        return "lane"
    return "bend" if t.degree[inside[0]] == 2 else "intersection"


def score_without(episodes: list[dict[str, Any]], drop: tuple[str, str] | None,
                  complete: bool = False) -> float:
    """Mean driving score with the penalties of ``drop`` = (kind, place) removed."""
    scores = []
    for e in episodes:
        factor = np.prod([i["penalty"] for i in e["infraction_list"]
                          if drop is None or (i["kind"], i["place"]) != drop])
        scores.append((100.0 if complete else e["route_completion"]) * factor)
    return float(np.mean(scores))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("record", help="record.json of a `tocd-bench run` on pymunk_town")
    args = parser.parse_args()
    try:
        episodes = read_drive_record(args.record)["episodes"]
    except RecordError as exc:
        raise SystemExit(f"error: {exc}") from None
    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    for e in episodes:
        for i in e["infraction_list"]:
            i["place"] = place(e["town"], i["position"])
            counts[i["kind"], i["place"]] += 1
    base = score_without(episodes, None)
    print(f"{len(episodes)} episodes, DS {base:.1f}")
    print(f"{'infraction':<22} {'place':<13} {'count':>5} {'DS gained':>9}")
    rows = [(score_without(episodes, key) - base, key) for key in counts]
    for gain, (kind, where) in sorted(rows, reverse=True):
        print(f"{kind:<22} {where:<13} {counts[kind, where]:>5} {gain:>+9.2f}")
    incomplete = sum(e["route_completion"] < 100.0 for e in episodes)
    print(f"{'route completion':<22} {'':<13} {incomplete:>5} "
          f"{score_without(episodes, None, complete=True) - base:>+9.2f}")


if __name__ == "__main__":
    main()
