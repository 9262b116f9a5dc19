"""Driving score by the CARLA leaderboard 1.0 rules, for any world that reports :class:`StepInfo`.

The tracker re-implements, slot by slot, the evaluation criteria the leaderboard
attaches to every route and the way its statistics manager turns their events
into scores. The world only reports facts (position, speed, whether the ego is
inside its route lanes, and discrete :class:`~tocd_bench.contract.Event` s); every
rule and threshold lives here, in :class:`ScoreConfig`.

CARLA facts used, with their values (leaderboard 1.0, i.e. ``carla-simulator/leaderboard``
with ``carla-simulator/scenario_runner`` 0.9.10-0.9.13):

* ``leaderboard/utils/statistics_manager.py``: ``score_composed = max(score_route *
  score_penalty, 0)`` per route, averaged over routes; ``score_penalty`` starts at
  1.0 and is multiplied by ``PENALTY_COLLISION_PEDESTRIAN = 0.50``,
  ``PENALTY_COLLISION_VEHICLE = 0.60``, ``PENALTY_COLLISION_STATIC = 0.65``,
  ``PENALTY_TRAFFIC_LIGHT = 0.70``, ``PENALTY_STOP = 0.80`` per event, and by
  ``1 - percentage / 100`` for the outside-route-lanes event. Route deviation,
  being blocked and the route timeout carry no penalty: they end the route, and
  are listed as infractions (``route_dev``, ``vehicle_blocked``, ``route_timeout``).
  ``ROUTE_COMPLETED`` sets ``score_route = 100``.
* ``leaderboard/scenarios/route_scenario.py``: route timeout
  ``int(SECONDS_GIVEN_PER_METERS * route_length + INITIAL_SECONDS_DELAY)`` with
  ``SECONDS_GIVEN_PER_METERS = 0.8`` [s/m] and ``INITIAL_SECONDS_DELAY = 5.0`` [s];
  criteria ``InRouteTest(offroad_max=30, terminate_on_failure=True)`` and
  ``ActorSpeedAboveThresholdTest(speed_threshold=0.1, below_threshold_max_time=180.0,
  terminate_on_failure=True)``. Routes are interpolated with a 1 m hop, the spacing
  :class:`~tocd_bench.contract.Route` promises, so CARLA's windows (counted in route
  points) keep their meaning.
* ``srunner/scenariomanager/scenarioatomics/atomic_criteria.py``:

  - ``RouteCompletionTest``: window of ``WINDOWS_SIZE = 2`` points after the current
    one; a point counts as passed when ``(ego - point) . direction > 0``; completion
    ``100 * s[current] / s[-1]`` with ``s`` the cumulative route length; the route is
    completed when completion > 99 % and the ego is within ``DISTANCE_THRESHOLD = 10`` m
    of the last point.
  - ``InRouteTest``: nearest route point among the current one and the next
    ``WINDOWS_SIZE = 5``; deviation when that distance is >= ``offroad_max`` (30 m), or
    when the route length progressed while farther than ``offroad_min = offroad_max / 2``
    exceeds ``MAX_ROUTE_PERCENTAGE = 30`` % of the route.
  - ``OutsideRouteLanesTest``: progress along the route (window of ``WINDOWS_SIZE = 3``
    points after the current one) made while the ego is outside its route lanes is
    "wrong distance"; ``percentage = 100 * wrong / total`` of the route progress,
    reported once at the end.
  - ``CollisionTest``: a collision with the same actor id as the last counted one is
    ignored until ``MAX_ID_TIME = 5`` s after that one (static layout, id 0, sets no
    id); a collision within ``MIN_AREA_OF_COLLISION = 3`` m of a counted collision
    location is ignored; those locations are forgotten once the ego is more than
    ``MAX_AREA_OF_COLLISION = 5`` m away.
  - ``RunningRedLightTest``: a light is not counted again while it is the last light
    run (``_last_red_light_id``).
  - ``ActorSpeedAboveThresholdTest``: blocked when the speed stayed below
    ``speed_threshold`` for more than ``below_threshold_max_time`` since the last
    slot at or above it (counting from the start).

Departures, all config values: the blocked time defaults to 60 s instead of 180 s
(red-light waits in the built-in towns last under 30 s, so 60 s still separates a
wait from a dead-lock, and it saves two simulated minutes per stuck episode);
stop-sign events of the same sign reported on consecutive events count once, like
red lights; an event with ``other_id = -1`` plays the role of CARLA's id 0.

Time: the info passed with slot ``k`` describes the world at ``t = k * tau``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tocd_bench.contract import Event, Route, StepInfo

PENALISED_KINDS = (
    "collision_pedestrian",
    "collision_vehicle",
    "collision_static",
    "red_light",
    "stop_sign",
)
"""Event kinds a world may report; each multiplies the penalty by ``penalty_<kind>``."""

TERMINATIONS = ("completed", "route_deviation", "blocked", "timeout")
"""Reasons :meth:`ScoreTracker.update` can end an episode with."""

INFRACTION_KINDS = (*PENALISED_KINDS, "outside_route_lanes", *TERMINATIONS[1:])
"""Keys of :attr:`EpisodeScore.infractions`, in the leaderboard's order."""

