"""Driving score of one run against another, paired by episode.

Two runs of the same protocol drive the same episodes (town, route, weather, repetition,
hence the same seed), so their difference per episode removes the spread between episodes:
for agents that drive alike the paired interval is much narrower than the two runs' own.
Prints both means, the mean of B - A with its 95 % interval (Student t), how many
episodes end alike (the same slots and score), and the infraction counts side by side.
Episodes in only one run are left out and counted.

    .venv/bin/python scripts/tools/paired_ds.py runs/base_full/record.json runs/other/record.json
"""

from __future__ import annotations

import argparse
from typing import Any

from tocd_bench.report.results import RecordError, mean_ci95, read_drive_record

KEY = ("town", "route", "weather", "repetition")


def by_episode(path: str) -> dict[tuple[Any, ...], dict[str, Any]]:
    """The driving episodes of the record at ``path``, by their identity."""
    try:
        episodes = read_drive_record(path)["episodes"]
    except RecordError as exc:
        raise SystemExit(f"error: {exc}") from None
    return {tuple(e[k] for k in KEY): e for e in episodes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="record.json of the baseline run")
    parser.add_argument("b", help="record.json of the run compared with it")
    args = parser.parse_args()
    a, b = by_episode(args.a), by_episode(args.b)
    shared = sorted(set(a) & set(b))
    if not shared:
        raise SystemExit("error: the two runs share no episode: compare runs of one protocol")
    diff = [b[k]["driving_score"] - a[k]["driving_score"] for k in shared]
    same = sum(a[k]["slots"] == b[k]["slots"] and d == 0.0
               for k, d in zip(shared, diff, strict=True))
    for name, run in (("A", a), ("B", b)):
        mean, ci = mean_ci95([run[k]["driving_score"] for k in shared])
        print(f"{name}: DS {mean:.1f} ± {ci:.1f}")
    mean, ci = mean_ci95(diff)
    print(f"B - A: {mean:+.1f} ± {ci:.1f} over {len(shared)} episodes ({same} with the same "
          f"slots and score; {len(set(a) ^ set(b))} in one run only)")
    kinds = sorted({k for run in (a, b) for e in run.values() for k in e["infractions"]})
    for kind in kinds:
        na, nb = (sum(run[k]["infractions"].get(kind, 0) for k in shared) for run in (a, b))
        if na or nb:
            print(f"  {kind}: {na} -> {nb}")


if __name__ == "__main__":
    main()
