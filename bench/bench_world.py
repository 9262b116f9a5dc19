"""Benchmark: ``pymunk_town`` world + camera + expert, slots per second on one core.

Prints slots/s at the default camera size (96x256) and the paper's 256x900 (from the
thread's CPU time, so that other processes on a shared machine do not count; wall
slots/s alongside; median of three runs), then, in a fourth run with timers on, the time
per slot split into ego physics, traffic (NPCs, pedestrians, lights), events, camera
rendering, privileged-state building and the driver. The driver is the
``expert`` agent when it imports, else a pure-pursuit follower (named in the output).

    .venv/bin/python bench/bench_world.py [--slots 4000] [--town T] [--weather all] [--docs]

Episodes are cut at 500 slots and cycle through the weathers (``--weather all``) and routes.

``--docs`` also writes the camera in every weather (96x256 upscaled 3x, one moment of
one episode, as a 2x2 montage ``weathers.png``) and a town map with a route to ``docs/camera/``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from tocd_bench_plugins.worlds.pymunk_town import CameraConfig, PymunkTown, PymunkTownConfig
from tocd_bench_plugins.worlds.pymunk_town import camera as cam

from tocd_bench.contract import Action, Delay, EdgeObservation, Observation

DOCS = Path(__file__).resolve().parents[1] / "docs" / "camera"
EPISODE_SLOTS = 500  # episodes are cut here so that a run visits several routes and weathers


def pursuit(obs: Observation) -> Action:
    """Fallback driver: pure pursuit on the route, 6 m/s, ignores traffic and lights."""
    p = obs.privileged
    pts = p.route.points
    v = obs.measurements.speed
    j = min(p.route_index + int(4.0 + 0.6 * v), len(pts) - 1)
    dx, dy = pts[j] - p.ego.position
    c, s = math.cos(p.ego.heading), math.sin(p.ego.heading)
    fwd, right = dx * c + dy * s, dx * s - dy * c
    steer = math.atan(5.6 * right / max(fwd * fwd + right * right, 1e-6)) / math.radians(35.0)
    err = 6.0 - v
    return Action(steer, float(np.clip(0.6 * err, 0, 1)), float(np.clip(-0.6 * err, 0, 1)))


def make_driver(world: PymunkTown):
    """``(name, reset(route), act(obs))`` of the expert steering ``world``'s ego if
    available, else pure pursuit."""
    try:
        from tocd_bench_plugins.agents.expert import ExpertAgent, ExpertConfig

        agent = ExpertAgent(ExpertConfig(name="expert"))
        agent.bind_world(world)
        delay = Delay()

        def act(obs: Observation) -> Action:
            m = obs.measurements
            return agent.act(EdgeObservation(now=m.timestamp, measurements=m, delay=delay,
                                             image=obs.image, privileged=obs.privileged))

        return "expert", agent.reset, act
    except ImportError:
        return "pure-pursuit", lambda route: None, pursuit


# CPU time of this thread: the machine is shared, and wall time would count other processes
clock = time.thread_time


def timed(totals: dict[str, float], key: str, fn):
    def wrapper(*a, **kw):
        t0 = clock()
        out = fn(*a, **kw)
        totals[key] += clock() - t0
        return out

    return wrapper


def run(height: int, width: int, slots: int, town: str, weather: str, split: bool
        ) -> tuple[str, int, int, float, float, dict[str, float]]:
    """Drive ``slots`` slots; with ``split``, time the world's parts (adds some overhead)."""
    world = PymunkTown(PymunkTownConfig(name="pymunk_town",
                                        camera=CameraConfig(height=height, width=width)))
    name, reset, act = make_driver(world)
    totals: dict[str, float] = defaultdict(float)
    n, episodes, route = 0, 0, 0
    wall, cpu = 0.0, 0.0
    weathers = world.weathers() if weather == "all" else [weather]
    while n < slots:
        w = weathers[episodes % len(weathers)]
        obs, info = world.reset(episodes, {"town": town, "route": route, "weather": w})
        reset(info["route"])
        if split:  # reset builds a new ego and traffic (and a camera per town): wrap once each
            for obj, attr, key in ((world.ego, "step", "ego physics"),
                                   (world.traffic, "step", "traffic+lights"),
                                   (world, "_events", "events"),
                                   (world.camera, "render", "render"),
                                   (world, "_privileged", "privileged")):
                if attr not in vars(obj):
                    setattr(obj, attr, timed(totals, key, getattr(obj, attr)))
        for _ in range(EPISODE_SLOTS):
            w0 = time.perf_counter()
            t0 = clock()
            action = act(obs)
            t1 = clock()
            obs, _, terminated, _, _ = world.step(action)
            t2 = clock()
            wall += time.perf_counter() - w0
            totals["driver"] += t1 - t0
            totals["world.step"] += t2 - t1
            cpu += t2 - t0
            n += 1
            if terminated or n >= slots:
                break
        episodes += 1
        route = (route + 1) % 4 if episodes % len(weathers) == 0 else route
    return name, n, episodes, wall, cpu, totals


