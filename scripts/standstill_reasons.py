"""Why the expert stands: a dataset's standing slots, split by the scene facts in view.

TGCP's training thins the slots where the car stands and the expert plans to stay
(``TgcpTraining.staying``) to ``agent.standstill_keep``. This prints how many there are, and
for them and for the standing slots where the expert plans to drive off, the shares with a
light it stops for (``light_stop``) within ``--near`` metres of the stop line, farther, and
with a vehicle within ``--near`` metres (``lead_gap``); then the light distances of both
kinds at a red light. Needs a dataset collected with the scene facts
(``bash scripts/collect_expert_data.sh``).

    .venv/bin/python scripts/standstill_reasons.py data/train
"""

from __future__ import annotations

import argparse

import numpy as np
from tocd_bench_plugins.agents.tgcp import TgcpTraining

from tocd_bench.dataset import Dataset, DatasetError

FIELDS = ("speed", "waypoints")
FACTS = ("light_distance", "light_stop", "lead_gap")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--near", type=float, default=8.0, help="[m] 'in view' distance")
    args = parser.parse_args()
    try:
        fields = Dataset(args.dataset).read_facts(FIELDS, FACTS)
    except DatasetError as exc:
        raise SystemExit(str(exc)) from None
    standing = fields["speed"] < 0.2
    staying = TgcpTraining.staying(fields)
    leaving = standing & ~staying
    red = fields["light_stop"] > 0.5
    light_near = fields["light_distance"] < args.near
    lead_near = fields["lead_gap"] < args.near
    print(f"{len(staying)} slots: standing {standing.mean():.3f}, staying {staying.mean():.3f}, "
          f"standing and driving off {leaving.mean():.3f}")
    for name, sel in (("staying", staying), ("driving off", leaving)):
        share = {
            f"red light within {args.near:g} m": red & light_near,
            "red light farther": red & ~light_near,
            f"vehicle within {args.near:g} m": lead_near,
            "red light or vehicle": red | lead_near,
            f"neither (a light within {args.near:g} m, not red)": ~red & ~lead_near & light_near,
            "neither (no light near)": ~red & ~lead_near & ~light_near,
        }
        print(f"\n{name}: {int(sel.sum())} slots")
        for label, mask in share.items():
            print(f"  {label:<42} {np.mean(mask[sel]):.3f}")
    print()
    for name, sel in (("staying", staying), ("driving off", leaving)):
        sel = sel & red & light_near
        q = np.percentile(fields["light_distance"][sel], [5, 50, 95]) if sel.any() else [np.nan] * 3
        print(f"{name} at a red light within {args.near:g} m: {int(sel.sum())} slots, "
              f"stop line at {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} m (5 / 50 / 95 %)")


if __name__ == "__main__":
    main()
