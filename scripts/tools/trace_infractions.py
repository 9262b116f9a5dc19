"""Replay the episodes of a driving record that had an infraction, and show what led to each.

Each episode with an infraction of ``--kind`` is driven again with the record's config and
seed, so the replay is the recorded episode (the script checks that it ends with the same
infractions). The privileged expert computes its own action on every observation beside the
agent's. At 30, 10 and 0 slots before each infraction it prints the ego speed [m/s] and
navigation command, the agent's pedals, the expert's pedals and the reason of its plan and,
for collisions, where the other actor is relative to the ego (x forward, y right [m]), its
speed [m/s] and relative heading [deg]. Vehicle collisions are then counted as: slow into a
stopped lead car, into a lead car at speed, or crossing / from the side. The agent sees what
it sees in the loop: the privileged world state goes to the expert only.

    .venv/bin/python scripts/tools/trace_infractions.py runs/eval_tgcp_final/record.json \
        --kind collision_vehicle --episodes 8 [--part 0 --parts 2]
    .venv/bin/python scripts/tools/trace_infractions.py RECORD --kind blocked \
        --lags 1100,700,300,0 agent.lambda_c=0.7

Overrides after the options are added to the record's, to replay a record made before a
default changed or to see what a change does to the same episodes.

``--part i --parts n`` replays every n-th episode from the i-th, to split the work over
processes.
"""

from __future__ import annotations

import argparse
import collections
from dataclasses import replace
from typing import Any

import numpy as np
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from tocd_bench.config import schema
from tocd_bench.contract import Agent, EdgeObservation, registry
from tocd_bench.jobs.runner import closed_loop
from tocd_bench.report.results import RecordError, read_drive_record

LAGS = "30,10,0"  # [slots] before the infraction


def _lags(text: str) -> list[int]:
    try:
        return [int(lag) for lag in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give slots as integers, e.g. 30,10,0") \
            from None


def _config(record: dict[str, Any], extra: list[str]) -> Any:
    overrides = [o for o in record["overrides"]
                 if not o.startswith(("hydra.", "hydra/", "eval.workers", "progress"))]
    overrides += extra
    registry.discover()  # the plugins' config groups, which the composition needs
    schema.store()
    with initialize_config_module("tocd_bench.config", version_base=None):
        return compose("run", overrides=[*overrides, "progress=false"])


def _relative(ego: Any, other: Any) -> tuple[float, float, float, float]:
    """Other actor in the ego frame: x forward, y right [m], speed [m/s], heading [deg]."""
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    d = other.position - ego.position
    heading = (other.heading - ego.heading + np.pi) % (2 * np.pi) - np.pi
    return (float(d[0] * c + d[1] * s), float(d[0] * s - d[1] * c),
            float(np.linalg.norm(other.velocity)), float(np.degrees(heading)))


def _category(speed: float, rel: tuple[float, float, float, float]) -> str:
    x, y, other_speed, heading = rel
    if x > 0 and abs(y) < 1.5 and abs(heading) < 30:
        return "slow into a stopped lead car" if speed < 2.5 and other_speed < 0.5 \
            else "into a lead car at speed"
    return "crossing or from the side"


class _Beside(Agent):
    """The recorded agent, with the expert acting beside it on the privileged state (which
    the agent itself is not shown); keeps the slots in ``wanted``."""

    def __init__(self, agent: Agent, expert: Agent, history: dict[int, tuple[Any, ...]],
                 wanted: set[int]) -> None:
        super().__init__(agent.cfg)
        self.agent, self.expert, self.history, self.wanted = agent, expert, history, wanted
        self.consumes = frozenset(agent.consumes | {"privileged"})

    def bind_world(self, world: Any) -> None:
        self.agent.bind_world(world)
        self.expert.bind_world(world)

    def reset(self, route: Any) -> None:
        self.agent.reset(route)
        self.expert.reset(route)

    def act(self, obs: EdgeObservation) -> Any:
        seen = obs if self.agent.reads_privileged else replace(obs, privileged=None)
        action = self.agent.act(seen)
        reference = self.expert.act(obs)  # every slot: the expert's plan carries state
        if obs.now in self.wanted:
            self.history[obs.now] = (obs, action, reference, self.expert.last_plan)
        return action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("record", help="record.json of a `tocd-bench run`")
    parser.add_argument("--kind", default="collision_vehicle",
                        help="infraction kind: collision_vehicle, red_light, ...")
    parser.add_argument("--episodes", type=int, default=8, help="at most this many")
    parser.add_argument("--lags", type=_lags, default=LAGS,
                        help="slots before each infraction to print, comma-separated")
    parser.add_argument("overrides", nargs="*", help="added to the record's overrides")
    parser.add_argument("--part", type=int, default=0)
    parser.add_argument("--parts", type=int, default=1)
    args = parser.parse_intermixed_args()

    try:
        record = read_drive_record(args.record)
    except RecordError as exc:
        raise SystemExit(f"error: {exc}") from None
    cfg = _config(record, args.overrides)
    registry.discover(list(cfg.plugins.paths))
    built = {kind: registry.create(kind, cfg[kind]) for kind in registry.KINDS}
    expert = registry.create("agent", OmegaConf.create({"name": "expert"}))
    history: dict[int, tuple[Any, ...]] = {}
    wanted: set[int] = set()  # slots to print; only theirs are kept, frames are large
    built["agent"] = _Beside(built["agent"], expert, history, wanted)
    loop = closed_loop(cfg, built)
    chosen = [e for e in record["episodes"] if e["infractions"].get(args.kind, 0) > 0]
    chosen = chosen[args.part::args.parts][:args.episodes]
    categories: collections.Counter[str] = collections.Counter()
    for ep in chosen:
        history.clear()
        wanted = {i["slot"] - lag for i in ep["infraction_list"] if i["kind"] == args.kind
                  for lag in args.lags}
        row = loop.run_episode(ep["town"], ep["route"], ep["weather"], ep["repetition"],
                               int(cfg.eval.seed))
        same = [(i["kind"], i["slot"]) for i in row["infraction_list"]] == \
            [(i["kind"], i["slot"]) for i in ep["infraction_list"]]
        name = f"{ep['town']} route {ep['route']} {ep['weather']} rep {ep['repetition']}"
        print(name + ("" if same else "  (replay differs from the record)"))
        for inf in row["infraction_list"]:
            if inf["kind"] != args.kind:
                continue
            for lag in args.lags:
                slot = inf["slot"] - lag
                if slot not in history:
                    continue
                obs, action, ref, plan = history[slot]
                m, state = obs.measurements, obs.privileged
                line = (f"  slot {inf['slot']}-{lag:>2}: v {m.speed:4.1f} cmd {m.command} | "
                        f"agent throttle {action.throttle:.2f} brake {action.brake:.2f} | "
                        f"expert throttle {ref.throttle:.2f} brake {ref.brake:.2f} "
                        f"({plan.reason})")
                other = [a for a in state.actors if a.id == inf["other_id"]]
                if args.kind.startswith("collision") and other:
                    rel = _relative(state.ego, other[0])
                    line += " | other at ({:.1f}, {:.1f}) m, {:.1f} m/s, {:+.0f} deg".format(*rel)
                    if lag == 10 and args.kind == "collision_vehicle":
                        categories[_category(m.speed, rel)] += 1
                print(line)
    if categories:
        print("vehicle collisions, 10 slots before:",
              ", ".join(f"{k}: {v}" for k, v in categories.most_common()))


if __name__ == "__main__":
    main()