_COLLISIONS = frozenset(k for k in PENALISED_KINDS if k.startswith("collision_"))
_TRAFFIC_CONTROLS = frozenset({"red_light", "stop_sign"})


@dataclass
class ScoreConfig:
    """Thresholds and penalties of the driving score; defaults are CARLA leaderboard 1.0's.

    The ``score:`` section of the run config mirrors these fields.
    """

    penalty_collision_pedestrian: float = 0.50  # multiplier per pedestrian collision
    penalty_collision_vehicle: float = 0.60  # multiplier per vehicle collision
    penalty_collision_static: float = 0.65  # multiplier per collision with the layout
    penalty_red_light: float = 0.70  # multiplier per red light run
    penalty_stop_sign: float = 0.80  # multiplier per stop sign run
    outside_lanes_penalty: bool = True  # multiply by (1 - outside fraction of route progress)
    completion_window: int = 2  # [points] RouteCompletionTest.WINDOWS_SIZE
    completion_min_percent: float = 99.0  # [%] completion needed to finish the route
    completion_distance_m: float = 10.0  # [m] RouteCompletionTest.DISTANCE_THRESHOLD
    deviation_window: int = 5  # [points] InRouteTest.WINDOWS_SIZE
    deviation_max_m: float = 30.0  # [m] InRouteTest offroad_max: farther ends the route
    deviation_safe_m: float = 15.0  # [m] InRouteTest offroad_min (offroad_max / 2)
    deviation_max_percent: float = 30.0  # [%] InRouteTest.MAX_ROUTE_PERCENTAGE beyond safe
    outside_lanes_window: int = 3  # [points] OutsideRouteLanesTest.WINDOWS_SIZE
    blocked_speed: float = 0.1  # [m/s] ActorSpeedAboveThresholdTest speed_threshold
    blocked_time_s: float = 60.0  # [s] CARLA: 180; see the module docstring
    timeout_s_per_m: float = 0.8  # [s/m] SECONDS_GIVEN_PER_METERS
    timeout_initial_s: float = 5.0  # [s] INITIAL_SECONDS_DELAY
    collision_id_memory_s: float = 5.0  # [s] CollisionTest.MAX_ID_TIME
    collision_min_area_m: float = 3.0  # [m] CollisionTest.MIN_AREA_OF_COLLISION
    collision_max_area_m: float = 5.0  # [m] CollisionTest.MAX_AREA_OF_COLLISION

    def penalty(self, kind: str) -> float:
        """The multiplier of one event of ``kind`` (one of :data:`PENALISED_KINDS`)."""
        return getattr(self, "penalty_" + kind)

    def route_timeout_s(self, route_length_m: float) -> float:
        """The leaderboard's time allowance for a route of ``route_length_m`` [m], in [s]."""
        return float(int(self.timeout_s_per_m * route_length_m + self.timeout_initial_s))


