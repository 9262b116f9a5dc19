"""Privileged expert: the autopilot that plays the paper's Roach expert and labels training data.

It reads the world's privileged state (route, actors, lights) and drives with

* **lateral control**: the Stanley law on the route polyline at the front axle,
  ``delta = heading error + atan(k e / (v + v_soft))`` (the cross-track term
  weakens with speed), converted to ``steer`` through the vehicle's maximum
  steering angle. Unlike pure pursuit it does not cut corners, and a car that
  cuts corners or drifts out of a turn touches the cars parked at the kerb
  (0.8 m of lateral room in ``pymunk_town``);
* **longitudinal control**: a PID on a target speed. The target comes from a
  speed profile along the route ahead, the minimum of the speed limit, a
  curvature limit ``sqrt(a_lat / kappa)`` and comfortable-deceleration ramps
  ``v^2 <= v_c^2 + 2 a_comf (s_c - s)`` towards every constraint point
  ``(s_c, v_c)``: red (and stoppable yellow) lights on the route, pedestrians in
  or predicted to enter its path, vehicles ahead (time gap + minimum gap) and
  parked cars that block the lane. Actors are extrapolated at constant
  velocity (pedestrians ``prediction_time``, vehicles ``vehicle_prediction_time``
  ahead); one predicted to cross the path is yielded to only if the ego, timed
  on its own speed profile, would be at the crossing point while the actor is
  there (``clear_time`` margin either side). Stopping for a pedestrian it could
  pass in front of would leave the ego standing in the walker's way.

After every :meth:`ExpertAgent.act` the agent stores an :class:`ExpertPlan` in
``last_plan``: the action, the positions it expects to reach at the next
``plan_slots`` slots (ego frame, x forward, y right [m]), its target speed, and the
scene facts it read off the privileged state (:data:`AFFORDANCES`), which a student
that sees only the camera frame may learn to predict as auxiliary targets.
Everything is deterministic.
"""

from __future__ import annotations

import bisect
import math
import operator
from dataclasses import dataclass, field

import numpy as np

from tocd_bench.contract import Action, Agent, EdgeObservation, PluginConfig, Route, register_agent

from .._control import SpeedGains, SpeedPid
from .labels import AFFORDANCES, ExpertPlan

_ACTOR_FIELDS = operator.attrgetter("position", "velocity", "heading", "length", "width")
_MAX_VEHICLE_SPEED, _MAX_PEDESTRIAN_SPEED = 15.0, 2.5  # [m/s] bounds for the reach pre-filter
_ROUTE_PAD = 80.0  # [m] straight extension past the goal, so that previews never run out
_EPS = 1e-6
@dataclass
class ExpertConfig(PluginConfig):
    """Expert parameters (defaults tuned on the ``pymunk_town`` training towns)."""

    # lateral: Stanley on the front axle
    stanley_gain: float = 1.5  # [1/s] cross-track gain k: atan(k e / (v + v_soft))
    stanley_soft: float = 1.0  # [m/s] v_soft, keeps the cross-track term finite at standstill
    heading_preview: float = 0.1  # [s] path heading read this far ahead (control lag)
    # speed profile
    speed_factor: float = 1.0  # [-] cruise speed as a fraction of the speed limit
    lateral_accel: float = 2.0  # [m/s^2] comfortable lateral acceleration in turns
    curvature_window: float = 4.0  # [m] arc length over which route curvature is averaged
    comfort_decel: float = 2.5  # [m/s^2] deceleration of every stop ramp
    plan_accel: float = 1.5  # [m/s^2] acceleration assumed by the planned waypoints
    yellow_decel: float = 3.5  # [m/s^2] stop for yellow only if this suffices
    horizon: float = 50.0  # [m] route preview length
    speed_preview: float = 0.3  # [s] target speed read this far ahead, to cover control lag
    stop_speed: float = 0.8  # [m/s] targets below this mean "stand still"
    start_speed: float = 1.5  # [m/s] a standing ego drives off only for targets above this
    # constraints
    stop_line_margin: float = 1.0  # [m] front bumper to the stop line when stopped
    time_gap: float = 1.2  # [s] time gap to a lead vehicle
    min_gap: float = 3.0  # [m] bumper-to-bumper gap at standstill (vehicles, parked cars)
    gap_gain: float = 0.5  # [1/s] speed reduction per metre of gap deficit
    pedestrian_margin: float = 3.0  # [m] front bumper to a pedestrian's path when stopped
    lateral_margin: float = 0.4  # [m] clearance added to the half widths for "in path"
    road_band: float = 3.0  # [m] route to a pedestrian's edge for ped_road (the kerb: 3.75)
    prediction_time: float = 6.0  # [s] how far ahead pedestrians' motion is extrapolated
    vehicle_prediction_time: float = 2.0  # [s] the same for vehicles (lanes curve)
    prediction_steps: int = 13  # [-] samples of [0, prediction_time], including t = 0
    clear_time: float = 0.5  # [s] margin between the ego and a crossing actor, before or after
    commit_decel: float = 5.0  # [m/s^2] harder braking than this to yield means "pass instead"
    # longitudinal PID on speed error [m/s]
    speed: SpeedGains = field(default_factory=SpeedGains)
    brake_gain: float = 1.0  # [-] brake per unit of negative PID output
    max_throttle: float = 0.8  # [-]
    # plan
    plan_slots: int = 40  # [-] future slots covered by the planned waypoints


