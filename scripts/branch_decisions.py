"""Which TGCP branch stops for a red light: its decisions on the expert's own slots, offline.

Runs a checkpoint on every slot of a dataset (expert states, no closed loop) and applies the
agent's own controller and fusion (``TgcpAgent``, default ``lambda_c``, the PI integral at
zero each slot) to its outputs: whether the trajectory branch, the control branch and the
fused command throttle or brake. Prints, for standing slots (waiting at a red light within
8 m, driving off), how often each goes, and the longest run of fused "go" slots in each red
wait; for rolling slots near a red light where the expert brakes, how often each brakes.

    .venv/bin/python scripts/branch_decisions.py data/val [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch
from tocd_bench_plugins.agents._tgcp_model import TgcpNet, TgcpNetConfig, beta_to_action
from tocd_bench_plugins.agents.tgcp import (
    SHIPPED,
    TgcpAgent,
    TgcpConfig,
    TgcpTraining,
    control_command,
)

from tocd_bench import checkpoint
from tocd_bench.dataset import Dataset

NEAR = 8.0  # [m] a light "at" the car


def decisions(net: TgcpNet, ds: Dataset, agent: TgcpAgent) -> dict[str, np.ndarray]:
    """Per slot: measured speed, the branches' and the fused decisions, the scene facts.
    The agent's own controller and fusion decide, each slot from a zero PI integral."""
    prep = TgcpTraining(TgcpConfig(net=replace(net.cfg, affordances=(),
                                                 affordance_inputs=False)))
    cols: dict[str, list] = {}
    with torch.no_grad():
        for batch in ds.batches(128):
            t = prep.targets(batch)
            out = net(t["image"], t["speed"], t["command"], t["target_point"])
            ctrl = beta_to_action(out["alpha"][:, 0], out["beta"][:, 0]).numpy()
            for wp, speed, (steer, accel) in zip(out["waypoints"].numpy(), batch["speed"],
                                                  ctrl, strict=True):
                agent._integral = 0.0
                traj = agent._trajectory_command(wp, float(speed))
                control = control_command(float(steer), float(accel))
                fused = agent.fuse(traj, control)
                cols.setdefault("traj_go", []).append(traj.brake == 0.0)
                cols.setdefault("ctrl_throttle", []).append(control.throttle > 0.0)
                cols.setdefault("ctrl_brake", []).append(control.brake > 0.0)
                cols.setdefault("fused_go", []).append(fused.throttle > 0.0)
            facts = batch["affordances"]
            for key, value in (
                    ("speed", batch["speed"]), ("expert_brake", batch["action"][:, 2]),
                    ("staying", TgcpTraining.staying(batch)),
                    *((n, facts[:, ds.affordances.index(n)])
                      for n in ("light_distance", "light_stop"))):
                cols.setdefault(key, []).append(np.asarray(value))
    return {k: np.concatenate(v) if isinstance(v[0], np.ndarray) else np.array(v)
            for k, v in cols.items()}


def longest_runs(mask: np.ndarray, within: np.ndarray) -> np.ndarray:
    """For each contiguous run of ``within`` slots, its longest run of ``mask`` slots."""
    idx = np.flatnonzero(within)
    out = []
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []:
        best = cur = 0
        for v in mask[run]:
            cur = cur + 1 if v else 0
            best = max(best, cur)
        out.append(best)
    return np.array(out, int)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--checkpoint", default=str(SHIPPED))
    args = ap.parse_args()
    torch.set_num_threads(2)
    strides: dict[str, int] = {}

    def build(meta: dict) -> TgcpNet:
        strides["waypoint_stride"] = int(meta["waypoint_stride"])
        return TgcpNet(TgcpNetConfig(**meta["net"]))

    try:
        net = checkpoint.load_model(args.checkpoint, "agent", "tgcp", build).eval()
    except checkpoint.CheckpointError as exc:
        raise SystemExit(str(exc)) from None
    ds = Dataset(args.dataset)
    if not {"light_distance", "light_stop"} <= set(ds.affordances):
        raise SystemExit(f"{args.dataset} has no light scene facts: collect it again "
                         "(bash scripts/collect_expert_data.sh)")
    agent = TgcpAgent(TgcpConfig(checkpoint=args.checkpoint))
    agent._meta = dict(strides)  # what _load would set; the network runs batched here
    d = decisions(net, ds, agent)
    red, dist = d["light_stop"] > 0.5, d["light_distance"]
    standing = d["speed"] < 0.2
    print(f"{args.checkpoint} on {len(d['speed'])} slots of {args.dataset}")
    wait = d["staying"] & red & (dist < NEAR)
    for name, sel in (("standing, waiting at a red light", wait),
                      ("standing, driving off at a light not red",
                       standing & ~d["staying"] & ~red & (dist < NEAR)),
                      ("standing, driving off elsewhere",
                       standing & ~d["staying"] & ~(~red & (dist < NEAR)))):
        print(f"  {name:<42} {int(sel.sum()):6d} slots: trajectory goes "
              f"{d['traj_go'][sel].mean():.3f}, control throttles "
              f"{d['ctrl_throttle'][sel].mean():.3f}, fused goes {d['fused_go'][sel].mean():.3f}")
    runs = longest_runs(d["fused_go"], wait)
    print(f"  {len(runs)} red waits; {int((runs > 0).sum())} with a fused go; longest go runs "
          f"[slots]: {sorted(runs.tolist(), reverse=True)[:8]}")
    rolling = d["speed"] > 1.0
    for lo, hi in ((0, 10), (10, 20), (20, 30)):
        sel = rolling & red & (dist >= lo) & (dist < hi) & (d["expert_brake"] > 0)
        print(f"  rolling to a red light {lo:2d}-{hi:2d} m, the expert brakes: {int(sel.sum()):5d} "
              f"slots: trajectory brakes {(~d['traj_go'][sel]).mean():.3f}, control brakes "
              f"{d['ctrl_brake'][sel].mean():.3f}, fused brakes {(~d['fused_go'][sel]).mean():.3f}")


if __name__ == "__main__":
    main()
