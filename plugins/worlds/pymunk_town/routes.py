"""Routes: random walks on the lane graph with the turn mix of an evaluation route.

A route starts and ends in the middle of a lane and passes several junctions; its
dense polyline (~1 m spacing) follows the lane centres and carries CARLA RoadOption
commands: the turn command on the junction connector and on the approach before it,
LANEFOLLOW elsewhere (bends at two-road nodes are LANEFOLLOW too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocd_bench.contract import Route

from .towns import LANEFOLLOW, LEFT, RIGHT, STRAIGHT, Town, resample

APPROACH = 12.0  # [m] the turn command is announced this far before the junction
N_FIXED = 4  # fixed evaluation routes per town


@dataclass
class RoutePlan:
    """A route with what the world needs to score and describe it.

    Parameters
    ----------
    route : Route
        Dense polyline and commands.
    s : numpy.ndarray
        ``[N]`` cumulative arc length [m].
    coarse : numpy.ndarray
        ``[K]`` indices of the coarse route nodes (junction entries and exits and every
        <= 30 m on lanes, then the goal): the target point is the next of them.
    coarse_s : numpy.ndarray
        ``[K]`` their arc lengths [m].
    lights : list[tuple[float, int]]
        ``(arc length of the stop line [m], light id)`` in route order.
    junctions : numpy.ndarray
        ``[J, 3]`` centre and radius of every junction the route crosses [m].
    paths : list[int]
        Lane-graph paths driven, in order.
    start_offset : float
        Where on the first path the route starts [m].
    """

    route: Route
    s: np.ndarray
    coarse: np.ndarray
    coarse_s: np.ndarray
    lights: list[tuple[float, int]]
    junctions: np.ndarray
    paths: list[int]
    start_offset: float


def plan_route(town: Town, route_id: int, seed: int) -> RoutePlan:
    """The route ``route_id`` of ``town``: a function of (town, id, seed) only.

    Draws random walks until one is 300-550 m long with at least three junction turns
    including a left, a right and a straight.
    """
    rng = np.random.default_rng([seed, route_id])
    for _ in range(2000):
        paths = _walk(town, rng)
        if paths is not None:
            return _build(town, *paths)
    raise RuntimeError(f"no route found in {town.name} for id {route_id}")


def section_of(town: Town, plan: RoutePlan, start: float, end: float) -> RoutePlan:
    """The part of ``plan`` from arc length ``start`` to ``end`` [m], as a route of its own
    (its arc lengths, coarse nodes and stop lines counted from ``start``)."""
    offsets, at = [], -plan.start_offset  # arc length at which each path begins
    for p in plan.paths:
        offsets.append(at)
        at += float(town.paths.length[p])
    first = max(k for k, o in enumerate(offsets) if o <= start)
    last = max(k for k, o in enumerate(offsets) if o < end)
    return _build(town, plan.paths[first:last + 1], start - offsets[first],
                  end - offsets[last])


def _walk(town: Town, rng: np.random.Generator) -> tuple[list[int], float, float] | None:
    target = rng.uniform(300.0, 550.0)
    lane = int(rng.integers(town.n_lanes))
    length = town.paths.length
    s0 = length[lane] * rng.uniform(0.3, 0.6)
    paths, total, used = [lane], length[lane] - s0, {int(town.lane_edge[lane])}
    while total < target:
        options = [c for c in town.next[paths[-1]]
                   if int(town.lane_edge[town.next[c][0]]) not in used]
        if not options:
            return None
        conn = int(rng.choice(options))
        nxt = town.next[conn][0]
        paths += [conn, nxt]
        used.add(int(town.lane_edge[nxt]))
        total += length[conn] + length[nxt]
    # end in the middle part of the last lane, never shorter than the target
    s1 = length[paths[-1]] * rng.uniform(0.4, 0.7)
    total -= length[paths[-1]] - s1
    if total < 300.0:
        return None
    cmds = [int(town.command[p]) for p in paths[1::2]]
    turns = [c for c in cmds if c != LANEFOLLOW]
    if len(turns) < 3 or not {LEFT, RIGHT, STRAIGHT} <= set(turns):
        return None
    return paths, s0, s1


def _build(town: Town, paths: list[int], s0: float, s1: float) -> RoutePlan:
    pieces, cmds, junctions, lights = [], [], [], []
    for k, p in enumerate(paths):
        poly = town.paths.poly(p)
        seg = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
        lo = s0 if k == 0 else 0.0
        hi = s1 if k == len(paths) - 1 else seg[-1]
        keep = (seg >= lo) & (seg <= hi)
        part = np.concatenate([[_at(poly, seg, lo)], poly[keep], [_at(poly, seg, hi)]])
        if pieces:
            part = part[1:]  # shared end point with the previous piece
        pieces.append(part)
        cmds.append(np.full(len(part), town.command[p], np.int8))
        if p >= town.n_lanes:
            v = int(town.path_node[p])
            junctions.append((*town.nodes[v], town.radius[v]))
    raw = np.concatenate(pieces)
    raw_cmd = np.concatenate(cmds)
    # drop coincident points before resampling
    ok = np.concatenate([[True], np.linalg.norm(np.diff(raw, axis=0), axis=1) > 1e-6])
    raw, raw_cmd = raw[ok], raw_cmd[ok]
    raw_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
    pts = resample(raw)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    command = raw_cmd[np.clip(np.searchsorted(raw_s, s, side="right") - 1, 0, len(raw) - 1)]
    # junction spans along the route, for the approach commands, coarse nodes and lights
    inside = command != LANEFOLLOW
    coarse = [0]
    edges = np.flatnonzero(np.diff(inside.astype(np.int8)))
    entries = [int(i) + 1 for i in edges if not inside[i]]
    exits = [int(i) for i in edges if inside[i]]
    for e in entries:
        cmd = command[e]
        before = (s >= s[e] - APPROACH) & (s < s[e])
        command[before & (command == LANEFOLLOW)] = cmd
    marks = sorted(set(entries + exits + [len(pts) - 1]))
    last = 0
    for m in marks:
        n = int(np.ceil((s[m] - s[last]) / 30.0))
        coarse += [int(np.searchsorted(s, s[last] + (s[m] - s[last]) * q / n)) for q in
                   range(1, n)]
        coarse.append(m)
        last = m
    # lights: the stop line is the end of the lane before each junction connector
    acc = -s0
    for p in paths:
        if p >= town.n_lanes:
            lid = int(town.lane_light[town.conn_in[p]])
            if lid >= 0:
                lights.append((float(acc), lid))
        acc += town.paths.length[p]
    route = Route(points=pts, commands=command.astype(np.int8),
                  stop_lines=np.array([at for at, _ in lights], float))
    coarse = np.array(sorted(set(coarse)))
    return RoutePlan(route, s, coarse, s[coarse], lights,
                     np.array(junctions, float).reshape(-1, 3), list(paths), float(s0))


def _at(poly: np.ndarray, seg: np.ndarray, s: float) -> np.ndarray:
    return np.stack([np.interp(s, seg, poly[:, 0]), np.interp(s, seg, poly[:, 1])])