@dataclass
class _Crossing:
    """An actor predicted to cross the path ahead (arc lengths of the ego centre [m])."""

    stop_at: float  # where the ego stops to yield
    touch: float  # where the ego's front would touch the actor's footprint
    clear: float  # where the ego's rear is past it
    t_enter: float  # [s] earliest time the actor may be in the path
    t_in: float  # [s] first predicted sample in the path
    t_exit: float  # [s] time it is out again (inf: beyond the prediction)
    label: str


class _RouteCache:
    """Per-episode route arrays: points padded past the goal, arc length, tangents, curve limit.

    Scalar look-ups (projection, look-ahead point) use the Python-list copies:
    ``bisect`` on a list is far cheaper than a NumPy call on one element.
    """

    def __init__(self, route: Route, lateral_accel: float, window: float) -> None:
        pts = np.asarray(route.points, dtype=np.float64)
        seg = np.diff(pts, axis=0)
        keep = np.concatenate([[True], np.linalg.norm(seg, axis=1) > _EPS])
        pts = pts[keep]
        self._index = (np.cumsum(keep) - 1).tolist()  # route point -> point kept here
        seg = np.diff(pts, axis=0)
        last = seg[-1] / np.linalg.norm(seg[-1])
        pts = np.concatenate([pts, pts[-1] + last * np.arange(1.0, _ROUTE_PAD + 1.0)[:, None]])
        seg = np.diff(pts, axis=0)
        ds = np.linalg.norm(seg, axis=1)
        self.points = pts  # [N, 2]
        self.s = np.concatenate([[0.0], np.cumsum(ds)])  # [N]
        tan = seg / ds[:, None]
        self.tangent = np.concatenate([tan, tan[-1:]])  # [N, 2] forward unit tangent
        self.normal = self.tangent[:, ::-1] * np.array([-1.0, 1.0])  # [N, 2] left unit normal
        self.sq_norm = np.einsum("ij,ij->i", pts, pts)  # [N] |p|^2 [m^2]
        heading = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
        self.heading = heading.tolist()  # [N-1] per segment [rad]
        self.s_mid = (0.5 * (self.s[:-1] + self.s[1:])).tolist()  # [N-1] segment middles [m]
        # turning per point, averaged over `window` metres, is the curvature [1/m]
        dtheta = np.concatenate([[0.0], np.diff(heading), [0.0]])
        spacing = max(float(np.median(ds)), 0.1)
        k = max(int(round(window / spacing)), 1)
        kappa = np.abs(np.convolve(dtheta, np.ones(k) / (k * spacing), mode="same"))
        self.v2_curve = lateral_accel / np.maximum(kappa, _EPS)  # [N] (m/s)^2
        self._cruise2 = -1.0
        self.s_list = self.s.tolist()
        self.px, self.py = pts[:, 0].tolist(), pts[:, 1].tolist()
        self.tx, self.ty = self.tangent[:, 0].tolist(), self.tangent[:, 1].tolist()

    def caps(self, cruise2: float) -> tuple[np.ndarray, np.ndarray]:
        """``[N]`` squared-speed cap min(cruise^2, curve limit) and which of the two binds
        (0 cruise, 1 curve), kept while the cruise speed stays the same."""
        if cruise2 != self._cruise2:
            self._cruise2 = cruise2
            self.v2cap = np.minimum(self.v2_curve, cruise2)
            self.cap_why = (self.v2_curve < cruise2).astype(np.int8)
        return self.v2cap, self.cap_why

    def index_of(self, route_index: int) -> int:
        """The point kept here for point ``route_index`` of the world's route."""
        return self._index[min(max(route_index, 0), len(self._index) - 1)]

    def heading_at(self, s: float) -> float:
        """Route heading [rad] at arc length ``s`` [m], interpolated between segment middles
        (unwrapped, so it is smooth through the polyline's vertices)."""
        mid = self.s_mid
        i = min(max(bisect.bisect_right(mid, s) - 1, 0), len(mid) - 2)
        w = min(max((s - mid[i]) / (mid[i + 1] - mid[i]), 0.0), 1.0)
        return self.heading[i] + w * (self.heading[i + 1] - self.heading[i])

    def _project(self, x: float, y: float, hint: int) -> tuple[float, int, float, float]:
        s_list, px, py, tx, ty = self.s_list, self.px, self.py, self.tx, self.ty
        best, best_i, best_along = math.inf, 0, 0.0
        for i in range(max(hint - 2, 0), min(hint + 4, len(s_list) - 1)):
            dx, dy = x - px[i], y - py[i]
            along = min(max(dx * tx[i] + dy * ty[i], 0.0), s_list[i + 1] - s_list[i])
            ox, oy = dx - along * tx[i], dy - along * ty[i]
            d = ox * ox + oy * oy
            if d < best:
                best, best_i, best_along = d, i, along
        dx, dy = x - px[best_i], y - py[best_i]
        return s_list[best_i] + best_along, best_i, dx, dy

    def locate(self, x: float, y: float, hint: int) -> tuple[float, int]:
        """Arc length [m] of the projection of ``(x, y)`` on the route near point ``hint``,
        and the index of the segment it falls on."""
        s, i, _, _ = self._project(x, y, hint)
        return s, i

    def frenet(self, x: float, y: float, hint: int) -> tuple[float, float]:
        """Arc length [m] and signed lateral offset [m] (> 0 left of the route) of ``(x, y)``."""
        s, i, dx, dy = self._project(x, y, hint)
        return s, self.tx[i] * dy - self.ty[i] * dx