@dataclass
class EpisodeScore:
    """The score of one episode (one route driven once).

    Parameters
    ----------
    driving_score : float
        RC x IP [%], in [0, 100].
    route_completion : float
        [%] of the route length completed, 100 when the route was completed.
    infraction_penalty : float
        Product of all multipliers, in [0, 1].
    infractions : dict[str, int]
        Count per kind of :data:`INFRACTION_KINDS` (``outside_route_lanes`` is 1 when
        any route progress was made outside the route lanes).
    infraction_list : list[dict]
        One entry per counted infraction: ``kind``, ``slot``, ``time_s`` [s],
        ``position`` ``[x, y]`` [m], ``other_id``, ``penalty``; the outside-lanes
        entry adds ``distance_m`` and ``percentage``.
    outside_lane_fraction : float
        Route progress made outside the route lanes over all route progress, in [0, 1].
    outside_lane_m : float
        Route progress made outside the route lanes [m].
    route_progress_m : float
        Route length passed, as CARLA's ``OutsideRouteLanesTest`` measures it [m].
    distance_driven_m : float
        Odometer: path length of the ego position [m].
    termination : str
        ``completed``, ``route_deviation``, ``blocked``, ``timeout``, or the reason
        the caller gave (e.g. ``max_slots``).
    route_length_m : float
        Route length [m].
    timeout_s : float
        Route time allowance [s].
    duration_s : float
        Simulated time of the last slot scored [s].
    """

    driving_score: float
    route_completion: float
    infraction_penalty: float
    infractions: dict[str, int]
    infraction_list: list[dict[str, Any]]
    outside_lane_fraction: float
    outside_lane_m: float
    route_progress_m: float
    distance_driven_m: float
    termination: str
    route_length_m: float
    timeout_s: float
    duration_s: float

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the episode row of a result record is built from it)."""
        return asdict(self)


@dataclass
class _Collisions:
    """``CollisionTest``'s memory: last actor id and the locations of counted collisions."""

    last_id: int | None = None
    last_time: float = 0.0
    areas: list[tuple[float, float]] = field(default_factory=list)


