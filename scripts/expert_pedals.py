"""How the expert uses its pedals: throttle and brake shares in a dataset, by scene.

The control branch of TGCP fits the expert's pedal (one Beta over acceleration = throttle -
brake). This prints, for the slots where the car rolls (speed above ``--rolling``), the
share of each throttle and brake level, then the same while rolling towards a light the
expert stops for (by distance of the stop line) and behind a moving vehicle (by gap),
with the share of slots that brake, throttle or coast and the mean brake. Needs a dataset
collected with the scene facts (``bash scripts/collect_expert_data.sh``).

    .venv/bin/python scripts/expert_pedals.py data/train --every 5
"""

from __future__ import annotations

import argparse

import numpy as np

from tocd_bench.dataset import Dataset, DatasetError

FIELDS = ("speed", "action")
FACTS = ("light_distance", "light_stop", "lead_gap")
LEVELS = (0.0, 1e-6, 0.2, 0.4, 0.6, 0.79, 0.81, 0.99, 1.01)  # pedal histogram edges
LEVEL_NAMES = ("0", "(0, 0.2)", "[0.2, 0.4)", "[0.4, 0.6)", "[0.6, 0.79)", "0.8", "[0.81, 0.99)",
               "1")
BANDS = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0))  # [m] stop line or gap distance bands


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--every", type=int, default=1, help="read every n-th shard")
    parser.add_argument("--rolling", type=float, default=1.0, help="[m/s] 'rolling' speed")
    args = parser.parse_args()
    try:
        fields = Dataset(args.dataset).read_facts(FIELDS, FACTS, args.every)
    except DatasetError as exc:
        raise SystemExit(str(exc)) from None
    throttle, brake = fields["action"][:, 1], fields["action"][:, 2]
    rolling = fields["speed"] > args.rolling
    print(f"{len(throttle)} slots, {int(rolling.sum())} rolling (> {args.rolling:g} m/s)")
    print(f"{'level':<14} {'throttle':>9} {'brake':>9}")
    hist_t = np.histogram(throttle[rolling], bins=LEVELS)[0] / rolling.sum()
    hist_b = np.histogram(brake[rolling], bins=LEVELS)[0] / rolling.sum()
    for label, t, b in zip(LEVEL_NAMES, hist_t, hist_b, strict=True):
        print(f"{label:<14} {t:>9.3f} {b:>9.3f}")
    print(f"\n{'rolling towards':<32} {'n':>6} {'brakes':>7} {'throttles':>9} {'coasts':>7} "
          f"{'mean brake':>10}")
    for name, dist, cond in (("a red light, stop line", fields["light_distance"],
                              fields["light_stop"] > 0.5),
                             ("a vehicle, gap", fields["lead_gap"], np.ones_like(rolling))):
        for lo, hi in BANDS:
            sel = rolling & cond & (dist >= lo) & (dist < hi)
            if not sel.any():
                continue
            b, t = brake[sel], throttle[sel]
            print(f"{f'{name} {lo:g}-{hi:g} m':<32} {int(sel.sum()):>6} {np.mean(b > 0):>7.3f} "
                  f"{np.mean(t > 0):>9.3f} {np.mean((b == 0) & (t == 0)):>7.3f} "
                  f"{b.mean():>10.3f}")


if __name__ == "__main__":
    main()