@register_agent("expert", config=ExpertConfig)
class ExpertAgent(Agent):
    """Privileged autopilot: Stanley steering + PID on a constraint-aware speed profile.

    ``last_plan`` (an :class:`ExpertPlan`) describes the latest :meth:`act`; it is
    computed on first access, so that evaluation runs never pay for it. The expert
    drives from the state at the frame's capture slot and does not compensate the
    delay (``obs.delay``): it is the zero-delay reference and the data labeller.
    """

    consumes = frozenset({"privileged"})
    affordances = AFFORDANCES  # what each plan's ``affordances`` holds (collect records it)

    def __init__(self, cfg: ExpertConfig) -> None:
        super().__init__(cfg)
        self.cfg: ExpertConfig = cfg
        self._route: _RouteCache | None = None
        self._route_key: int | None = None
        self._t = np.linspace(0.0, cfg.prediction_time, max(cfg.prediction_steps, 1))
        self._reset_state()

    def _reset_state(self) -> None:
        # on the bound world's slot length: PID time step and plan spacing
        self._pid = SpeedPid(self.cfg.speed, self.tau)
        self._plan_t = self.tau * np.arange(1, self.cfg.plan_slots + 1)
        self._holding = False  # standing still on full brake
        self._yellow: dict[int, bool] = {}  # light id -> stop decision of this yellow phase
        self._plan: ExpertPlan | None = None
        self._plan_inputs: tuple | None = None

    def reset(self, route: Route) -> None:
        self._reset_state()
        self._set_route(route)

    def _set_route(self, route: Route) -> None:
        self._route = _RouteCache(route, self.cfg.lateral_accel, self.cfg.curvature_window)
        self._route_key = id(route.points)

    @property
    def last_plan(self) -> ExpertPlan | None:
        """The plan behind the latest :meth:`act` (``None`` before the first)."""
        if self._plan is None and self._plan_inputs is not None:
            self._plan = self._make_plan(*self._plan_inputs)
        return self._plan

    # ------------------------------------------------------------------ main

    def act(self, obs: EdgeObservation) -> Action:
        """Drive one slot from ``obs.privileged`` (a ``PrivilegedState``).

        Input
        -----
        obs : EdgeObservation
            ``privileged`` must be the world's privileged state at the frame's capture slot.

        Output
        ------
        Action
            Steer in [-1, 1], throttle and brake in [0, 1].
        """
        p = obs.privileged
        if p is None:
            raise ValueError("the expert needs the privileged world state (obs.privileged)")
        if self._route is None or self._route_key != id(p.route.points):
            self._set_route(p.route)
        cfg, r = self.cfg, self._route
        ego = p.ego
        ex, ey = float(ego.position[0]), float(ego.position[1])
        ch, sh = math.cos(ego.heading), math.sin(ego.heading)
        speed = max(float(ego.velocity[0]) * ch + float(ego.velocity[1]) * sh, 0.0)
        half_len, half_wid = 0.5 * ego.length, 0.5 * ego.width

        s_ego, i0 = r.locate(ex, ey, r.index_of(int(p.route_index)))
        # route window: the ego's segment start to `horizon` ahead
        i1 = min(bisect.bisect_right(r.s_list, s_ego + cfg.horizon) + 1, len(r.s_list))
        ws, wsl = r.s[i0:i1], r.s_list[i0:i1]

        # ---- speed profile: caps per window point, then ramps towards constraints
        cruise2 = (cfg.speed_factor * float(p.speed_limit)) ** 2
        v2cap, why = r.caps(cruise2)
        v2cap, why = v2cap[i0:i1], why[i0:i1]  # views: `_profile` copies before writing
        cons: list[tuple[float, float, str]] = []  # (s_c [m], v_c [m/s], reason)
        self._scene = [cfg.horizon, 0.0, cfg.horizon, 0.0, *[cfg.horizon] * 3]  # AFFORDANCES
        self._light_constraints(p, s_ego, speed, half_len, cons)
        if p.actors:
            crossings: list[_Crossing] = []
            self._actor_constraints(p, s_ego, speed, half_len, half_wid, i0, i1, cons,
                                    crossings)
            if crossings:
                self._yield(crossings, s_ego, speed, math.sqrt(cruise2), ws, wsl, v2cap, why,
                            cons)
        v2prof, ramp, why, labels = self._profile(ws, wsl, v2cap, why, cons)
        target, reason = self._target(s_ego, speed, wsl, v2prof, ramp, why, labels)

        # ---- lateral: Stanley, i.e. heading error + atan(k e / (v + v_soft)) at the front
        # axle; exact on arcs (no corner cutting), which keeps clear of kerb-side cars
        vehicle = self.require_vehicle()
        front = vehicle.wheelbase - vehicle.rear_axle
        s_front, left = r.frenet(ex + front * ch, ey + front * sh, i0)
        heading_err = r.heading_at(s_front + cfg.heading_preview * speed) - ego.heading
        heading_err = (heading_err + math.pi) % (2.0 * math.pi) - math.pi
        delta = heading_err - math.atan(cfg.stanley_gain * left / (speed + cfg.stanley_soft))
        steer = min(max(-delta / vehicle.max_steer, -1.0), 1.0)  # delta > 0 is CCW

        # ---- longitudinal: PID on the speed error, full brake to hold a standstill
        # (the hysteresis between stop_speed and start_speed keeps it from creeping
        # towards a stop point in throttle/brake flickers, which would be poor labels)
        if self._holding:
            self._holding = target < cfg.start_speed
        else:
            self._holding = target < cfg.stop_speed and speed < cfg.stop_speed
        err = target - speed
        if self._holding:
            self._pid.reset()
            target, v2prof = 0.0, np.zeros_like(v2prof)  # the plan says "stay" too
            action = Action(steer=steer, throttle=0.0, brake=1.0)
        else:
            u = self._pid(err)
            if u >= 0.0:
                action = Action(steer=steer, throttle=min(u, cfg.max_throttle), brake=0.0)
            else:
                action = Action(steer=steer, throttle=0.0, brake=min(-u * cfg.brake_gain, 1.0))

        self._plan = None
        self._plan_inputs = (action, s_ego, speed, target, reason, ws, v2prof, ex, ey, ch, sh,
                             self._scene)
        return action

    # ------------------------------------------------------------------ constraints

    def _light_constraints(self, p, s_ego: float, speed: float, half_len: float,
                           cons: list[tuple[float, float, str]]) -> None:
        """Stop points before red lights, and before yellow ones it can stop for comfortably."""
        cfg = self.cfg
        front = s_ego + half_len
        first = True
        for s_line, lid in p.route_lights:
            if s_line < front - 0.5:
                continue  # already across (a little overlap still counts as at the line)
            if s_line > s_ego + cfg.horizon:
                break
            light = p.lights[lid]
            if light.state == "yellow":
                # decided once per yellow phase: re-deciding while braking would flip to "go"
                stop = self._yellow.get(lid)
                if stop is None:
                    dist = s_line - cfg.stop_line_margin - front
                    need = speed * speed / (2.0 * dist) if dist > 0 else math.inf
                    reach = (s_line - front) < speed * float(light.time_to_change)
                    stop = need <= cfg.yellow_decel or not reach
                    self._yellow[lid] = stop
            else:
                self._yellow.pop(lid, None)
                stop = light.state == "red"
            if first:
                self._scene[0:2] = [s_line - front, float(stop)]
                first = False
            if stop:
                cons.append((s_line - cfg.stop_line_margin - half_len, 0.0, "light"))

    def _actor_constraints(self, p, s_ego: float, speed: float, half_len: float,
                           half_wid: float, i0: int, i1: int,
                           cons: list[tuple[float, float, str]],
                           crossings: list[_Crossing]) -> None:
        """Constraints from actors in the path now; crossings of actors predicted to enter it.

        Every actor is extrapolated at constant velocity (parked cars have none) to
        ``prediction_steps`` times in ``[0, prediction_time]``; each sample is projected
        on the nearest window point, giving its arc length and lateral offset.
        """
        cfg, r = self.cfg, self._route
        actors = p.actors
        if p.actor_position is not None:  # the world's stacked arrays
            pos, vel_all, hdg_all, size = (p.actor_position, p.actor_velocity, p.actor_heading,
                                           p.actor_size)
            kinds = [p.actor_kinds[c] for c in p.actor_kind.tolist()]
        else:
            kinds = [a.kind for a in actors]
            pos_, vel_, hdg_, len_, wid_ = zip(*map(_ACTOR_FIELDS, actors), strict=True)
            pos = np.array(pos_, dtype=np.float64)  # [M, 2]
            vel_all = np.array(vel_, dtype=np.float64)  # [M, 2]
            hdg_all = np.array(hdg_, dtype=np.float64)  # [M]
            size = np.stack([len_, wid_], axis=1).astype(np.float64)  # [M, 2] length, width
        # only actors that can come within reach of the window matter; the window lies
        # within half its arc length of its chord's midpoint
        wpts = r.points[i0:i1]
        d = pos - 0.5 * (wpts[0] + wpts[-1])
        radius = (0.5 * (r.s_list[i1 - 1] - r.s_list[i0]) + half_wid + cfg.lateral_margin
                  + float(size.max())
                  + max(cfg.prediction_time * _MAX_PEDESTRIAN_SPEED,
                        cfg.vehicle_prediction_time * _MAX_VEHICLE_SPEED))
        near = np.flatnonzero(np.einsum("ij,ij->i", d, d) < radius * radius)
        if not len(near):
            return
        vel = vel_all[near]  # [m, 2]
        kind = [kinds[n] for n in near.tolist()]
        samples = pos[near, None, :] + vel[:, None, :] * self._t[None, :, None]  # [m, T, 2]
        m, nt = len(near), len(self._t)
        flat = samples.reshape(-1, 2)  # [m*T, 2]
        # nearest window point: argmin |w|^2 - 2 f.w (|f|^2 is the same along a row)
        j = np.argmin(r.sq_norm[i0:i1] - 2.0 * (flat @ wpts.T), axis=1)
        rel = flat - wpts[j]
        tj, nj = r.tangent[i0:i1][j], r.normal[i0:i1][j]
        along = np.einsum("ij,ij->i", rel, tj).reshape(m, nt)
        lat = np.einsum("ij,ij->i", rel, nj).reshape(m, nt)
        s_proj = r.s[i0:i1][j].reshape(m, nt) + along
        # footprint half extents across and along the route (actor heading vs. tangent)
        hdg = hdg_all[near]
        hv = np.stack([np.cos(hdg), np.sin(hdg)], axis=1)[:, None, :]  # [m, 1, 2]
        cs = np.abs((hv * tj.reshape(m, nt, 2)).sum(axis=2))
        sn = np.abs((hv * nj.reshape(m, nt, 2)).sum(axis=2))
        ln, wd = size[near, 0:1], size[near, 1:2]
        across = 0.5 * (ln * sn + wd * cs)
        lengthwise = 0.5 * (ln * cs + wd * sn)
        # |along| bound: a sample beyond the window's ends projects onto an end point
        ahead = (np.abs(along) < 2.0) & (s_proj > s_ego)  # [m, T]
        walker = np.array([k == "pedestrian" for k in kind])  # [m]
        horizon = np.where(walker, cfg.prediction_time, cfg.vehicle_prediction_time)  # [m] [s]
        inside = (ahead & (np.abs(lat) < half_wid + across + cfg.lateral_margin)
                  & (self._t <= horizon[:, None]))
        now = inside[:, 0]
        rear = s_proj - lengthwise - half_len  # [m, T] where the ego's centre may go at most
        on_road = walker & ahead[:, 0] & (np.abs(lat[:, 0]) < cfg.road_band + across[:, 0])
        if on_road.any():
            self._scene[6] = min(self._scene[6], float(rear[on_road, 0].min()) - s_ego)
        for i in np.flatnonzero(now).tolist():
            if kind[i] == "pedestrian":
                cons.append((float(rear[i, 0]) - cfg.pedestrian_margin, 0.0, "pedestrian"))
                self._scene[4] = min(self._scene[4], float(rear[i, 0]) - s_ego)
                self._scene[5] = min(self._scene[5], self._scene[4])
                continue
            # follow a vehicle at its speed along the route; parked cars stand still
            moving = kind[i] == "vehicle"
            v_lead = max(float(vel[i] @ tj[i * nt]), 0.0) if moving else 0.0
            if moving and float(rear[i, 0]) - s_ego < self._scene[2]:
                self._scene[2:4] = [float(rear[i, 0]) - s_ego, v_lead]
            why = "vehicle" if moving else "static"
            gap = float(rear[i, 0]) - s_ego - cfg.min_gap - cfg.time_gap * speed
            if gap >= 0.0:
                cons.append((s_ego + gap, v_lead, why))
            else:  # closer than wished: drop below its speed to open the gap again
                cons.append((s_ego, max(v_lead + cfg.gap_gain * gap, 0.0), why))
        # not in the path now but predicted to cross it ahead: candidates for yielding
        t = self._t
        last = len(t) - 1
        for i in np.flatnonzero(~now & inside.any(axis=1)).tolist():
            row = inside[i]
            k = int(np.argmax(row))  # first sample in the path
            k_out = last - int(np.argmax(row[::-1]))  # last sample in the path
            ped = kind[i] == "pedestrian"
            near_edge = float(rear[i, k])  # ego centre where it would touch the actor
            crossings.append(_Crossing(
                stop_at=near_edge - (cfg.pedestrian_margin if ped else cfg.min_gap),
                touch=near_edge,
                clear=near_edge + 2.0 * (float(lengthwise[i, k]) + half_len),
                t_enter=float(t[k - 1]),  # last sample still outside: the earliest entry
                t_in=float(t[k]),
                t_exit=float(t[k_out + 1]) if k_out < last else math.inf,
                label="pedestrian" if ped else "vehicle",
            ))

    def _yield(self, crossings: list[_Crossing], s_ego: float, speed: float, cruise: float,
               ws: np.ndarray, wsl: list[float], v2cap: np.ndarray, why: np.ndarray,
               cons: list[tuple[float, float, str]]) -> None:
        """Decide, farthest first, which crossing actors the ego stops for.

        A crossing is a conflict only if the ego would be at the crossing point while the
        actor is in the path: pedestrians do not stop for cars, so standing in their way
        is no safer than passing in front. The ego's timing comes from the speed profile
        of the constraints decided so far, so a stop for something else counts.
        """
        cfg = self.cfg
        for c in sorted(crossings, key=lambda c: -c.touch):
            if c.touch - s_ego > cruise * (c.t_exit + cfg.clear_time):
                continue  # arrives after the actor has crossed, even at cruise speed
            v2prof = self._profile(ws, wsl, v2cap, why, cons)[0]
            t_clear = self._travel_time(s_ego, speed, ws, v2prof, c.clear)
            if t_clear + cfg.clear_time < c.t_enter:
                continue  # passes in front
            room = c.stop_at - s_ego
            if speed * speed > 2.0 * cfg.commit_decel * max(room, 0.0) and t_clear < c.t_in:
                continue  # too late to stop short of it, early enough to pass in front
            cons.append((c.stop_at, 0.0, c.label))
            self._scene[5] = min(self._scene[5], c.touch - s_ego)

    def _travel_time(self, s_ego: float, speed: float, ws: np.ndarray, v2prof: np.ndarray,
                     s_to: float) -> float:
        """Time [s] to reach ``s_to`` [m] along the profile, accelerating at ``plan_accel``."""
        v2 = np.minimum(v2prof, speed * speed + 2.0 * self.cfg.plan_accel * (ws - s_ego))
        v = np.sqrt(np.maximum(v2, 0.0))
        dt = 2.0 * np.diff(ws) / np.maximum(v[:-1] + v[1:], 1e-3)
        t = np.concatenate([[0.0], np.cumsum(dt)])
        # the window starts at the ego's segment start, not at the ego
        return float(np.interp(s_to, ws, t) - np.interp(s_ego, ws, t))

    def _profile(self, ws: np.ndarray, wsl: list[float], v2cap: np.ndarray, why: np.ndarray,
                 cons: list[tuple[float, float, str]]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """Squared-speed profile ``[W]`` on ``ws`` and what binds it.

        A cap ``v2cap[j]`` at ``ws[j]`` or a constraint ``(s_c, v_c)`` bounds the speed
        at ``s`` before it by ``v^2 <= v_j^2 + 2 a (s_j - s)``, and past a constraint
        by ``v_c``; the reverse cumulative minimum of ``v_j^2 + 2 a s_j`` applies them all.

        Output
        ------
        v2prof, ramp, why : numpy.ndarray
            ``[W]`` profile [(m/s)^2], ``v_j^2 + 2 a s_j`` and the label index of each point.
        labels : list[str]
            Labels of ``why``.
        """
        a2 = 2.0 * self.cfg.comfort_decel
        labels = ["limit", "curve"]
        if cons:
            v2cap, why = v2cap.copy(), why.copy()
            for sc, vc, label in cons:
                labels.append(label)
                code, vc2 = len(labels) - 1, vc * vc
                jb = bisect.bisect_right(wsl, sc) - 1  # last window point before s_c
                lower = v2cap[jb + 1:] > vc2
                v2cap[jb + 1:][lower] = vc2
                why[jb + 1:][lower] = code
                if jb >= 0:
                    at = vc2 + a2 * (sc - wsl[jb])
                    if at < v2cap[jb]:
                        v2cap[jb], why[jb] = at, code
        ramp = v2cap + a2 * ws
        v2prof = np.maximum(np.minimum.accumulate(ramp[::-1])[::-1] - a2 * ws, 0.0)
        return v2prof, ramp, why, labels

    def _target(self, s_ego: float, speed: float, wsl: list[float], v2prof: np.ndarray,
                ramp: np.ndarray, why: np.ndarray, labels: list[str]) -> tuple[float, str]:
        """Target speed [m/s] and its reason: the profile ``speed_preview`` seconds ahead,
        which covers the lag of the speed loop."""
        cfg = self.cfg
        s_read = s_ego + cfg.speed_preview * speed
        k = min(max(bisect.bisect_right(wsl, s_read) - 1, 0), len(wsl) - 2)
        w = min(max((s_read - wsl[k]) / (wsl[k + 1] - wsl[k]), 0.0), 1.0)
        target = math.sqrt((1.0 - w) * float(v2prof[k]) + w * float(v2prof[k + 1]))
        if target < cfg.stop_speed:
            target = 0.0
        return target, labels[int(why[k + int(np.argmin(ramp[k:]))])]

    # ------------------------------------------------------------------ plan

    def _make_plan(self, action: Action, s_ego: float, speed: float, target: float,
                   reason: str, ws: np.ndarray, v2prof: np.ndarray, ex: float, ey: float,
                   ch: float, sh: float, scene: list[float]) -> ExpertPlan:
        """Future positions at each slot: the profile, capped by an acceleration ramp
        from the current speed, integrated in time along the route."""
        cfg, r = self.cfg, self._route
        ahead = ws > s_ego
        s_grid = np.concatenate([[s_ego], ws[ahead]])
        v2 = np.concatenate([[speed * speed], v2prof[ahead]])
        v2 = np.minimum(v2, speed * speed + 2.0 * cfg.plan_accel * (s_grid - s_ego))
        v = np.sqrt(v2)
        # constant acceleration between points: dt = 2 ds / (v_a + v_b); a stop never ends
        dt = 2.0 * np.diff(s_grid) / np.maximum(v[:-1] + v[1:], 1e-3)
        t_grid = np.concatenate([[0.0], np.cumsum(dt)])
        s_k = np.interp(self._plan_t, t_grid, s_grid)
        v_k = np.interp(self._plan_t, t_grid, v)
        x = np.interp(s_k, r.s, r.points[:, 0]) - ex
        y = np.interp(s_k, r.s, r.points[:, 1]) - ey
        wp = np.stack([x * ch + y * sh, x * sh - y * ch], axis=1).astype(np.float32)
        return ExpertPlan(action=action, waypoints=wp, speeds=v_k.astype(np.float32),
                          target_speed=target, reason=reason,
                          affordances=np.array(scene, np.float32))
