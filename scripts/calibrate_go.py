"""Where a TGCP checkpoint's light head tells a green from a red while the car stands at
the line: the ``agent.go_stop_p`` of the green start, picked on on-policy data.

A car standing at a stop line sees the light from its own place, a state the expert's
driving holds mostly at a red. Each trained head puts the two colours at its own level
there (docs/learning, "The green start at the head's own level"), so a threshold set for the
approach (``agent.guard_stop_p``, 0.5) can hold a car through a whole green. The script
reads the head's ``light_stop`` on every slot of the datasets where the car stands (under
0.1 m/s) within ``agent.guard_margin`` of the line by the expert's ``light_distance``, splits
them by the expert's ``light_stop``, prints both distributions, and the threshold that
misclassifies the fewest slots of the two kinds, each kind weighted equally (the midpoint
between the two nearest readings of a clean split). Use datasets the head was not trained
on: the checkpoint driving (``collect.dagger.driver``) the training towns with new seeds.
``--write`` stores the threshold (to 0.01) in the checkpoint's meta, where the agent reads it
when ``agent.go_stop_p`` is null, and the calibration (value, command, each set's hash and
counts) in its recipe and the recipe file beside it (``recipe.json`` of a run, or the
``.json`` of an installed checkpoint); the recipe's last stage (scripts/train_tgcp.sh).

    .venv/bin/python scripts/calibrate_go.py runs/x_tgcp_heads/model.pt data/x_calib_12 ...
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tocd_bench_plugins.agents._tgcp_model import TgcpNet, TgcpNetConfig
from tocd_bench_plugins.agents.tgcp import TgcpConfig, TgcpTraining, standing_at_line

from tocd_bench import checkpoint
from tocd_bench.dataset import Dataset, open_datasets
from tocd_bench.results import atomic_write

AT_LINE = TgcpConfig().guard_margin  # [m] the green start's "at the line"


def at_line_readings(net: TgcpNet, folders: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The head's ``light_stop`` on the standing-at-the-line slots of ``folders``, and the
    expert's (bool: it stops), each ``[N]``."""
    ds = open_datasets(folders)
    facts = ds.read_facts(["speed"], ["light_distance", "light_stop"])
    keep = standing_at_line(facts["light_distance"], facts["speed"], AT_LINE)
    ends = np.cumsum([s["slots"] for s in ds.shards])
    selection = [np.flatnonzero(keep[end - s["slots"]:end])
                 for s, end in zip(ds.shards, ends, strict=True)]
    col = list(net.cfg.affordances).index("light_stop")
    expert_col = ds.affordances.index("light_stop")
    prep = TgcpTraining(TgcpConfig(net=replace(net.cfg, affordances=(), affordance_heads=())))
    head, stops = [], []
    with torch.no_grad():
        for batch in ds.batches(128, selection=selection):
            t = prep.targets(batch)
            head.append(net.facts(t["image"], t["speed"], t["command"], t["target_point"])
                        [:, col].numpy())
            stops.append(np.asarray(batch["affordances"])[:, expert_col] > 0.5)
    return np.concatenate(head), np.concatenate(stops)


def balanced_threshold(go: np.ndarray, stop: np.ndarray) -> tuple[float, float, float]:
    """The threshold ``p`` (a go at or below it) with the lowest mean of the two error
    rates, and those rates (go slots read as stop, stop slots read as go)."""
    cuts = np.unique(np.concatenate([go, stop]))
    mids = np.concatenate([[cuts[0] - 1e-3], (cuts[:-1] + cuts[1:]) / 2, [cuts[-1] + 1e-3]])
    go_err = (go[None] > mids[:, None]).mean(1)
    stop_err = (stop[None] <= mids[:, None]).mean(1)
    best = int(np.argmin(go_err + stop_err))
    return float(mids[best]), float(go_err[best]), float(stop_err[best])


def write_calibration(path: str, go_stop_p: float, folders: list[str], command: str) -> None:
    """``go_stop_p`` into the checkpoint at ``path`` (meta) and the calibration into its
    recipe and the recipe file beside it, if there is one."""
    calibration = {"go_stop_p": go_stop_p, "command": command,
                   "data": {f: Dataset(f, verify=False).summary() for f in folders}}
    checkpoint.amend(path, "agent", "tgcp", {"go_stop_p": go_stop_p},
                     {"calibration": calibration})
    for beside in (Path(path).parent / "recipe.json", Path(path).with_suffix(".json")):
        if beside.is_file():
            recipe = json.loads(beside.read_text())
            recipe["calibration"] = calibration
            atomic_write(beside, (json.dumps(recipe, indent=1, default=str) + "\n").encode())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a TGCP model.pt with a light_stop head")
    parser.add_argument("data", nargs="+", help="dataset folders (on-policy, held out)")
    parser.add_argument("--write", action="store_true",
                        help="store the threshold in the checkpoint (agent.go_stop_p: null "
                             "reads it) and the calibration in its recipe")
    args = parser.parse_args()
    torch.set_num_threads(2)
    try:
        net = checkpoint.load_model(args.checkpoint, "agent", "tgcp",
                                    lambda meta: TgcpNet(TgcpNetConfig(**meta["net"]))).eval()
    except checkpoint.CheckpointError as exc:
        raise SystemExit(str(exc)) from None
    if "light_stop" not in net.cfg.affordances:
        raise SystemExit(f"{args.checkpoint} has no light_stop head: train one first "
                         "(scripts/train_tgcp.sh, stage 5)")
    head, stops = at_line_readings(net, args.data)
    go, stop = head[~stops], head[stops]
    if not len(go) or not len(stop):
        raise SystemExit(f"{len(go)} go and {len(stop)} stop slots at the line: collect more "
                         "on-policy episodes")
    for name, x in (("go (green)", go), ("stop (red)", stop)):
        p = np.percentile(x, [10, 50, 90])
        print(f"{name:11s} {len(x):6d} slots at the line: light_stop 10/50/90 % "
              f"{p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f}")
    p, go_err, stop_err = balanced_threshold(go, stop)
    print(f"agent.go_stop_p={p:.2f}  (greens read as stop {go_err:.1%}, reds read as go "
          f"{stop_err:.1%}; at guard_stop_p {TgcpConfig().guard_stop_p}: "
          f"{(go > TgcpConfig().guard_stop_p).mean():.1%} and "
          f"{(stop <= TgcpConfig().guard_stop_p).mean():.1%})")
    if args.write:
        command = " ".join(["python scripts/calibrate_go.py", *sys.argv[1:]])
        write_calibration(args.checkpoint, round(p, 2), args.data, command)
        print(f"wrote go_stop_p={round(p, 2):.2f} into {args.checkpoint}")


if __name__ == "__main__":
    main()
