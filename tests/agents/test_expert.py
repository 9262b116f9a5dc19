"""Behaviour of the privileged expert on hand-built privileged states (no world needed).

A kinematic bicycle whose throttle and brake map straight to acceleration stands in
for the vehicle (its geometry differs a little from the expert's defaults, as a real
model mismatch would), so each scenario is a closed loop of a few hundred slots.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tocd_bench_plugins.agents.expert import ExpertAgent, ExpertConfig, ExpertPlan
from tocd_bench_plugins.worlds.pymunk_town.privileged import (
    ActorState,
    LightState,
    PrivilegedState,
)

from tocd_bench.contract import Action, Delay, EdgeObservation, Measurements, Route, VehicleSpec

TAU = 0.05  # [s]
EGO_LEN, EGO_WID = 4.5, 1.8  # [m]


def straight_route(length: float = 200.0) -> Route:
    x = np.arange(0.0, length + 1.0, 1.0)
    pts = np.stack([x, np.zeros_like(x)], axis=1)
    return Route(points=pts, commands=np.full(len(x), 4, dtype=np.int8))


class Car:
    """Kinematic bicycle: throttle 3 m/s^2, brake 7 m/s^2, wheel angle 0.6 rad at |steer| = 1."""

    def __init__(self, x: float, y: float, heading: float, speed: float) -> None:
        self.pos = np.array([x, y], dtype=np.float64)
        self.heading, self.speed = heading, speed

    def step(self, a: Action) -> None:
        acc = 3.0 * a.throttle - 7.0 * a.brake - 0.05 * self.speed
        self.speed = max(self.speed + acc * TAU, 0.0)
        delta = -0.6 * a.steer  # steer > 0 turns right (clockwise)
        self.heading += self.speed / 2.7 * math.tan(delta) * TAU
        self.pos += self.speed * TAU * np.array([math.cos(self.heading), math.sin(self.heading)])

    def state(self) -> ActorState:
        v = self.speed * np.array([math.cos(self.heading), math.sin(self.heading)])
        return ActorState(0, "vehicle", self.pos.copy(), self.heading, v, EGO_LEN, EGO_WID)


def privileged(route: Route, car: Car, slot: int, actors=(), lights=None, route_lights=()):
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.points, axis=0), axis=1))])
    index = int(np.argmin(np.linalg.norm(route.points - car.pos, axis=1)))
    return PrivilegedState(
        slot=slot, ego=car.state(), route=route, route_s=s, route_index=index,
        route_lights=list(route_lights), lights=dict(lights or {}), actors=list(actors),
        lane_width=3.5, speed_limit=8.0,
    )


def observe(p: PrivilegedState) -> EdgeObservation:
    m = Measurements(speed=float(np.linalg.norm(p.ego.velocity)), command=4,
                     target_point=np.zeros(2, np.float32), timestamp=p.slot)
    return EdgeObservation(now=p.slot, measurements=m, delay=Delay(), privileged=p)


# pymunk_town's ego, as the world publishes it (World.vehicle)
EGO = VehicleSpec(wheelbase=2.8, rear_axle=1.5, max_steer=math.radians(35.0), length=4.6,
                  width=1.9)


def bound(agent: ExpertAgent) -> ExpertAgent:
    agent.vehicle = EGO
    return agent


def expert(**overrides) -> ExpertAgent:
    return bound(ExpertAgent(ExpertConfig(name="expert", **overrides)))


def test_straight_road_lateral_tracking_converges():
    route = straight_route()
    car = Car(0.0, 1.2, 0.15, 5.0)  # 1.2 m left of the lane centre, pointing further left
    agent = expert()
    agent.reset(route)
    lateral = []
    for t in range(300):
        car.step(agent.act(observe(privileged(route, car, t))))
        lateral.append(car.pos[1])
    assert abs(lateral[-1]) < 0.05
    assert abs(car.heading) < 0.02
    assert max(np.abs(lateral[150:])) < 0.1
    assert car.speed > 7.0  # reaches the speed limit (8 m/s) on a clear road


def test_tracks_a_tight_curve_without_cutting_or_drifting_out():
    # 270 degrees of a 10 m radius circle, counter-clockwise, after 20 m straight
    theta = np.linspace(0.0, 1.5 * math.pi, 48)
    arc = np.stack([20.0 + 10.0 * np.sin(theta), 10.0 - 10.0 * np.cos(theta)], axis=1)
    pts = np.concatenate([np.stack([np.arange(0.0, 20.0), np.zeros(20)], axis=1), arc])
    route = Route(points=pts, commands=np.full(len(pts), 1, dtype=np.int8))
    car = Car(0.0, 0.0, 0.0, 8.0)
    agent = expert()
    agent.reset(route)
    radial = []
    for t in range(400):
        car.step(agent.act(observe(privileged(route, car, t))))
        d = car.pos - np.array([20.0, 10.0])
        if car.pos[0] > 20.0 or car.pos[1] > 10.0:
            radial.append(np.hypot(*d) - 10.0)
    assert len(radial) > 50
    assert max(np.abs(radial)) < 0.35  # close to the lane centre all round
    assert car.speed < math.sqrt(2.0 * 10.0) + 0.5  # slowed for the curve (a_lat ~ 2 m/s^2)


def test_stops_before_red_light_stop_line():
    route = straight_route()
    car = Car(0.0, 0.0, 0.0, 8.0)
    line = 50.0
    lights = {7: LightState(7, np.array([[line, -1.75], [line, 1.75]]), "red", 30.0)}
    agent = expert()
    agent.reset(route)
    front = []
    for t in range(400):
        car.step(agent.act(observe(privileged(route, car, t, lights=lights,
                                              route_lights=[(line, 7)]))))
        front.append(car.pos[0] + EGO_LEN / 2)
    assert max(front) < line  # never crosses the line
    assert front[-1] > line - 3.0  # but stops close to it
    assert car.speed < 0.05
    assert agent.last_plan.reason == "light"
    # green again: it drives on
    lights[7].state = "green"
    for t in range(400, 500):
        car.step(agent.act(observe(privileged(route, car, t, lights=lights,
                                              route_lights=[(line, 7)]))))
    assert car.pos[0] + EGO_LEN / 2 > line + 10.0


def test_runs_yellow_it_cannot_stop_for_but_stops_for_early_yellow():
    route = straight_route()
    line = 30.0
    for start, expect_stop in [(line - 8.0, False), (0.0, True)]:
        car = Car(start - EGO_LEN / 2, 0.0, 0.0, 8.0)
        lights = {1: LightState(1, np.array([[line, -1.75], [line, 1.75]]), "yellow", 3.0)}
        agent = expert()
        agent.reset(route)
        for t in range(200):
            car.step(agent.act(observe(privileged(route, car, t, lights=lights,
                                                  route_lights=[(line, 1)]))))
        crossed = car.pos[0] + EGO_LEN / 2 > line
        assert crossed != expect_stop


def test_keeps_distance_to_slower_lead_vehicle():
    route = straight_route(400.0)
    car = Car(0.0, 0.0, 0.0, 8.0)
    lead_x, lead_v = 25.0, 3.0
    cfg = ExpertConfig(name="expert")
    agent = bound(ExpertAgent(cfg))
    agent.reset(route)
    gaps = []
    for t in range(600):
        lead = ActorState(3, "vehicle", np.array([lead_x, 0.0]), 0.0,
                          np.array([lead_v, 0.0]), 4.5, 1.8)
        car.step(agent.act(observe(privileged(route, car, t, actors=[lead]))))
        lead_x += lead_v * TAU
        gaps.append(lead_x - car.pos[0] - 4.5)
    assert min(gaps) > cfg.min_gap * 0.8  # bumper to bumper
    assert abs(car.speed - lead_v) < 0.3
    assert gaps[-1] < cfg.min_gap + cfg.time_gap * lead_v + 3.0  # follows, does not hang back
    assert agent.last_plan.reason == "vehicle"


def test_plan_reports_the_scene_facts_it_read():
    route = straight_route(400.0)
    car = Car(0.0, 0.0, 0.0, 5.0)
    line, lead_x = 40.0, 20.0
    lights = {4: LightState(4, np.array([[line, -1.75], [line, 1.75]]), "red", 10.0)}
    lead = ActorState(9, "vehicle", np.array([lead_x, 0.0]), 0.0, np.array([2.0, 0.0]), 4.5, 1.8)
    walker = ActorState(5, "pedestrian", np.array([30.0, 0.5]), 0.0, np.array([0.0, 0.0]),
                        0.5, 0.5)
    agent = expert()
    agent.reset(route)
    assert agent.affordances == ("light_distance", "light_stop", "lead_gap", "lead_speed",
                                 "ped_gap", "yield_gap", "ped_road")
    agent.act(observe(privileged(route, car, 0, actors=[lead, walker], lights=lights,
                                 route_lights=[(line, 4)])))
    facts = dict(zip(agent.affordances, agent.last_plan.affordances.tolist(), strict=True))
    assert facts["light_distance"] == pytest.approx(line - EGO_LEN / 2, abs=0.05)
    assert facts["light_stop"] == 1.0
    assert facts["lead_gap"] == pytest.approx(lead_x - 4.5 / 2 - EGO_LEN / 2, abs=0.05)
    assert facts["lead_speed"] == pytest.approx(2.0, abs=1e-6)
    assert facts["ped_gap"] == pytest.approx(30.0 - 0.5 / 2 - EGO_LEN / 2, abs=0.05)
    assert facts["yield_gap"] == facts["ped_gap"]  # a walker in the path is one to stop for
    assert facts["ped_road"] == facts["ped_gap"]  # and on the road
    # a green light is still the next light, but not one to stop for; no lead: the horizon
    lights[4].state = "green"
    agent.act(observe(privileged(route, car, 1, lights=lights, route_lights=[(line, 4)])))
    facts = dict(zip(agent.affordances, agent.last_plan.affordances.tolist(), strict=True))
    assert facts["light_stop"] == 0.0 and facts["light_distance"] < line
    assert (facts["lead_gap"], facts["lead_speed"]) == (agent.cfg.horizon, 0.0)
    assert facts["ped_gap"] == facts["yield_gap"] == facts["ped_road"] == agent.cfg.horizon


@pytest.mark.parametrize(("y", "on_road"), [
    (2.5, True),    # standing in the oncoming lane, outside the path (1.55 m)
    (-3.2, True),   # on the kerb side of the lane, its edge within the 3 m band
    (-5.25, False),  # on the sidewalk, 5.25 m from the lane's centre
])
def test_ped_road_sees_a_walker_on_the_road_before_it_is_in_the_path(y, on_road):
    route = straight_route(400.0)
    walker = ActorState(5, "pedestrian", np.array([20.0, y]), 0.0, np.zeros(2), 0.5, 0.5)
    agent = expert()
    agent.reset(route)
    agent.act(observe(privileged(route, Car(0.0, 0.0, 0.0, 5.0), 0, actors=[walker])))
    facts = dict(zip(agent.affordances, agent.last_plan.affordances.tolist(), strict=True))
    assert facts["ped_gap"] == agent.cfg.horizon  # not in the path
    want = 20.0 - 0.5 / 2 - EGO_LEN / 2 if on_road else agent.cfg.horizon
    assert facts["ped_road"] == pytest.approx(want, abs=0.05)


def test_follows_a_moving_lead_and_brakes_behind_a_standing_one():
    route = straight_route()

    def decide(lead_v: float) -> Action:
        agent = expert()
        agent.reset(route)
        lead = ActorState(3, "vehicle", np.array([14.0, 0.0]), 0.0, np.array([lead_v, 0.0]),
                          4.5, 1.8)
        return agent.act(observe(privileged(route, Car(0.0, 0.0, 0.0, 5.0), 0, [lead])))

    assert decide(0.0).brake > 0.0 and decide(6.0).throttle > 0.0


def test_stops_behind_parked_car_blocking_the_lane_but_passes_one_at_the_kerb():
    route = straight_route()
    for y, expect_stop in [(0.5, True), (2.9, False)]:
        car = Car(0.0, 0.0, 0.0, 8.0)
        parked = ActorState(5, "parked", np.array([40.0, y]), 0.0, np.zeros(2), 4.5, 1.8)
        agent = expert()
        agent.reset(route)
        for t in range(300):
            car.step(agent.act(observe(privileged(route, car, t, actors=[parked]))))
        if expect_stop:
            assert car.speed < 0.05
            assert 40.0 - 4.5 - car.pos[0] > 1.0
        else:
            assert car.pos[0] > 60.0


def test_yields_to_crossing_pedestrian():
    route = straight_route()
    car = Car(0.0, 0.0, 0.0, 8.0)
    ped = np.array([30.0, 6.0])  # left of the road, walking right across it
    ped_v = np.array([0.0, -1.2])
    agent = expert()
    agent.reset(route)
    clearance, yield_gap, ped_gap, xs = [], [], [], []
    for t in range(400):
        walker = ActorState(9, "pedestrian", ped.copy(), -math.pi / 2, ped_v, 0.5, 0.5)
        xs.append(car.pos[0])
        car.step(agent.act(observe(privileged(route, car, t, actors=[walker]))))
        facts = dict(zip(agent.affordances, agent.last_plan.affordances.tolist(), strict=True))
        yield_gap.append(facts["yield_gap"])
        ped_gap.append(facts["ped_gap"])
        ped += ped_v * TAU
        # pedestrian-to-ego-footprint distance (axis-aligned ego on a straight road)
        dx = max(abs(ped[0] - car.pos[0]) - EGO_LEN / 2, 0.0)
        dy = max(abs(ped[1] - car.pos[1]) - EGO_WID / 2, 0.0)
        clearance.append(math.hypot(dx, dy))
    assert min(clearance) > 1.0
    assert car.pos[0] > 60.0  # drove on once the pedestrian had crossed
    # yield_gap names the walker from the decision to yield, before it is in the path, until
    # it has crossed; then nothing is left to stop for
    horizon = agent.cfg.horizon
    first_yield = next(t for t, g in enumerate(yield_gap) if g < horizon)
    first_in_path = next(t for t, g in enumerate(ped_gap) if g < horizon)
    assert first_yield < first_in_path - 20  # a second or more earlier
    assert yield_gap[first_yield] == pytest.approx(30.0 - 0.25 - EGO_LEN / 2 - xs[first_yield],
                                                   abs=0.1)  # bumper to the walker's edge
    assert all(g < horizon for g in yield_gap[first_yield:first_in_path])
    assert yield_gap[-1] == horizon


def test_passes_in_front_of_a_pedestrian_still_far_from_its_lane():
    # the pedestrian needs ~3 s to reach the lane; the ego is past its line in ~1.5 s
    route = straight_route()
    car = Car(0.0, 0.0, 0.0, 8.0)
    ped = np.array([12.0, 6.0])
    ped_v = np.array([0.0, -1.4])
    agent = expert()
    agent.reset(route)
    speeds = []
    for t in range(80):
        walker = ActorState(9, "pedestrian", ped.copy(), -math.pi / 2, ped_v, 0.6, 0.6)
        car.step(agent.act(observe(privileged(route, car, t, actors=[walker]))))
        ped += ped_v * TAU
        speeds.append(car.speed)
    assert min(speeds) > 7.0  # no braking: stopping would leave it in the walker's way


def test_stops_short_of_two_pedestrians_crossing_one_behind_the_other():
    route = straight_route()
    car = Car(0.0, 0.0, 0.0, 8.0)
    peds = [np.array([36.0, 6.0]), np.array([31.0, 9.5])]  # the second starts farther out
    ped_v = np.array([0.0, -1.4])
    agent = expert()
    agent.reset(route)
    clearance = []
    for t in range(500):
        walkers = [ActorState(9 + k, "pedestrian", q.copy(), -math.pi / 2, ped_v, 0.6, 0.6)
                   for k, q in enumerate(peds)]
        car.step(agent.act(observe(privileged(route, car, t, actors=walkers))))
        for q in peds:
            q += ped_v * TAU
            dx = max(abs(q[0] - car.pos[0]) - EGO_LEN / 2, 0.0)
            dy = max(abs(q[1] - car.pos[1]) - EGO_WID / 2, 0.0)
            clearance.append(math.hypot(dx, dy))
    assert min(clearance) > 1.0
    assert car.pos[0] > 60.0


def test_plan_is_in_ego_frame_with_enough_waypoints():
    # quarter circle to the left of radius 20 m after 3 m straight, rotated and shifted
    theta = np.linspace(0.0, math.pi / 2, 32)
    arc = np.stack([3.0 + 20.0 * np.sin(theta), 20.0 - 20.0 * np.cos(theta)], axis=1)
    pts = np.concatenate([np.stack([np.arange(0.0, 3.0), np.zeros(3)], axis=1), arc])
    rot = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    route = Route(points=pts @ rot.T + np.array([100.0, -50.0]),
                  commands=np.full(len(pts), 1, dtype=np.int8))
    car = Car(100.0, -50.0, 0.7, 6.0)
    agent = expert()
    agent.reset(route)
    agent.act(observe(privileged(route, car, 0)))
    plan = agent.last_plan
    assert isinstance(plan, ExpertPlan)
    assert plan.waypoints.shape[0] >= 25 and plan.waypoints.shape[1] == 2
    assert plan.speeds.shape == (plan.waypoints.shape[0],)
    assert np.all(np.diff(plan.waypoints[:, 0]) > 0)  # forward
    assert plan.waypoints[-1, 1] < -1.0  # the road bends left: y (right) turns negative
    assert 0.0 < plan.target_speed <= 8.0
    # first waypoint is one slot of travel ahead
    assert plan.waypoints[0, 0] == pytest.approx(6.0 * TAU, abs=0.1)


def test_deterministic():
    route = straight_route()
    runs = []
    for _ in range(2):
        car = Car(0.0, 0.5, 0.05, 3.0)
        agent = expert()
        agent.reset(route)
        acts = [vars(agent.act(observe(privileged(route, car, t)))) for t in range(20)]
        runs.append(acts)
    assert runs[0] == runs[1]