def bench(height: int, width: int, slots: int, town: str, weather: str) -> None:
    # the machine is noisy: report the median of three identical runs
    runs = sorted((run(height, width, slots, town, weather, False) for _ in range(3)),
                  key=lambda r: r[4])
    name, n, episodes, wall, cpu, totals = runs[1]
    print(f"\n{height}x{width}  {town} {weather}  driver={name}  slots={n} episodes={episodes}")
    print(f"  world + render + driver: {n / cpu:8.0f} slots/s CPU, {n / wall:.0f} wall   "
          f"(world + render alone: {n / totals['world.step']:.0f} slots/s CPU)   "
          f"[3 runs: {', '.join(f'{r[1] / r[4]:.0f}' for r in runs)}]")
    name, n, episodes, wall, cpu, totals = run(height, width, slots, town, weather, True)
    print("  split (fourth run, timers on):")
    rest = totals["world.step"] - sum(totals[k] for k in
                                      ("ego physics", "traffic+lights", "events", "render",
                                       "privileged"))
    for key in ("ego physics", "traffic+lights", "events", "render", "privileged", "driver"):
        print(f"    {key:16s} {1e6 * totals[key] / n:7.1f} us/slot")
    print(f"    {'other world':16s} {1e6 * rest / n:7.1f} us/slot")


def busy(obs: Observation) -> bool:
    """A frame worth showing: on a lane, three or more actors and a light within 45 m ahead."""
    p = obs.privileged
    c, s = math.cos(p.ego.heading), math.sin(p.ego.heading)
    rel = p.actor_position - p.ego.position
    fwd, left = rel @ np.array([c, s]), rel @ np.array([-s, c])
    actors = np.sum((fwd > 5) & (fwd < 45) & (np.abs(left) < fwd))
    lights = [lt.stop_line.mean(0) - p.ego.position for lt in p.lights.values()]
    ahead = sum(5 < d @ np.array([c, s]) < 45 for d in lights)
    return not p.junction and actors >= 3 and ahead >= 1 and obs.measurements.speed > 2.0


def write_docs(town: str) -> None:
    DOCS.mkdir(parents=True, exist_ok=True)
    world = PymunkTown(PymunkTownConfig(name="pymunk_town"))
    _, reset, act = make_driver(world)
    slots = None
    tiles = []
    for weather in world.weathers():
        obs, info = world.reset(5, {"town": town, "route": 1, "weather": weather})
        reset(info["route"])
        k = 0
        while (k < slots) if slots is not None else not (k > 100 and busy(obs)) and k < 3000:
            obs, *_ = world.step(act(obs))
            k += 1
        slots = k  # every weather shows the same moment of the same episode
        big = cv2.resize(obs.image, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
        cv2.putText(big, weather, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        tiles.append(big)
    rows = [np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)]
    montage = np.vstack(rows)
    cv2.imwrite(str(DOCS / "weathers.png"), cv2.cvtColor(montage, cv2.COLOR_RGB2BGR))
    plan = world.route_plan(town, 1)
    img = cam.route_map(town, plan.route.points, ppm=2.0)
    cv2.imwrite(str(DOCS / f"map_{town}_route1.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    print(f"wrote {DOCS} (slot {slots})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=4000)
    ap.add_argument("--town", default="test_town05")
    ap.add_argument("--weather", default="all", help="a weather, or 'all' to cycle them")
    ap.add_argument("--docs", action="store_true", help="write docs/camera samples too")
    args = ap.parse_args()
    # one core: pin the process and keep OpenCV single-threaded
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    for h, w in ((96, 256), (256, 900)):
        bench(h, w, args.slots, args.town, args.weather)
    if args.docs:
        write_docs(args.town)


if __name__ == "__main__":
    main()
