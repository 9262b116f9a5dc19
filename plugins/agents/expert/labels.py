"""What the expert labels collected data with: its plan of each slot and the scene facts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocd_bench.contract import Action

# scene facts of ExpertPlan.affordances, in order:
# light_distance [m]: front bumper to the stop line of the route's next light within the
#   horizon (the horizon if none); light_stop: 1 if the expert stops for that light (red, or
#   a yellow it can stop for), else 0; lead_gap [m]: bumper to bumper, along the route, to
#   the nearest moving vehicle in the path now (the horizon if none); lead_speed [m/s]: that
#   vehicle's speed along the route (0 if none); ped_gap [m]: front bumper, along the route,
#   to the nearest pedestrian in the path now (the horizon if none); yield_gap [m]: front
#   bumper, along the route, to the nearest actor the expert stops for that is not a car it
#   follows: a pedestrian in the path now, or an actor it yields to before it crosses the
#   path (the horizon if none), so the fact goes on while a walker it waited for crosses;
#   ped_road [m]: front bumper, along the route, to the nearest pedestrian ahead on the
#   road now, within ``road_band`` of the route either side (the horizon if none): a walker
#   stepping off the kerb shows here about a second before it is in the path, and where it
#   stands, not how it moves, which one frame shows
AFFORDANCES = ("light_distance", "light_stop", "lead_gap", "lead_speed", "ped_gap",
               "yield_gap", "ped_road")


@dataclass
class ExpertPlan:
    """What the expert decided at one slot (training labels).

    Parameters
    ----------
    action : Action
        The control it returned.
    waypoints : numpy.ndarray
        ``[plan_slots, 2]`` float32 positions it expects to reach at slots
        ``t + 1 .. t + plan_slots`` (``t`` the capture slot), ego frame of slot
        ``t``: x forward, y right [m]. They lie on the route centre line, spaced
        by the planned speed profile.
    speeds : numpy.ndarray
        ``[plan_slots]`` float32 planned speed at those slots [m/s].
    target_speed : float
        The speed the PID tracks now [m/s].
    reason : str
        The binding constraint of the target speed: ``limit``, ``curve``,
        ``light``, ``pedestrian``, ``vehicle`` or ``static``.
    affordances : numpy.ndarray
        ``[len(AFFORDANCES)]`` float32 scene facts at slot ``t``, see :data:`AFFORDANCES`.
    """

    action: Action
    waypoints: np.ndarray
    speeds: np.ndarray
    target_speed: float
    reason: str
    affordances: np.ndarray
