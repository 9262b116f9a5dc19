"""Which TGCP branch stops for a red light: its decisions on the expert's own slots, offline.

Runs a checkpoint on every slot of a dataset (expert states, no closed loop) and applies the
agent's rules to its outputs: the trajectory branch goes when the waypoints' speed is at
least ``brake_speed`` and the car is not ``brake_ratio`` times faster; the control branch
throttles when its Beta mean's acceleration is positive and brakes below -0.05; the fused
command (``lambda_c``, off a turn, the PI integral at zero) goes when its throttle beats its
brake. Prints, for standing slots (waiting at a red light within 8 m, driving off), how often
each goes, and the longest run of fused "go" slots in each red wait; for rolling slots near
a red light where the expert brakes, how often each brakes.

    .venv/bin/python scripts/branch_decisions.py data/val [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch
from tocd_bench_plugins.agents._tgcp_model import TgcpNet, TgcpNetConfig, beta_to_action
from tocd_bench_plugins.agents.tgcp import SHIPPED, TgcpConfig, TgcpTraining

from tocd_bench import checkpoint
from tocd_bench.dataset import Dataset

NEAR = 8.0  # [m] a light "at" the car


def decisions(net: TgcpNet, ds: Dataset, cfg: TgcpConfig) -> dict[str, np.ndarray]:
    """Per slot: measured speed, the branches' and the fused decisions, the scene facts."""
    prep = TgcpTraining(TgcpConfig(net=replace(net.cfg, affordances=())))
    dt = cfg.waypoint_stride * cfg.slot  # [s] between waypoints
    cols: dict[str, list[np.ndarray]] = {}
    with torch.no_grad():
        for batch in ds.batches(128):
            t = prep.targets(batch)
            out = net(t["image"], t["speed"], t["command"], t["target_point"])
            wp = out["waypoints"].numpy()
            path = np.concatenate([np.zeros((len(wp), 1, 2)), wp], 1)
            accel = beta_to_action(out["alpha"][:, 0], out["beta"][:, 0]).numpy()[:, 1]
            facts = batch["affordances"]
            for key, value in (
                    ("speed", batch["speed"]),
                    ("desired", np.linalg.norm(np.diff(path, axis=1), axis=2).mean(1) / dt),
                    ("accel", accel), ("expert_brake", batch["action"][:, 2]),
                    ("staying", TgcpTraining.staying(batch)),
                    *((n, facts[:, ds.affordances.index(n)])
                      for n in ("light_distance", "light_stop"))):
                cols.setdefault(key, []).append(np.asarray(value))
    d = {k: np.concatenate(v) for k, v in cols.items()}
    speed, desired, accel = d["speed"], d["desired"], d["accel"]
    d["traj_go"] = (desired >= cfg.brake_speed) & (speed <= cfg.brake_ratio * desired)
    traj_throttle = np.where(d["traj_go"], np.clip(cfg.speed_kp * (desired - speed), 0.0,
                                                   cfg.max_throttle), 0.0)
    ctrl_brake = np.where(accel < -0.05, -accel, 0.0)
    lam = cfg.lambda_c
    throttle = lam * np.maximum(accel, 0.0) + (1 - lam) * traj_throttle
    brake = lam * ctrl_brake + (1 - lam) * (~d["traj_go"])
    d["fused_go"] = throttle > brake
    d["ctrl_brake"] = accel < -0.05
    return d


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
    d = decisions(net, ds, TgcpConfig(**strides))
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
              f"{(d['accel'][sel] > 0).mean():.3f}, fused goes {d['fused_go'][sel].mean():.3f}")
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
