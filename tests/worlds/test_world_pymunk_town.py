"""Behaviour of the ``pymunk_town`` world: towns, routes, dynamics, events, camera, errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from fixtures.sandbox import REPO
from tocd_bench_plugins.worlds.pymunk_town import CameraConfig, PymunkTown, PymunkTownConfig
from tocd_bench_plugins.worlds.pymunk_town.routes import LANEFOLLOW, LEFT, RIGHT, STRAIGHT
from tocd_bench_plugins.worlds.pymunk_town.towns import get_town

from tocd_bench.contract import Action, Observation
from tocd_bench.report.results import SCHEMA

EMPTY = {"n_vehicles": 0, "n_pedestrians": 0, "n_parked": 0}


def make(**kw) -> PymunkTown:
    return PymunkTown(PymunkTownConfig(name="pymunk_town", **kw))


def follow(obs: Observation, speed: float = 6.0) -> Action:
    """Pure pursuit on the route plus a proportional speed controller (ignores traffic)."""
    p = obs.privileged
    pts = p.route.points
    v = p.ego.velocity @ np.array([math.cos(p.ego.heading), math.sin(p.ego.heading)])
    j = min(p.route_index + int(4.0 + 0.6 * v), len(pts) - 1)
    dx, dy = pts[j] - p.ego.position
    c, s = math.cos(p.ego.heading), math.sin(p.ego.heading)
    fwd, right = dx * c + dy * s, dx * s - dy * c
    curvature = 2.0 * right / max(fwd * fwd + right * right, 1e-6)
    steer = math.atan(2.8 * curvature) / math.radians(35.0)
    err = speed - v
    return Action(steer, float(np.clip(0.6 * err, 0, 1)), float(np.clip(-0.6 * err, 0, 1)))


def test_towns_split_and_layouts():
    w = make()
    train, test = w.towns("train"), w.towns("test")
    assert len(train) == 4 and len(test) == 4
    assert all(t.startswith("train_") for t in train) and all(t.startswith("test_") for t in test)
    layouts = set()
    for name in train + test:
        town = get_town(name)
        assert {3, 4} <= set(town.degree.tolist()), name  # 3- and 4-way intersections
        layouts.add(tuple(np.round(town.nodes.ravel(), 3)))
        # some roads are curved: the trimmed centre line leaves the chord
        bent = 0
        for c in town.centre:
            chord = c[-1] - c[0]
            d, n = c - c[0], chord / np.linalg.norm(chord)
            off = np.abs(d[:, 0] * n[1] - d[:, 1] * n[0])
            bent += off.max() > 3.0
        assert bent >= 2, name
    assert len(layouts) == 8


def test_routes_have_turns_and_length():
    w = make()
    for town in w.towns("test"):
        assert w.routes(town) == [0, 1, 2, 3]
        for r in w.routes(town):
            plan = w.route_plan(town, r)
            route = plan.route
            assert 300.0 <= route.length <= 700.0
            step = np.linalg.norm(np.diff(route.points, axis=0), axis=1)
            assert step.min() > 0.5 and step.max() < 1.5
            assert {LEFT, RIGHT, STRAIGHT, LANEFOLLOW} <= set(route.commands.tolist())
            assert route.commands.dtype == np.int8 and len(route.commands) == len(route.points)
    # same id, same route; training towns have many routes
    a, b = make().route_plan("train_town02", 37), make().route_plan("train_town02", 37)
    np.testing.assert_array_equal(a.route.points, b.route.points)
    assert len(w.routes("train_town01")) > 4


def test_reset_observation_contract():
    w = make()
    obs, info = w.reset(0, {"town": "test_town06", "route": 2, "weather": "ClearNoon"})
    route = info["route"]
    p = obs.privileged
    np.testing.assert_allclose(p.ego.position, route.points[0], atol=1e-6)
    direction = route.points[1] - route.points[0]
    assert abs(math.atan2(direction[1], direction[0]) - p.ego.heading) < 1e-6
    assert obs.measurements.speed == 0.0 and obs.measurements.timestamp == 0
    assert obs.measurements.command in (1, 2, 3, 4)
    tp = obs.measurements.target_point
    assert tp.shape == (2,) and tp.dtype == np.float32 and tp[0] > 3.0 and abs(tp[1]) < tp[0]
    assert info["step"].in_route_lanes and info["step"].events == []
    assert len(p.actors) == 20 + 20 + 15
    assert {a.kind for a in p.actors} == {"vehicle", "pedestrian", "parked"}
    assert len(p.lights) == len(get_town("test_town06").lights)
    assert p.route_lights and all(0 < s < route.length for s, _ in p.route_lights)
    obs2, _, _, _, info2 = w.step(Action())
    assert obs2.measurements.timestamp == 1 and obs2.privileged.slot == 1


def test_same_seed_same_episode():
    def run(seed: int) -> tuple[list[np.ndarray], list[tuple[float, float]]]:
        w = make()
        obs, _ = w.reset(seed, {"town": "test_town05", "route": 1, "weather": "HardRainNight"})
        frames, pos = [obs.image], []
        for _ in range(40):
            obs, _, _, _, info = w.step(follow(obs))
            frames.append(obs.image)
            pos.append(info["step"].position)
            pos += [tuple(a.position) for a in obs.privileged.actors]
        return frames, pos

    fa, pa = run(7)
    fb, pb = run(7)
    assert pa == pb
    assert all(np.array_equal(a, b) for a, b in zip(fa, fb, strict=True))
    fc, pc = run(8)
    assert pc != pa


def test_dynamics_throttle_brake_steer():
    w = make(**EMPTY)
    w.reset(0, {"town": "train_town01", "route": 0, "weather": "ClearNoon"})
    for _ in range(60):  # 3 s full throttle
        _, _, _, _, info = w.step(Action(0.0, 1.0, 0.0))
    v = info["step"].speed
    assert 5.0 < v < 15.0  # 1.7..5 m/s^2, a car not a rocket
    x0 = np.array(info["step"].position)
    slots = 0
    while info["step"].speed >= 0.01 and slots < 100:
        _, _, _, _, info = w.step(Action(0.0, 0.0, 1.0))
        slots += 1
    stop = np.linalg.norm(np.array(info["step"].position) - x0)
    assert slots * w.tau < 2.0 and stop < v * v / (2 * 6.0) + 1.0  # at least ~6 m/s^2 of braking
    for _ in range(40):
        _, _, _, _, info = w.step(Action())
    assert info["step"].speed < 0.01  # stays stopped, no reverse

    # steer > 0 turns right (clockwise); full lock at low speed: radius ~ wheelbase / tan(35 deg)
    for sign in (1.0, -1.0):
        w.reset(0, {"town": "train_town01", "route": 0, "weather": "ClearNoon"})
        h0 = w.ego.state()[2]
        for _ in range(30):
            w.step(Action(sign, 0.3, 0.0))
        headings = []
        for _ in range(20):
            obs, _, _, _, info = w.step(Action(sign, 0.0, 0.0))
            headings.append(obs.privileged.ego.heading)
        v = info["step"].speed
        rate = (headings[-1] - headings[0]) / (19 * w.tau)
        assert math.copysign(1.0, headings[-1] - h0) == -sign
        radius = v / abs(rate)
        assert 3.0 < radius < 5.5, radius


def test_route_drive_lights_and_goal():
    """Drive a whole route ignoring lights: red-light events match the light states."""
    w = make(**EMPTY)
    obs, info = w.reset(3, {"town": "test_town07", "route": 2, "weather": "ClearNoon"})
    stop_s = {lid: s for s, lid in obs.privileged.route_lights}
    reds, inside, terminated, n = [], [], False, 0
    while not terminated and n < 4000:
        obs, _, terminated, _, info = w.step(follow(obs, 7.0))
        n += 1
        inside.append(info["step"].in_route_lanes)
        for e in info["step"].events:
            assert e.kind == "red_light" and e.slot == n
            assert obs.privileged.lights[e.other_id].state == "red"
            reds.append(e.other_id)
    assert terminated
    assert np.mean(inside) > 0.97
    assert len(reds) == len(set(reds)) and set(reds) <= set(stop_s)
    assert reds  # several lights at ~20 % green: at least one is crossed on red


def test_red_light_event_at_a_red_stop_line():
    w = make(**EMPTY)
    obs, _ = w.reset(0, {"town": "test_town05", "route": 0, "weather": "ClearNoon"})
    s_line, lid = obs.privileged.route_lights[0]
    # shift the junction's clock so that this light has just turned red (red lasts > 15 s)
    tr = w.traffic
    cfg = w.cfg
    same_node = w.town.light_node == w.town.light_node[lid]
    tr.light_offset[same_node] = (w.town.light_phase[lid] * tr.period + cfg.light_green
                                  + cfg.light_yellow + 0.1)
    tr.invalidate_lights()
    events = []
    for _ in range(600):
        obs, _, _, _, info = w.step(follow(obs, 8.0))
        events += [(e.kind, e.other_id) for e in info["step"].events]
        if obs.privileged.route_s[obs.privileged.route_index] > s_line + 5:
            break
    assert obs.privileged.lights[lid].state == "red"
    assert events.count(("red_light", lid)) == 1


def _aim_at(w: PymunkTown, target: np.ndarray, heading_of_target: float, back: float) -> None:
    """Put the ego at rest ``back`` metres behind ``target`` along ``heading_of_target``."""
    c, s = math.cos(heading_of_target), math.sin(heading_of_target)
    w.ego.body.position = (float(target[0] - back * c), float(target[1] - back * s))
    w.ego.body.angle = heading_of_target
    w.ego.body.velocity = (0.0, 0.0)
    w.ego.body.angular_velocity = 0.0
    w.space.reindex_shapes_for_body(w.ego.body)
    w._ego_prev = np.array(w.ego.body.position)


def full_throttle(w: PymunkTown, slots: int) -> tuple[list[str], dict]:
    """Drive straight at full throttle; the kinds of every event and the last info."""
    kinds = []
    for _ in range(slots):
        _, _, _, _, info = w.step(Action(0.0, 1.0, 0.0))
        kinds += [e.kind for e in info["step"].events]
    return kinds, info


def test_collision_with_parked_car_is_one_event_and_blocks():
    w = make(n_vehicles=0, n_pedestrians=0)
    w.reset(0, {"town": "test_town08", "route": 0, "weather": "ClearNoon"})
    tr = w.traffic
    _aim_at(w, tr.parked_xy[0], float(tr.parked_heading[0]), 10.0)
    kinds, info = full_throttle(w, 100)
    assert kinds.count("collision_static") == 1
    gap = np.linalg.norm(np.array(info["step"].position) - tr.parked_xy[0])
    assert gap > 4.0  # pymunk kept the ego out of the parked car


def test_collision_with_vehicle():
    w = make(n_vehicles=5, n_pedestrians=0, n_parked=0)
    w.reset(0, {"town": "test_town08", "route": 0, "weather": "ClearNoon"})
    tr = w.traffic
    _aim_at(w, tr.v_xy[0], float(tr.v_heading[0]), 7.0)
    kinds, _ = full_throttle(w, 60)
    assert "collision_vehicle" in kinds


@pytest.mark.parametrize("size", [(96, 256), (256, 900)])
def test_camera_shape_and_weathers_differ(size):
    h, wd = size
    w = make(camera=CameraConfig(height=h, width=wd))
    frames = {}
    for weather in w.weathers():
        obs, _ = w.reset(1, {"town": "test_town05", "route": 0, "weather": weather})
        assert obs.image.shape == (h, wd, 3) and obs.image.dtype == np.uint8
        frames[weather] = obs.image.astype(np.int16)
    assert {"ClearNoon", "CloudySunset", "SoftRainDawn", "HardRainNight"} <= set(frames)
    names = list(frames)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert np.abs(frames[a] - frames[b]).mean() > 5.0, (a, b)
    assert frames["HardRainNight"].mean() < 0.5 * frames["ClearNoon"].mean()


def test_topdown_mode():
    w = make(camera=CameraConfig(height=128, width=128, mode="topdown"))
    obs, _ = w.reset(1, {"town": "test_town05", "route": 0, "weather": "ClearNoon"})
    assert obs.image.shape == (128, 128, 3)
    with pytest.raises(ValueError, match="forward"):
        make(camera=CameraConfig(mode="fisheye"))


def test_unknown_town_weather_route_raise():
    w = make()
    ok = {"town": "test_town05", "route": 0, "weather": "ClearNoon"}
    with pytest.raises(ValueError, match="test_town05"):
        w.reset(0, {**ok, "town": "Town01"})
    with pytest.raises(ValueError, match="HardRainNight"):
        w.reset(0, {**ok, "weather": "Sunny"})
    with pytest.raises(ValueError, match=r"\[0, 1, 2, 3\]"):
        w.reset(0, {**ok, "route": 9})


def test_registered():
    from tocd_bench.contract import registry

    registry.discover()
    info = registry.get("world", "pymunk_town")
    assert info.cls is PymunkTown and info.config is PymunkTownConfig


def test_collision_with_pedestrian():
    w = make(n_vehicles=0, n_pedestrians=3, n_parked=0, ped_cross_rate=0.0)
    w.reset(0, {"town": "test_town06", "route": 0, "weather": "ClearNoon"})
    tr = w.traffic
    _aim_at(w, tr.p_xy[0], float(tr.p_heading[0]), 8.0)
    kinds, _ = full_throttle(w, 60)
    assert kinds.count("collision_pedestrian") == 1


def test_opposite_lane_is_outside_route_lanes():
    w = make(**EMPTY)
    obs, _ = w.reset(0, {"town": "test_town05", "route": 0, "weather": "ClearNoon"})
    p = obs.privileged
    i = 5  # a point on the first lane, away from junctions
    d = p.route.points[i + 1] - p.route.points[i]
    left = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    for offset, inside in ((0.0, True), (1.0, True), (3.5, False), (-3.0, False)):
        _aim_at(w, p.route.points[i] + left * offset, math.atan2(d[1], d[0]), 0.0)
        w.route_index = 0
        _, _, _, _, info = w.step(Action())
        assert info["step"].in_route_lanes is inside, offset


def test_crossing_pedestrian_waits_for_a_standing_car():
    def start_crossing(w):
        tr = w.traffic
        tr.p_cross[0] = True
        tr.p_target[0] = -tr.p_d[0]
        return tr

    w = make(n_vehicles=0, n_pedestrians=1, n_parked=0, ped_cross_rate=0.0)
    opts = {"town": "test_town06", "route": 0, "weather": "ClearNoon"}
    w.reset(0, opts)
    road_heading = float(np.angle(w.traffic.p_face[0]))
    tr = start_crossing(w)
    path = []
    for _ in range(60):
        w.step(Action(brake=1.0))
        path.append(tr.p_pos[0])
    middle = path[len(path) // 2]  # a point the pedestrian crosses, on the road
    w.reset(0, opts)
    _aim_at(w, np.array([middle.real, middle.imag]), road_heading, 0.0)
    tr = start_crossing(w)
    kinds = []
    for _ in range(120):
        _, _, _, _, info = w.step(Action(brake=1.0))
        kinds += [e.kind for e in info["step"].events]
    assert "collision_pedestrian" not in kinds
    assert tr.p_cross[0]  # still waiting on the road beside the car


def _lamp_red(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 200) & (g < 80) & (b < 80)


def test_infraction_places_reads_each_kinds_share_by_place(tmp_path):
    """scripts/infraction_places.py: a collision in a bend, a red light at an intersection
    and an unfinished route, each recomputed away from the record's scores."""
    town = get_town("test_town05")
    bend = town.nodes[int(np.flatnonzero(town.degree == 2)[0])].tolist()
    crossing = town.nodes[int(np.flatnonzero(town.degree >= 3)[0])].tolist()

    def episode(rc: float, kind: str, at: list[float], penalty: float) -> dict:
        return {"town": "test_town05", "route_completion": rc, "driving_score": rc * penalty,
                "infraction_list": [{"kind": kind, "position": at, "penalty": penalty}]}

    record = tmp_path / "record.json"
    record.write_text(json.dumps({"schema": SCHEMA, "kind": "drive", "episodes": [
        episode(100.0, "collision_vehicle", bend, 0.6),
        episode(50.0, "red_light", crossing, 0.7)]}))
    script = REPO / "scripts" / "tools" / "infraction_places.py"
    out = subprocess.run([sys.executable, script, record], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    rows = {tuple(line.split()[:2]): line.split()[-1] for line in out[2:]}
    assert out[0] == "2 episodes, DS 47.5"  # (60 + 35) / 2
    assert rows["collision_vehicle", "bend"] == "+20.00"  # (100 + 35) / 2 - 47.5
    assert rows["red_light", "intersection"] == "+7.50"  # (60 + 50) / 2 - 47.5
    assert rows["route", "completion"] == "+17.50"  # (60 + 70) / 2 - 47.5
    record.write_text(json.dumps({"schema": SCHEMA, "kind": "train"}))
    bad = subprocess.run([sys.executable, script, record], capture_output=True, text=True)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        f"error: {record} holds no driving episodes: give the record.json of a `tocd-bench "
        "run`"]
