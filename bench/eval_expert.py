"""Expert driving score without the link: world + expert + scorer, zero delay.

Seeds are the closed loop's (``tocd_bench.loop.episode_seed`` split the same way), so
an episode here is the episode ``tocd-bench run agent=expert`` drives with codec
``raw``, channel ``ideal`` and zero delay. Prints one line per episode, the mean per
town, the overall mean and the expert's share of the wall time.

Usage::

    python bench/eval_expert.py [--towns test_town05,...] [--weathers ClearNoon,...]
                                [--reps 3] [--seed 0] [--verbose]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np

from tocd_bench import registry
from tocd_bench.base import Delay, EdgeObservation
from tocd_bench.loop import episode_seed
from tocd_bench.score import ScoreConfig, ScoreTracker


def run_episode(world, agent, town: str, route: int, weather: str, rep: int, base_seed: int,
                max_slots: int) -> dict:
    seed = episode_seed(base_seed, town, route, weather, rep)
    world_ss, _, _, agent_ss = np.random.SeedSequence(seed).spawn(4)
    agent.seed(np.random.default_rng(agent_ss))
    obs, info = world.reset(int(world_ss.generate_state(1)[0]),
                            {"town": town, "route": route, "weather": weather})
    tracker = ScoreTracker(ScoreConfig(), info["route"], world.tau)
    agent.reset(info["route"])
    delay = Delay()
    t_agent = 0.0
    started = time.perf_counter()
    completed, reason, slot = False, None, 0
    reasons: dict[str, int] = defaultdict(int)
    while slot < max_slots:
        t0 = time.perf_counter()
        action = agent.act(EdgeObservation(now=slot, measurements=obs.measurements, delay=delay,
                                           privileged=obs.privileged))
        t_agent += time.perf_counter() - t0
        reasons[agent.last_plan.reason] += 1
        obs, _, terminated, truncated, info = world.step(action.clipped())
        reason = tracker.update(slot, info["step"])
        slot += 1
        if terminated:
            completed = True
            break
        if reason is not None or truncated:
            break
    score = tracker.finish(completed, None if slot < max_slots else "max_slots")
    return {"score": score, "slots": slot, "agent_s": t_agent,
            "wall_s": time.perf_counter() - started, "reasons": dict(reasons)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--towns", default="")
    parser.add_argument("--routes", default="", help="route ids (default: all of each town)")
    parser.add_argument("--weathers", default="")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-slots", type=int, default=20000)
    parser.add_argument("--verbose", action="store_true", help="list every infraction")
    args = parser.parse_args()

    registry.discover()
    world = registry.create("world", "pymunk_town")
    agent = registry.create("agent", "expert")
    towns = args.towns.split(",") if args.towns else world.towns("test")
    weathers = args.weathers.split(",") if args.weathers else world.weathers()
    per_town: dict[str, list[float]] = defaultdict(list)
    slots = agent_s = wall_s = 0.0
    for town in towns:
        routes = [int(r) for r in args.routes.split(",")] if args.routes else world.routes(town)
        for route in routes:
            for weather in weathers:
                for rep in range(args.reps):
                    out = run_episode(world, agent, town, route, weather, rep, args.seed,
                                      args.max_slots)
                    s = out["score"]
                    per_town[town].append(s.driving_score)
                    slots += out["slots"]
                    agent_s += out["agent_s"]
                    wall_s += out["wall_s"]
                    bad = {k: v for k, v in s.infractions.items() if v}
                    print(f"{town} r{route} {weather:13s} rep{rep} DS {s.driving_score:6.1f} "
                          f"RC {s.route_completion:6.1f} IP {s.infraction_penalty:.3f} "
                          f"{s.termination:10s} slots {out['slots']:5d} {bad or ''}", flush=True)
                    if args.verbose and s.infraction_list:
                        for inf in s.infraction_list:
                            print("    ", inf)
                        print("     constraint slots:", out["reasons"])
    print()
    for town, ds in per_town.items():
        print(f"{town}: DS {np.mean(ds):.1f} over {len(ds)} episodes")
    all_ds = [d for ds in per_town.values() for d in ds]
    print(f"mean DS {np.mean(all_ds):.2f} over {len(all_ds)} episodes")
    print(f"{slots:.0f} slots, {slots / wall_s:.0f} slots/s wall, "
          f"expert {agent_s / slots * 1e6:.1f} us/slot")


if __name__ == "__main__":
    main()
