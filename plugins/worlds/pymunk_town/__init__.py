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

import cv2
import numpy as np
import pymunk

from tocd_bench.contract import (
    Action,
    Event,
    Measurements,
    Observation,
    PluginConfig,
    Route,
    StepInfo,
    VehicleSpec,
    World,
    register_world,
)

from . import camera as cam
from .privileged import ACTOR_KINDS, ActorList, ActorState, LightMap, LightState, PrivilegedState
from .routes import N_FIXED, RoutePlan, plan_route, section_of
from .sim import (
    CAR_LENGTH,
    CAR_WIDTH,
    LIGHT_NAMES,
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
    smooth: bool = False  # bilinear map sampling (nicer, ~2x slower ground); else nearest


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
    render_threads: int = 1  # OpenCV threads (process-wide); 1 is fastest for small frames
    camera: CameraConfig = field(default_factory=CameraConfig)


EGO_RADIUS = math.hypot(CAR_LENGTH, CAR_WIDTH) / 2  # [m]
CONTACT_MEMORY = 20  # [slots] a contact must pause this long before it counts again
TARGET_MIN = 4.0  # [m] the target point is the first coarse node at least this far ahead


@register_world("pymunk_town", config=PymunkTownConfig)
class PymunkTown(World):
    """2D towns on pymunk: ego car, NPC traffic, pedestrians, lights, OpenCV camera."""

    spans = True

    def __init__(self, cfg: PymunkTownConfig) -> None:
        super().__init__(cfg)
        ego = VehicleParams()
        self.vehicle = VehicleSpec(wheelbase=ego.lf + ego.lr, rear_axle=ego.lr,
                                   max_steer=ego.max_steer, length=ego.length, width=ego.width)
        self.cfg: PymunkTownConfig = cfg
        # OpenCV's thread pool costs more than it saves on 96x256 warps, and parallel
        # jobs (joblib) already use the cores
        cv2.setNumThreads(cfg.render_threads)
        c = cfg.camera
        if c.mode not in ("forward", "topdown"):
            raise ValueError(f"unknown camera mode {c.mode!r}; choose from ['forward', 'topdown']")
        self._cameras: dict[str, cam.Camera] = {}
        self._routes: dict[tuple[str, int, tuple[float, float] | None], RoutePlan] = {}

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

    def route_plan(self, town: str, route: int,
                   span: tuple[float, float] | None = None) -> RoutePlan:
        """The (cached) route ``route`` of ``town``, or its section ``span`` [m]."""
        key = (town, route, None if span is None else tuple(map(float, span)))
        if key not in self._routes:
            t = get_town(town)
            whole = self._routes.get((town, route, None)) or plan_route(t, route, t.spec.seed)
            self._routes[(town, route, None)] = whole
            self._routes[key] = whole if span is None else section_of(t, whole, *key[2])
        return self._routes[key]

    def route(self, town: str, route: int) -> Route:
        return self.route_plan(town, route).route

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, options: dict[str, Any]) -> tuple[Observation, dict[str, Any]]:
        options = {"town": "test_town05", "route": 0, "weather": "ClearNoon", **(options or {})}
        self.validate(options)
        cfg = self.cfg
        town = get_town(options["town"])
        self.town = town
        self.plan = plan = self.route_plan(options["town"], int(options["route"]),
                                           options.get("span"))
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
        key = town.name
        camera = self._cameras.get(key)
        if camera is None:
            self._cameras.clear()  # one town's camera (and map) at a time
            camera = cam.Camera(town, cc.height, cc.width, cc.mode, cc.fov, cc.mount_height,
                                cc.mount_forward, cc.pitch, cc.max_distance, cc.map_ppm,
                                cc.topdown_range, cc.smooth)
            self._cameras[key] = camera
        self.camera = camera
        cone = camera.headlight_cone() if self.weather.headlights else None
        self.effects = WeatherEffects(self.weather, cc.height, cc.width, *camera.horizon(), cone,
                                      camera_rng)
        nv, npd, npk = tr.nv, tr.np_, len(tr.parked_pos)
        self.n_actors = (nv, npd, npk)
        length, width, height, corners, colours = cam.actor_shapes(nv, npd, npk, tr.v_colour)
        self._shape = (length, width, height, corners, colours)
        self._lamps = nv if self.weather.headlights else 0
        mh = cfg.camera.mount_height
        self._up = np.stack([np.full(len(height), -mh), height - mh], 1)
        self._radius = np.hypot(length, width) / 2 + EGO_RADIUS
        self._events_of = ["collision_vehicle"] * nv + ["collision_pedestrian"] * npd + [
            "collision_static"] * npk
        self._actor_size = np.stack([length, width], 1)
        self._actor_kind = np.repeat(np.arange(3, dtype=np.int8), [nv, npd, npk])
        self._actor_kinds = [ACTOR_KINDS[k] for k in self._actor_kind]
        self._stop_mid = town.stop_lines.mean(1) @ np.array([1.0, 1j]) if len(town.lights) \
            else np.zeros(0, complex)
        self._route_c = pts[:, 0] + 1j * pts[:, 1]
        self._junction_c = plan.junctions[:, 0] + 1j * plan.junctions[:, 1]
        self.slot = 0
        self.route_index = 0
        self._contacts: dict[int, int] = {}
        self._ego_prev = start.astype(float).copy()
        self.light_state, self.light_ttc = tr.lights(0.0)
        self._poses = self._actor_poses()
        obs, step = self._observe([])
        return obs, {"route": plan.route, "step": step}

    def step(self, action: Action) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        cfg = self.cfg
        tr = self.traffic
        # clip like Action.clipped(), in plain floats (numpy scalars cost more per call)
        steer = min(max(float(action.steer), -1.0), 1.0)
        throttle = min(max(float(action.throttle), 0.0), 1.0)
        brake = min(max(float(action.brake), 0.0), 1.0)
        self.ego.step(steer, throttle, brake, self.tau, cfg.substeps)
        x, y, h, vx, vy, _ = self.ego.state()
        self.slot += 1
        self.light_state, self.light_ttc = tr.lights(self.slot * self.tau)
        tr.step(self.tau, complex(x, y), complex(vx, vy), complex(math.cos(h), math.sin(h)))
        self._poses = self._actor_poses()
        events = self._events(x, y, h)
        s_before = self.plan.s[self.route_index]
        obs, step = self._observe(events)
        reward = float(self.plan.s[self.route_index] - s_before)
        goal = self.plan.route.points[-1]
        terminated = bool(math.hypot(x - goal[0], y - goal[1]) < cfg.goal_radius)
        return obs, reward, terminated, False, {"step": step, "route": self.plan.route}

    # ------------------------------------------------------------------ internals
    def _actor_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """``[M]`` complex positions and unit directions: NPCs, pedestrians, parked cars."""
        tr = self.traffic
        return (np.concatenate([tr.v_pos, tr.p_pos, tr.parked_pos]),
                np.concatenate([tr.v_dir, tr.p_face, tr.parked_dir]))

    def _events(self, x: float, y: float, h: float) -> list[Event]:
        events: list[Event] = []
        pos = (x, y)
        ego = complex(x, y)
        apos, adir = self._poses
        near = np.flatnonzero(np.abs(apos - ego) < self._radius)
        if len(near):
            length, width = self._shape[0], self._shape[1]
            ego_box = (x, y, h, CAR_LENGTH + 0.1, CAR_WIDTH + 0.1)
            for k in near.tolist():
                box = (apos[k].real, apos[k].imag, float(np.angle(adir[k])), float(length[k]),
                       float(width[k]))
                if not boxes_overlap(ego_box, box):
                    continue
                aid = k + 1
                last = self._contacts.get(aid)
                if last is None or self.slot - last > CONTACT_MEMORY:
                    events.append(Event(self._events_of[k], self.slot, pos, aid))
                self._contacts[aid] = self.slot
        town = self.town
        ego_xy = np.array(pos)
        # a stop line is at most half a lane (plus one slot of motion) from a crossing ego
        moved = ego_xy[0] != self._ego_prev[0] or ego_xy[1] != self._ego_prev[1]
        close = np.flatnonzero(np.abs(self._stop_mid - ego) < 4.0) if moved else ()
        if len(close):
            crossed = crossed_lines(self._ego_prev, ego_xy, town.stop_lines[close],
                                    town.light_heading[close])
            for k in close[crossed & (self.light_state[close] == RED)].tolist():
                events.append(Event("red_light", self.slot, pos, k))
        self._ego_prev = ego_xy
        return events

    def _progress(self, x: float, y: float) -> tuple[int, float]:
        """Route index reached (monotone, searched in a window ahead) and lateral offset [m]."""
        pts = self.plan.route.points
        i0 = self.route_index
        d = np.abs(self._route_c[i0:i0 + 40] - complex(x, y))
        k = int(np.argmin(d))
        j = i0 + k
        lat = float(d[k])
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
        junction = bool(np.any(np.abs(self._junction_c - complex(x, y)) < plan.junctions[:, 2]))
        # CARLA's OutsideRouteLanesTest: inside the route's lane, or in a junction it crosses
        inside = lat <= LANE_WIDTH / 2 or junction
        step = StepInfo((x, y), float(speed), bool(inside), events)
        # measurements: command of the next route point, target = next coarse node (ego frame)
        pts, cmds = plan.route.points, plan.route.commands
        i = min(self.route_index + 1, len(pts) - 1)
        coarse = plan.coarse
        k = int(np.searchsorted(plan.coarse_s, plan.s[self.route_index] + TARGET_MIN))
        target_index = int(coarse[min(k, len(coarse) - 1)])
        tgt = pts[target_index]
        c, s = math.cos(h), math.sin(h)
        dx, dy = tgt[0] - x, tgt[1] - y
        target = np.array([dx * c + dy * s, dx * s - dy * c], np.float32)
        meas = Measurements(float(speed), int(cmds[i]), target, self.slot)
        # camera
        apos, adir = self._poses
        corners, colours = self._shape[3], self._shape[4]
        scene = cam.Scene(apos, adir, corners, self._up, colours, self.light_state, self._lamps)
        self.effects.k = int(self.camera_rng.integers(1 << 30))
        image = self.camera.render((x, y, h), scene, self.effects)
        obs = Observation(image, meas,
                          self._privileged(x, y, h, vx, vy, junction, target_index))
        return obs, step

    def _privileged(self, x: float, y: float, h: float, vx: float, vy: float,
                    junction: bool, target_index: int) -> PrivilegedState:
        tr, town, plan = self.traffic, self.town, self.plan
        npk = self.n_actors[2]
        ego = ActorState(0, "ego", np.array([x, y]), h, np.array([vx, vy]), CAR_LENGTH,
                         CAR_WIDTH)
        apos, adir = self._poses
        position = _xy(apos)
        velocity = _xy(np.concatenate([tr.v_speed * tr.v_dir, tr.p_cvel, np.zeros(npk)]))
        heading = np.angle(adir)
        actors = ActorList(self._actor_kinds, position, velocity, heading, self._actor_size)
        names = [LIGHT_NAMES[q] for q in self.light_state.tolist()]
        lights = LightMap(town.stop_lines, names, self.light_ttc.copy())  # frames wait in queues
        return PrivilegedState(
            self.slot, ego, plan.route, plan.s, self.route_index, plan.lights, lights, actors,
            LANE_WIDTH, self.cfg.speed_limit, position, velocity, heading, self._actor_size,
            self._actor_kind, junction, target_index)


def _xy(c: np.ndarray) -> np.ndarray:
    return np.stack([c.real, c.imag], axis=1)
