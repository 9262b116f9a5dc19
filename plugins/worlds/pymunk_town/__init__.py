"""World plugin ``pymunk_town``: 2D towns with a pymunk ego car, traffic, lights and a camera.

Towns ``train_town01..04`` (training) and ``test_town05..08`` (held out) are generated
from fixed parameters (:mod:`.towns`); each has fixed evaluation routes 0..3, and any
route id of a training town below ``train_routes`` is a random route seeded by its id
(:mod:`.routes`). One ``step`` is one slot of ``tau = 0.05`` s; the ego's physics
sub-steps inside it (:mod:`.vehicle`), the traffic moves once per slot (:mod:`.sim`), and
the camera renders the ego's view (:mod:`.camera`, :mod:`.weather`).

Reward (for gymnasium use only; the scorer ignores it): route progress in the slot [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pymunk

from tocd_bench.base import (
    Action,
    Event,
    Measurements,
    Observation,
    PluginConfig,
    StepInfo,
    World,
)
from tocd_bench.registry import register_world

from . import camera as cam
from .privileged import ActorState, LightState, PrivilegedState
from .routes import N_FIXED, RoutePlan, plan_route
from .sim import (
    CAR_LENGTH,
    CAR_WIDTH,
    LIGHT_NAMES,
    PED_SIZE,
    RED,
    Traffic,
    TrafficParams,
    boxes_overlap,
    crossed_lines,
)
from .towns import LANE_WIDTH, get_town, town_names
from .vehicle import STATIC_TYPE, EgoVehicle, VehicleParams
from .weather import WEATHERS, WeatherEffects

__all__ = [
    "ActorState",
    "CameraConfig",
    "LightState",
    "PrivilegedState",
    "PymunkTown",
    "PymunkTownConfig",
]

VERSION = "1"  # bump whenever episodes would change


@dataclass
class CameraConfig:
    """Ego camera. The paper's size is ``height=256 width=900``."""

    height: int = 96  # [px]
    width: int = 256  # [px]
    mode: str = "forward"  # "forward" (ego view) or "topdown" (ego-centred map view)
    fov: float = 100.0  # [deg] horizontal field of view
    mount_height: float = 1.8  # [m] above the road
    mount_forward: float = 0.5  # [m] ahead of the ego centre
    pitch: float = 8.0  # [deg] downward tilt
    max_distance: float = 80.0  # [m] actors and lights drawn up to here
    map_ppm: float = 10.0  # [px/m] resolution of the pre-rendered town map
    topdown_range: float = 40.0  # [m] width of the top-down view


@dataclass
class PymunkTownConfig(PluginConfig):
    """Configuration of ``pymunk_town`` (densities are per town)."""

    n_vehicles: int = 20  # moving NPC vehicles
    n_pedestrians: int = 20
    n_parked: int = 15  # parked cars at the kerb (static obstacles)
    speed_limit: float = 8.0  # [m/s] NPC cruise speeds are 0.7..1.0 of it
    substeps: int = 4  # ego physics sub-steps per slot
    light_green: float = 6.0  # [s] green per approach
    light_yellow: float = 2.0  # [s]
    light_all_red: float = 1.5  # [s] clearance after each approach
    ped_cross_rate: float = 0.03  # [1/s] rate at which a walking pedestrian starts crossing
    ped_clearance: float = 12.0  # [m] no crossing starts with a vehicle this close
    goal_radius: float = 3.0  # [m] the episode ends within this distance of the route end
    train_routes: int = 1000  # route ids 0..train_routes-1 exist in training towns
    camera: CameraConfig = field(default_factory=CameraConfig)


EGO_RADIUS = math.hypot(CAR_LENGTH, CAR_WIDTH) / 2  # [m]
CONTACT_MEMORY = 20  # [slots] a contact must pause this long before it counts again
TARGET_MIN = 4.0  # [m] the target point is the first coarse node at least this far ahead


