"""Can a TGCP checkpoint tell whether the expert stops for the route's next light, by distance?

For each checkpoint: a linear probe (logistic regression, L2 1e-3, LBFGS) on the frozen joint
features (trajectory feature and current control feature) is fitted on every ``--stride``-th
slot of the training set and scored on every slot of the validation set (the held-out test
towns). The target is the expert's ``light_stop`` scene fact, on the slots whose
``light_distance`` (front bumper to the stop line) is below 45 m. A checkpoint with an
affordance head (``agent.net.affordances`` naming ``light_stop``) has its own output scored
too, with the share of the slots where the expert goes on that the head says stop (above
``agent.guard_stop_p``, where the light guard brakes): near the line, a stall the guard
would cause at a green. Prints both per distance bin. Needs datasets collected with the
scene facts (``bash scripts/collect_expert_data.sh``).

    .venv/bin/python scripts/probe_light.py plugins/agents/checkpoints/tgcp.pt runs/x/model.pt
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch
from scipy.stats import rankdata
from tocd_bench_plugins.agents._tgcp_model import TgcpNet, TgcpNetConfig
from tocd_bench_plugins.agents.tgcp import TgcpConfig, TgcpTraining

from tocd_bench import checkpoint
from tocd_bench.dataset import Dataset

BINS = ((0, 5), (5, 10), (10, 20), (20, 30), (30, 45))  # [m] to the stop line
STOP_P = TgcpConfig().guard_stop_p  # the light guard brakes above it
NEAR = 45.0  # [m] slots with a light closer than this (the expert's horizon is 50 m)


def auc(score: np.ndarray, label: np.ndarray) -> float:
    """ROC AUC of ``score`` for the boolean ``label`` (Mann-Whitney, ties averaged)."""
    pos, neg = int(label.sum()), int((~label).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[label].sum() - pos * (pos + 1) / 2) / (pos * neg))


def read(net: TgcpNet, ds: Dataset, stride: int) -> dict[str, np.ndarray]:
    """Features ``[N, 2 feature_dim]``, head output (or empty), distance [m] and label."""
    prep = TgcpTraining(TgcpConfig(net=replace(net.cfg, affordances=(), affordance_heads=())))
    names = ds.affordances
    if "light_stop" not in names or "light_distance" not in names:
        raise SystemExit(f"{ds.folder} has no light scene facts: collect it again "
                         "(bash scripts/collect_expert_data.sh)")
    head_col = (list(net.cfg.affordances).index("light_stop")
                if "light_stop" in net.cfg.affordances else None)
    selection = [np.arange(0, s["slots"], stride) for s in ds.shards]
    feats, head, facts = [], [], []
    with torch.no_grad():
        for batch in ds.batches(128, selection=selection):
            t = prep.targets(batch)
            out = net(t["image"], t["speed"], t["command"], t["target_point"])
            feats.append(torch.cat([out["traj_feature"], out["ctrl_features"][:, 0]], 1).numpy())
            if head_col is not None:
                head.append(out["affordances"][:, head_col].numpy())
            facts.append(batch["affordances"])
    f = np.concatenate(facts)
    return {"x": np.concatenate(feats), "head": np.concatenate(head) if head else np.empty(0),
            "distance": f[:, names.index("light_distance")],
            "stop": f[:, names.index("light_stop")] > 0.5}


def fit_probe(x: np.ndarray, y: np.ndarray):
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.from_numpy((x - mu) / sd).float(), torch.from_numpy(y).float()
    torch.manual_seed(0)
    lin = torch.nn.Linear(x.shape[1], 1)
    opt = torch.optim.LBFGS(lin.parameters(), max_iter=500)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = (torch.nn.functional.binary_cross_entropy_with_logits(lin(xt)[:, 0], yt)
                + 1e-3 * lin.weight.pow(2).sum())
        loss.backward()
        return loss

    opt.step(closure)
    return lambda z: lin(torch.from_numpy((z - mu) / sd).float())[:, 0].detach().numpy()


def bin_rows(test: dict[str, np.ndarray], score: np.ndarray) -> list[tuple]:
    """Per distance bin of :data:`BINS`, over ``test`` (as :func:`read` returns) and the
    probe's ``score`` per slot: (lo, hi [m], slots, share where the expert stops, probe AUC,
    head AUC, share of the slots where the expert goes that the head says stop); NaN where a
    bin lacks what a figure needs (no head, no go slot, one class)."""
    rows = []
    for lo, hi in BINS:
        m = (test["distance"] >= lo) & (test["distance"] < hi)
        go = m & ~test["stop"]
        head_auc = auc(test["head"][m], test["stop"][m]) if test["head"].size else float("nan")
        false_stop = (float(np.mean(test["head"][go] > STOP_P))
                      if test["head"].size and go.any() else float("nan"))
        share = float(test["stop"][m].mean()) if m.any() else float("nan")
        rows.append((lo, hi, int(m.sum()), share, auc(score[m], test["stop"][m]), head_auc,
                     false_stop))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--train", default="data/train")
    ap.add_argument("--val", default="data/val")
    ap.add_argument("--stride", type=int, default=16, help="every n-th training slot")
    args = ap.parse_args()
    torch.set_num_threads(2)
    try:
        nets = {path: checkpoint.load_model(
            path, "agent", "tgcp", lambda meta: TgcpNet(TgcpNetConfig(**meta["net"]))).eval()
            for path in args.checkpoints}
    except checkpoint.CheckpointError as exc:
        raise SystemExit(str(exc)) from None
    train, val = Dataset(args.train), Dataset(args.val)
    for path, net in nets.items():
        fit, test = read(net, train, args.stride), read(net, val, 1)
        near = fit["distance"] < NEAR
        score = fit_probe(fit["x"][near], fit["stop"][near])(test["x"])
        print(f"{path}: probe fitted on {near.sum()} slots, tested on "
              f"{(test['distance'] < NEAR).sum()}")
        print("  distance  slots  stop share  probe AUC  head AUC  head stops at a go")
        for lo, hi, n, share, probe_auc, head_auc, false_stop in bin_rows(test, score):
            print(f"  {lo:2d}-{hi:2d} m  {n:5d}  {share:10.2f}  {probe_auc:9.3f}  {head_auc:8.3f}"
                  f"  {false_stop:18.2f}")


if __name__ == "__main__":
    main()
