"""Benchmark: ``pymunk_town`` world + camera + expert, slots per second on one core.

Prints slots/s at the default camera size (96x256) and the paper's 256x900, with the
time per slot split into ego physics, traffic (NPCs, pedestrians, lights, events),
camera rendering, privileged-state building and the driver. The driver is the
``expert`` agent when it imports, else a pure-pursuit follower (named in the output).

    .venv/bin/python bench/bench_world.py [--slots 2000] [--town test_town05] [--docs]

``--docs`` also writes the camera samples (one per weather, upscaled 3x) and a town
map with a route to ``docs/camera/``.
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

from tocd_bench.base import Action, Delay, EdgeObservation, Observation

DOCS = Path(__file__).resolve().parents[1] / "docs" / "camera"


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


def make_driver():
    """``(name, reset(route), act(obs))`` of the expert if available, else pure pursuit."""
    try:
        from tocd_bench_plugins.agents.expert import ExpertAgent, ExpertConfig

        agent = ExpertAgent(ExpertConfig(name="expert"))
        delay = Delay()

        def act(obs: Observation) -> Action:
            m = obs.measurements
            return agent.act(EdgeObservation(now=m.timestamp, measurements=m, delay=delay,
                                             image=obs.image, privileged=obs.privileged))

        return "expert", agent.reset, act
    except ImportError:
        return "pure-pursuit", lambda route: None, pursuit


def timed(totals: dict[str, float], key: str, fn):
    def wrapper(*a, **kw):
        t0 = time.perf_counter()
        out = fn(*a, **kw)
        totals[key] += time.perf_counter() - t0
        return out

    return wrapper


def bench(height: int, width: int, slots: int, town: str, weather: str) -> None:
    world = PymunkTown(PymunkTownConfig(name="pymunk_town",
                                        camera=CameraConfig(height=height, width=width)))
    name, reset, act = make_driver()
    totals: dict[str, float] = defaultdict(float)
    n, episodes, route = 0, 0, 0
    wall = 0.0
    while n < slots:
        obs, info = world.reset(episodes, {"town": town, "route": route, "weather": weather})
        reset(info["route"])
        # wrap per episode: reset builds new ego and traffic objects
        world.ego.step = timed(totals, "ego physics", world.ego.step)
        world.traffic.step = timed(totals, "traffic+lights", world.traffic.step)
        world._events = timed(totals, "events", world._events)
        world.camera.render = timed(totals, "render", world.camera.render)
        world._privileged = timed(totals, "privileged", world._privileged)
        for _ in range(3000):
            t0 = time.perf_counter()
            action = act(obs)
            t1 = time.perf_counter()
            obs, _, terminated, _, _ = world.step(action)
            t2 = time.perf_counter()
            totals["driver"] += t1 - t0
            totals["world.step"] += t2 - t1
            wall += t2 - t0
            n += 1
            if terminated or n >= slots:
                break
        episodes += 1
        route = (route + 1) % 4
    rest = totals["world.step"] - sum(totals[k] for k in
                                      ("ego physics", "traffic+lights", "events", "render",
                                       "privileged"))
    print(f"\n{height}x{width}  {town} {weather}  driver={name}  slots={n} episodes={episodes}")
    print(f"  world + render + driver: {n / wall:8.0f} slots/s   "
          f"(world + render alone: {n / totals['world.step']:.0f} slots/s)")
    for key in ("ego physics", "traffic+lights", "events", "render", "privileged", "driver"):
        print(f"  {key:16s} {1e6 * totals[key] / n:7.1f} us/slot")
    print(f"  {'other world':16s} {1e6 * rest / n:7.1f} us/slot")


def write_docs(town: str) -> None:
    DOCS.mkdir(parents=True, exist_ok=True)
    world = PymunkTown(PymunkTownConfig(name="pymunk_town"))
    _, reset, act = make_driver()
    for weather in world.weathers():
        obs, info = world.reset(5, {"town": town, "route": 1, "weather": weather})
        reset(info["route"])
        for _ in range(120):
            obs, *_ = world.step(act(obs))
        big = cv2.resize(obs.image, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(DOCS / f"{weather}.png"), cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    plan = world.route_plan(town, 1)
    img = cam.route_map(town, plan.route.points, ppm=3.0)
    cv2.imwrite(str(DOCS / f"map_{town}_route1.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    print(f"wrote {DOCS}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=2000)
    ap.add_argument("--town", default="test_town05")
    ap.add_argument("--weather", default="ClearNoon")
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