@register_world("pymunk_town", config=PymunkTownConfig)
class PymunkTown(World):
    """2D towns on pymunk: ego car, NPC traffic, pedestrians, lights, OpenCV camera."""

    def __init__(self, cfg: PymunkTownConfig) -> None:
        super().__init__(cfg)
        self.cfg: PymunkTownConfig = cfg
        c = cfg.camera
        if c.mode not in ("forward", "topdown"):
            raise ValueError(f"unknown camera mode {c.mode!r}; choose from ['forward', 'topdown']")
        self._cameras: dict[str, cam.Camera] = {}
        self._routes: dict[tuple[str, int], RoutePlan] = {}

    # ------------------------------------------------------------------ catalogue
    def towns(self, split: Literal["train", "test"]) -> list[str]:
        return town_names(split)

    def weathers(self) -> list[str]:
        return list(WEATHERS)

    def routes(self, town: str) -> list[int]:
        n = self.cfg.train_routes if town.startswith("train_") else N_FIXED
        return list(range(n))

    def version(self) -> str:
        return VERSION

    def route_plan(self, town: str, route: int) -> RoutePlan:
        """The (cached) route ``route`` of ``town``."""
        key = (town, route)
        if key not in self._routes:
            t = get_town(town)
            self._routes[key] = plan_route(t, route, t.spec.seed)
        return self._routes[key]

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, options: dict[str, Any]) -> tuple[Observation, dict[str, Any]]:
        options = {"town": "test_town05", "route": 0, "weather": "ClearNoon", **(options or {})}
        self.validate(options)
        cfg = self.cfg
        town = get_town(options["town"])
        self.town = town
        self.plan = plan = self.route_plan(options["town"], int(options["route"]))
        self.weather = WEATHERS[options["weather"]]
        ss = np.random.SeedSequence(int(seed))
        traffic_rng, camera_rng = (np.random.default_rng(s) for s in ss.spawn(2))
        self.camera_rng = camera_rng
        pts = plan.route.points
        start, heading = pts[0], math.atan2(*(pts[1] - pts[0])[::-1])
        self.traffic = Traffic(town, TrafficParams(
            cfg.n_vehicles, cfg.n_pedestrians, cfg.n_parked, cfg.speed_limit, cfg.light_green,
            cfg.light_yellow, cfg.light_all_red, cfg.ped_cross_rate, cfg.ped_clearance),
            traffic_rng, start)
        tr = self.traffic
        # physics: the ego and the parked cars (static boxes the ego cannot drive through)
        self.space = space = pymunk.Space()
        for (px, py), ph in zip(tr.parked_xy, tr.parked_heading, strict=True):
            cs, sn = math.cos(ph), math.sin(ph)
            hl, hw = CAR_LENGTH / 2, CAR_WIDTH / 2
            corners = [(px + a * cs - b * sn, py + a * sn + b * cs)
                       for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
            shape = pymunk.Poly(space.static_body, corners)
            shape.collision_type = STATIC_TYPE
            shape.friction = 0.5
            space.add(shape)
        self.ego = EgoVehicle(space, float(start[0]), float(start[1]), heading,
                              self.weather.friction, VehicleParams())
        # camera and weather
        cc = cfg.camera
        key = f"{town.name}"
        camera = self._cameras.get(key)
        if camera is None:
            self._cameras.clear()  # one town's camera (and map) at a time
            camera = cam.Camera(town, cc.height, cc.width, cc.mode, cc.fov, cc.mount_height,
                                cc.mount_forward, cc.pitch, cc.max_distance, cc.map_ppm,
                                cc.topdown_range)
            self._cameras[key] = camera
        self.camera = camera
        cone = camera.headlight_cone() if self.weather.headlights else None
        self.effects = WeatherEffects(self.weather, cc.height, cc.width, *camera.horizon(), cone,
                                      camera_rng)
        nv, npd, npk = len(tr.v_s), len(tr.p_s), len(tr.parked_xy)
        self.n_actors = (nv, npd, npk)
        length, width, height = cam.actor_sizes(nv, npd, npk)
        colour = np.concatenate([cam.CAR_COLOURS[tr.v_colour].reshape(-1, 3),
                                 np.tile(cam.PED_COLOUR, (npd, 1)),
                                 np.tile(cam.PARKED_COLOUR, (npk, 1))]).astype(np.int32)
        self._sizes = (length, width, height, colour)
        self._radius = np.hypot(length, width) / 2
        self._kinds = ["vehicle"] * nv + ["pedestrian"] * npd + ["parked"] * npk
        self._events_of = ["collision_vehicle"] * nv + ["collision_pedestrian"] * npd + [
            "collision_static"] * npk
        self._parked_states = [
            ActorState(nv + npd + 1 + k, "parked", tr.parked_xy[k].copy(),
                       float(tr.parked_heading[k]), np.zeros(2), CAR_LENGTH, CAR_WIDTH)
            for k in range(npk)]
        self.slot = 0
        self.route_index = 0
        self._contacts: dict[int, int] = {}
        self._ego_prev = start.astype(float).copy()
        self.light_state, self.light_ttc = tr.lights(0.0)
        obs, step = self._observe([])
        return obs, {"route": plan.route, "step": step}

    def step(self, action: Action) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        a = action.clipped()
        cfg = self.cfg
        tr = self.traffic
        self.ego.step(a.steer, a.throttle, a.brake, self.tau, cfg.substeps)
        x, y, h, vx, vy, _ = self.ego.state()
        ego_xy = np.array([x, y])
        self.slot += 1
        t = self.slot * self.tau
        self.light_state, self.light_ttc = tr.lights(t)
        tr.step(self.tau, self.light_state, ego_xy, np.array([vx, vy]), h)
        events = self._events(ego_xy, h)
        s_before = self.plan.s[self.route_index]
        obs, step = self._observe(events)
        reward = float(self.plan.s[self.route_index] - s_before)
        goal = self.plan.route.points[-1]
        terminated = bool(math.hypot(x - goal[0], y - goal[1]) < cfg.goal_radius)
        return obs, reward, terminated, False, {"step": step, "route": self.plan.route}

    # ------------------------------------------------------------------ internals
    def _all_actors(self) -> tuple[np.ndarray, np.ndarray]:
        tr = self.traffic
        xy = np.concatenate([tr.v_xy, tr.p_xy, tr.parked_xy])
        hd = np.concatenate([tr.v_heading, tr.p_heading, tr.parked_heading])
        return xy, hd

    def _events(self, ego_xy: np.ndarray, ego_h: float) -> list[Event]:
        events: list[Event] = []
        pos = (float(ego_xy[0]), float(ego_xy[1]))
        xy, hd = self._all_actors()
        d = xy - ego_xy
        near = np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 < (EGO_RADIUS + self._radius) ** 2)
        length, width = self._sizes[0], self._sizes[1]
        ego_box = (pos[0], pos[1], ego_h, CAR_LENGTH + 0.1, CAR_WIDTH + 0.1)
        for k in near:
            box = (float(xy[k, 0]), float(xy[k, 1]), float(hd[k]), float(length[k]),
                   float(width[k]))
            if not boxes_overlap(ego_box, box):
                continue
            aid = int(k) + 1
            last = self._contacts.get(aid)
            if last is None or self.slot - last > CONTACT_MEMORY:
                events.append(Event(self._events_of[k], self.slot, pos, aid))
            self._contacts[aid] = self.slot
        town = self.town
        if len(town.lights):
            crossed = crossed_lines(self._ego_prev, ego_xy, town.stop_lines, town.light_heading)
            for k in np.flatnonzero(crossed & (self.light_state == RED)):
                events.append(Event("red_light", self.slot, pos, int(k)))
        self._ego_prev = ego_xy
        return events

    def _progress(self, x: float, y: float) -> tuple[int, float]:
        """Route index reached (monotone, searched in a window ahead) and lateral offset [m]."""
        pts = self.plan.route.points
        i0 = self.route_index
        win = pts[i0:i0 + 40]
        d2 = (win[:, 0] - x) ** 2 + (win[:, 1] - y) ** 2
        j = i0 + int(np.argmin(d2))
        lat = math.sqrt(float(d2[j - i0]))
        for a, b in ((j - 1, j), (j, j + 1)):
            if a < 0 or b >= len(pts):
                continue
            ax, ay = pts[a]
            ex, ey = pts[b][0] - ax, pts[b][1] - ay
            den = ex * ex + ey * ey
            if den <= 0:
                continue
            t = ((x - ax) * ex + (y - ay) * ey) / den
            if 0.0 <= t <= 1.0:
                lat = min(lat, abs((x - ax) * ey - (y - ay) * ex) / math.sqrt(den))
        return j, lat

    def _observe(self, events: list[Event]) -> tuple[Observation, StepInfo]:
        x, y, h, vx, vy, speed = self.ego.state()
        plan = self.plan
        self.route_index, lat = self._progress(x, y)
        inside = lat <= LANE_WIDTH / 2
        if not inside and len(plan.junctions):
            j = plan.junctions
            inside = bool(np.any((j[:, 0] - x) ** 2 + (j[:, 1] - y) ** 2 < j[:, 2] ** 2))
        step = StepInfo((x, y), float(speed), bool(inside), events)
        # measurements: command of the next route point, target = next coarse node (ego frame)
        pts, cmds = plan.route.points, plan.route.commands
        i = min(self.route_index + 1, len(pts) - 1)
        s_here = plan.s[self.route_index]
        coarse = plan.coarse
        k = int(np.searchsorted(plan.s[coarse], s_here + TARGET_MIN))
        tgt = pts[coarse[min(k, len(coarse) - 1)]]
        c, s = math.cos(h), math.sin(h)
        dx, dy = tgt[0] - x, tgt[1] - y
        target = np.array([dx * c + dy * s, dx * s - dy * c], np.float32)
        meas = Measurements(float(speed), int(cmds[i]), target, self.slot)
        # camera
        xy, hd = self._all_actors()
        length, width, height, colour = self._sizes
        town = self.town
        scene = cam.Scene(xy, hd, length, width, height, colour, town.light_pole,
                          town.light_heading, self.light_state)
        self.effects.k = int(self.camera_rng.integers(1 << 30))
        image = self.camera.render((x, y, h), scene, self.effects)
        obs = Observation(image, meas, self._privileged(x, y, h, vx, vy))
        return obs, step

    def _privileged(self, x: float, y: float, h: float, vx: float, vy: float) -> PrivilegedState:
        tr, town, plan = self.traffic, self.town, self.plan
        nv, npd, _ = self.n_actors
        ego = ActorState(0, "ego", np.array([x, y]), h, np.array([vx, vy]), CAR_LENGTH,
                         CAR_WIDTH)
        vel = tr.v_speed[:, None] * np.stack([np.cos(tr.v_heading), np.sin(tr.v_heading)], 1)
        actors = [ActorState(k + 1, "vehicle", tr.v_xy[k], float(tr.v_heading[k]), vel[k],
                             CAR_LENGTH, CAR_WIDTH) for k in range(nv)]
        actors += [ActorState(nv + k + 1, "pedestrian", tr.p_xy[k], float(tr.p_heading[k]),
                              tr.p_vel[k], PED_SIZE, PED_SIZE) for k in range(npd)]
        actors += self._parked_states
        names, ttc = LIGHT_NAMES, self.light_ttc
        lights = {k: LightState(k, town.stop_lines[k], names[int(st)], float(ttc[k]))
                  for k, st in enumerate(self.light_state)}
        return PrivilegedState(self.slot, ego, plan.route, plan.s, self.route_index,
                               plan.lights, lights, actors, LANE_WIDTH, self.cfg.speed_limit)