class ScoreTracker:
    """Follows one episode slot by slot and scores it.

    Parameters
    ----------
    cfg : ScoreConfig
        Rules and thresholds.
    route : Route
        The route to drive: ``points`` ``[N, 2]`` [m], about 1 m apart.
    tau : float
        Slot duration [s].

    The per-slot cost is a few microseconds: one vectorised pass over the ~8 route
    points around the ego, the rest on Python floats.
    """

    def __init__(self, cfg: ScoreConfig, route: Route, tau: float) -> None:
        points = np.asarray(route.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise ValueError(f"route points must be [N >= 2, 2], got {points.shape}")
        # Repeated points have no direction and would stall the "passed" tests.
        points = points[np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9]]
        if len(points) < 2:
            raise ValueError("route has zero length")
        self.cfg = cfg
        self.tau = float(tau)
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        cumulative = np.concatenate([[0.0], np.cumsum(seg)])  # [N] [m]
        self.route_length = float(cumulative[-1])
        # Route direction at each point, CARLA's waypoint forward vector.
        tangent = np.gradient(points, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
        self._points = points
        self._tangent = tangent
        self._n = len(points)
        self._s_list = cumulative.tolist()
        self._goal = (float(points[-1, 0]), float(points[-1, 1]))
        self.timeout_s = cfg.route_timeout_s(self.route_length)
        self._span = max(cfg.completion_window, cfg.deviation_window, cfg.outside_lanes_window) + 2

        self._penalty = 1.0
        self._counts = dict.fromkeys(INFRACTION_KINDS, 0)
        self._list: list[dict[str, Any]] = []
        self._rc_index = 0  # RouteCompletionTest
        self._rc_percent = 0.0
        self._dev_index = 0  # InRouteTest
        self._dev_out_m = 0.0
        self._lane_index = 0  # OutsideRouteLanesTest
        self._lane_total_m = 0.0
        self._lane_wrong_m = 0.0
        self._lane_first: tuple[int, tuple[float, float]] | None = None
        self._collisions = _Collisions()
        self._last_control: dict[str, int] = {}
        self._last_valid_t: float | None = None
        self._odometer = 0.0
        self._last_pos: tuple[float, float] | None = None
        self._last_slot = 0
        self._done: str | None = None

    # ------------------------------------------------------------------ per slot

    def update(self, slot: int, info: StepInfo) -> str | None:
        """Score slot ``slot``; returns a reason from :data:`TERMINATIONS` when the episode ends.

        After a termination further calls change nothing and return the same reason.
        """
        if self._done is not None:
            return self._done
        t = slot * self.tau
        x, y = float(info.position[0]), float(info.position[1])
        self._last_slot = slot
        if self._last_pos is not None:
            self._odometer += math.hypot(x - self._last_pos[0], y - self._last_pos[1])
        self._last_pos = (x, y)

        self._forget_collisions(x, y, t)
        for event in info.events:
            self._event(event, t)

        lo = min(self._rc_index, self._dev_index, self._lane_index)
        hi = min(max(self._rc_index, self._dev_index, self._lane_index) + self._span, self._n)
        rel = np.array((x, y)) - self._points[lo:hi]
        ahead = np.einsum("ij,ij->i", rel, self._tangent[lo:hi]).tolist()
        dist = np.hypot(rel[:, 0], rel[:, 1]).tolist()

        self._outside_lanes(lo, ahead, slot, (x, y), info.in_route_lanes)
        if self._route_completion(lo, ahead, x, y):
            return self._end("completed", slot, t, (x, y))
        if self._deviated(lo, dist):
            return self._end("route_deviation", slot, t, (x, y))
        if self._blocked(t, float(info.speed)):
            return self._end("blocked", slot, t, (x, y))
        if t > self.timeout_s:
            return self._end("timeout", slot, t, (x, y))
        return None

    def _route_completion(self, lo: int, ahead: list[float], x: float, y: float) -> bool:
        last = min(self._rc_index + self.cfg.completion_window + 1, self._n)
        for i in range(self._rc_index, last):
            if ahead[i - lo] > 0.0:
                self._rc_index = i
        self._rc_percent = 100.0 * self._s_list[self._rc_index] / self.route_length
        to_goal = math.hypot(x - self._goal[0], y - self._goal[1])
        return (
            self._rc_percent > self.cfg.completion_min_percent
            and to_goal < self.cfg.completion_distance_m
        )

    def _deviated(self, lo: int, dist: list[float]) -> bool:
        last = min(self._dev_index + self.cfg.deviation_window + 1, self._n)
        window = dist[self._dev_index - lo : last - lo]
        # CARLA keeps the last of equal distances (``<=``).
        shortest = min(window)
        closest = self._dev_index + len(window) - 1 - window[::-1].index(shortest)
        if shortest >= self.cfg.deviation_max_m:
            return True
        if closest != self._dev_index:
            if shortest >= self.cfg.deviation_safe_m:
                self._dev_out_m += self._s_list[closest] - self._s_list[self._dev_index]
            self._dev_index = closest
            if 100.0 * self._dev_out_m / self.route_length > self.cfg.deviation_max_percent:
                return True
        return False

    def _outside_lanes(
        self, lo: int, ahead: list[float], slot: int, pos: tuple[float, float], inside: bool
    ) -> None:
        passed = self._lane_index
        last = min(self._lane_index + self.cfg.outside_lanes_window + 1, self._n)
        for i in range(self._lane_index + 1, last):
            if ahead[i - lo] > 0.0:
                passed = i
        if passed == self._lane_index:
            return
        gained = self._s_list[passed] - self._s_list[self._lane_index]
        self._lane_index = passed
        self._lane_total_m += gained
        if not inside:
            self._lane_wrong_m += gained
            if self._lane_first is None:
                self._lane_first = (slot, pos)

    def _blocked(self, t: float, speed: float) -> bool:
        if speed >= self.cfg.blocked_speed or self._last_valid_t is None:
            self._last_valid_t = t
            return False
        return t - self._last_valid_t > self.cfg.blocked_time_s

    def _forget_collisions(self, x: float, y: float, t: float) -> None:
        c = self._collisions
        r = self.cfg.collision_max_area_m
        c.areas = [a for a in c.areas if math.hypot(x - a[0], y - a[1]) <= r]
        if c.last_id is not None and t - c.last_time > self.cfg.collision_id_memory_s:
            c.last_id = None

    def _event(self, event: Event, t: float) -> None:
        kind = event.kind
        if kind not in PENALISED_KINDS:
            raise ValueError(f"unknown event kind {kind!r}; choose from {list(PENALISED_KINDS)}")
        x, y = float(event.position[0]), float(event.position[1])
        if kind in _COLLISIONS:
            c = self._collisions
            if event.other_id >= 0 and event.other_id == c.last_id:
                return
            r = self.cfg.collision_min_area_m
            if any(math.hypot(x - a[0], y - a[1]) <= r for a in c.areas):
                return
            c.last_time = t
            c.areas.append((x, y))
            if event.other_id >= 0:
                c.last_id = event.other_id
        elif kind in _TRAFFIC_CONTROLS:
            if event.other_id >= 0 and self._last_control.get(kind) == event.other_id:
                return
            self._last_control[kind] = event.other_id
        multiplier = self.cfg.penalty(kind)
        self._penalty *= multiplier
        self._record(kind, event.slot, (x, y), event.other_id, multiplier)

    def _record(
        self, kind: str, slot: int, pos: tuple[float, float], other_id: int, penalty: float
    ) -> None:
        self._counts[kind] += 1
        self._list.append(
            {
                "kind": kind,
                "slot": int(slot),
                "time_s": round(slot * self.tau, 6),
                "position": [round(pos[0], 3), round(pos[1], 3)],
                "other_id": int(other_id),
                "penalty": penalty,
            }
        )

    def _end(self, reason: str, slot: int, t: float, pos: tuple[float, float]) -> str:
        self._done = reason
        if reason != "completed":
            self._record(reason, slot, pos, -1, 1.0)
        return reason

    # ------------------------------------------------------------------ results

    @property
    def route_completion(self) -> float:
        """Route completion so far [%]."""
        return 100.0 if self._done == "completed" else self._rc_percent

    @property
    def infraction_penalty(self) -> float:
        """Penalty so far (without the outside-lanes term, applied at the end)."""
        return self._penalty

    @property
    def termination(self) -> str | None:
        """The reason the episode ended, ``None`` while it runs."""
        return self._done

    def finish(self, completed: bool = False, reason: str | None = None) -> EpisodeScore:
        """Close the episode and compute its score.

        Parameters
        ----------
        completed : bool
            The world says the ego reached the goal (counts as CARLA's ``ROUTE_COMPLETED``).
        reason : str | None
            Termination to record when the tracker itself did not end the episode,
            e.g. ``"max_slots"``; default ``"completed"`` if completed else ``"max_slots"``.
        """
        termination = self._done
        if termination is None:
            termination = "completed" if completed else (reason or "max_slots")
        done = termination == "completed"
        rc = 100.0 if done else self._rc_percent
        penalty = self._penalty
        infractions = dict(self._counts)
        listing = list(self._list)
        fraction = self._lane_wrong_m / self._lane_total_m if self._lane_total_m > 0 else 0.0
        if self._lane_wrong_m > 0.0:
            multiplier = 1.0 - fraction if self.cfg.outside_lanes_penalty else 1.0
            penalty *= multiplier
            assert self._lane_first is not None  # set with the first wrong metre
            slot, pos = self._lane_first
            infractions["outside_route_lanes"] = 1
            listing.append(
                {
                    "kind": "outside_route_lanes",
                    "slot": int(slot),
                    "time_s": round(slot * self.tau, 6),
                    "position": [round(pos[0], 3), round(pos[1], 3)],
                    "other_id": -1,
                    "penalty": multiplier,
                    "distance_m": round(self._lane_wrong_m, 3),
                    "percentage": round(100.0 * fraction, 3),
                }
            )
        return EpisodeScore(
            driving_score=max(rc * penalty, 0.0),
            route_completion=rc,
            infraction_penalty=penalty,
            infractions=infractions,
            infraction_list=listing,
            outside_lane_fraction=fraction,
            outside_lane_m=self._lane_wrong_m,
            route_progress_m=self._lane_total_m,
            distance_driven_m=self._odometer,
            termination=termination,
            route_length_m=self.route_length,
            timeout_s=self.timeout_s,
            duration_s=self._last_slot * self.tau,
        )
