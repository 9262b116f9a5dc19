"""Privileged world state of ``pymunk_town``: what the expert sees and image agents never do.

World frame: x east, y north [m]; headings counter-clockwise from +x [rad].
Ego frame (used for waypoints and target points): x forward, y right [m].
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from tocd_bench.contract import Route

ACTOR_KINDS = ("vehicle", "pedestrian", "parked")  # ``actor_kind`` codes


@dataclass
class ActorState:
    """One actor at one slot.

    Parameters
    ----------
    id : int
        Stable identifier within the episode.
    kind : str
        ``"vehicle"`` (moving NPC), ``"parked"`` (static obstacle) or ``"pedestrian"``.
    position : numpy.ndarray
        ``[2]`` centre [m].
    heading : float
        [rad].
    velocity : numpy.ndarray
        ``[2]`` [m/s].
    length, width : float
        Footprint [m].
    """

    id: int
    kind: str
    position: np.ndarray
    heading: float
    velocity: np.ndarray
    length: float
    width: float


@dataclass
class LightState:
    """A traffic light controlling one approach lane of an intersection.

    Parameters
    ----------
    id : int
        Identifier (``Event.other_id`` of a red-light infraction).
    stop_line : numpy.ndarray
        ``[2, 2]`` end points of the stop line across the controlled lane [m].
    state : str
        ``"green"``, ``"yellow"`` or ``"red"``.
    time_to_change : float
        Seconds until the state changes [s].
    """

    id: int
    stop_line: np.ndarray
    state: str
    time_to_change: float


@dataclass
class PrivilegedState:
    """Everything the privileged expert may use at one slot.

    Parameters
    ----------
    slot : int
        Slot index.
    ego : ActorState
        The ego vehicle.
    route : Route
        The episode's route (dense polyline and commands).
    route_s : numpy.ndarray
        ``[N]`` cumulative arc length of ``route.points`` [m].
    route_index : int
        Index of the route point the ego has progressed to.
    route_lights : list[tuple[float, int]]
        ``(arc length of the stop line along the route [m], light id)`` for every
        light the route passes, in route order.
    lights : dict[int, LightState]
        All traffic lights.
    actors : list[ActorState]
        All other actors.
    lane_width : float
        [m].
    speed_limit : float
        [m/s].
    actor_position, actor_velocity : numpy.ndarray | None
        ``[M, 2]`` float64, the same as ``actors[i].position`` / ``.velocity``, stacked in
        the order of ``actors`` (for vectorised consumers) [m], [m/s].
    actor_heading : numpy.ndarray | None
        ``[M]`` float64 [rad].
    actor_size : numpy.ndarray | None
        ``[M, 2]`` float64 length and width [m].
    actor_kind : numpy.ndarray | None
        ``[M]`` int8: index into ``actor_kinds``.
    junction : bool
        Whether the ego is inside a junction its route crosses.
    target_index : int
        Index into ``route.points`` of the target point in the measurements.
    actor_kinds : tuple[str, ...]
        The kind each ``actor_kind`` code names (:data:`ACTOR_KINDS`).
    """

    slot: int
    ego: ActorState
    route: Route
    route_s: np.ndarray
    route_index: int
    route_lights: list[tuple[float, int]]
    lights: Mapping[int, LightState]
    actors: Sequence[ActorState] = field(default_factory=list)
    lane_width: float = 3.5
    speed_limit: float = 8.0
    actor_position: np.ndarray | None = None
    actor_velocity: np.ndarray | None = None
    actor_heading: np.ndarray | None = None
    actor_size: np.ndarray | None = None
    actor_kind: np.ndarray | None = None
    junction: bool = False
    target_index: int = 0
    actor_kinds: tuple[str, ...] = ACTOR_KINDS



class ActorList(Sequence[ActorState]):
    """``PrivilegedState.actors`` built on access from the stacked arrays.

    The world fills the arrays every slot; most consumers (the expert) read only them,
    so building one :class:`ActorState` per actor per slot would be wasted work.
    """

    def __init__(self, kinds: Sequence[str], position: np.ndarray, velocity: np.ndarray,
                 heading: np.ndarray, size: np.ndarray) -> None:
        self._kinds, self._pos, self._vel = kinds, position, velocity
        self._hdg, self._size = heading, size

    def __len__(self) -> int:
        return len(self._kinds)

    def __getitem__(self, k):  # noqa: ANN001 - int or slice, as Sequence
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        if not -len(self) <= k < len(self):
            raise IndexError(k)
        k %= len(self)
        return ActorState(k + 1, self._kinds[k], self._pos[k], float(self._hdg[k]),
                          self._vel[k], float(self._size[k, 0]), float(self._size[k, 1]))


class LightMap(Mapping[int, LightState]):
    """``PrivilegedState.lights`` built on access: light id -> :class:`LightState`."""

    def __init__(self, stop_lines: Sequence[np.ndarray], states: Sequence[str],
                 time_to_change: Sequence[float]) -> None:
        self._lines, self._states, self._ttc = stop_lines, states, time_to_change

    def __len__(self) -> int:
        return len(self._states)

    def __iter__(self) -> Iterator[int]:
        return iter(range(len(self._states)))

    def __getitem__(self, k: int) -> LightState:
        if not 0 <= k < len(self._states):
            raise KeyError(k)
        return LightState(k, self._lines[k], self._states[k], float(self._ttc[k]))
