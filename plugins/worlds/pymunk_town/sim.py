"""Traffic: lights, NPC vehicles, pedestrians and parked cars, all vectorised over actors.

NPCs are kinematic: they move along lane-graph paths with the Intelligent Driver
Model, treating the nearest actor ahead (other NPCs, the ego, pedestrians) and red or
yellow stop lines as leaders. Lights run exclusive per-approach phases (green,
yellow, all-red, then the next approach), so NPCs that obey them never meet inside a
junction. Pedestrians walk along sidewalks and sometimes cross the road, never starting
a crossing with a vehicle already close. Collisions and red-light crossings of the ego
are found geometrically (oriented-box overlap, segment crossing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .towns import PARK_OFFSET, PED_OFFSET, Town

GREEN, YELLOW, RED = 0, 1, 2
LIGHT_NAMES = ("green", "yellow", "red")

CAR_LENGTH, CAR_WIDTH = 4.6, 1.9  # [m] NPC and parked footprint
PED_SIZE = 0.6  # [m] pedestrian footprint side


@dataclass
class TrafficParams:
    """Traffic constants taken from the world config (see ``PymunkTownConfig``)."""

    n_vehicles: int
    n_pedestrians: int
    n_parked: int
    speed_limit: float  # [m/s]
    green: float  # [s]
    yellow: float  # [s]
    all_red: float  # [s]
    cross_rate: float  # [1/s] per walking pedestrian
    ped_clearance: float  # [m]


class Traffic:
    """Every actor but the ego.

    Parameters
    ----------
    town : Town
        The town.
    p : TrafficParams
        Densities and timings.
    rng : numpy.random.Generator
        The episode's generator (all spawns and choices come from it).
    ego_xy : numpy.ndarray
        ``[2]`` ego start [m]; nothing spawns near it.
    """

    IDM_A, IDM_B, IDM_S0, IDM_T = 2.0, 3.0, 2.5, 1.2  # [m/s^2], [m/s^2], [m], [s]
    LOOKAHEAD = 40.0  # [m]

    def __init__(self, town: Town, p: TrafficParams, rng: np.random.Generator,
                 ego_xy: np.ndarray) -> None:
        self.town, self.p, self.rng = town, p, rng
        n_nodes = len(town.nodes)
        self.period = p.green + p.yellow + p.all_red
        self.cycle = town.light_nphases * self.period
        self.light_offset = rng.uniform(0.0, 1.0, n_nodes)[town.light_node] * self.cycle
        self._spawn_parked(rng)
        self._spawn_vehicles(rng, ego_xy)
        self._spawn_pedestrians(rng)

    # ------------------------------------------------------------------ spawning
    def _spawn_parked(self, rng: np.random.Generator) -> None:
        roads = self.town.roads
        placed: list[tuple[int, int, float]] = []
        for _ in range(self.p.n_parked * 20):
            if len(placed) >= self.p.n_parked:
                break
            e = int(rng.integers(roads.count))
            if roads.length[e] < 16.0:
                continue
            s = float(rng.uniform(6.0, roads.length[e] - 6.0))
            side = int(rng.choice([-1, 1]))
            if any(q == e and sd == side and abs(s - t) < 7.0 for q, sd, t in placed):
                continue
            placed.append((e, side, s))
        e = np.array([q[0] for q in placed], int)
        side = np.array([q[1] for q in placed], float)
        s = np.array([q[2] for q in placed], float)
        xy, h = roads.sample(e, s)
        self.parked_xy = xy + np.stack([np.sin(h), -np.cos(h)], 1) * (side * PARK_OFFSET)[:, None]
        self.parked_heading = np.where(side > 0, h, h + np.pi)

    def _spawn_vehicles(self, rng: np.random.Generator, ego_xy: np.ndarray) -> None:
        paths = self.town.paths
        nl = self.town.n_lanes
        w = paths.length[:nl] / paths.length[:nl].sum()
        path, s, pts = [], [], []
        for _ in range(self.p.n_vehicles * 30):
            if len(path) >= self.p.n_vehicles:
                break
            lane = int(rng.choice(nl, p=w))
            si = float(rng.uniform(3.0, max(paths.length[lane] - 3.0, 3.0)))
            xy, _ = paths.sample(np.array([lane]), np.array([si]))
            if np.linalg.norm(xy[0] - ego_xy) < 20.0:
                continue
            if pts and np.min(np.linalg.norm(np.array(pts) - xy[0], axis=1)) < 12.0:
                continue
            path.append(lane)
            s.append(si)
            pts.append(xy[0])
        self.v_path = np.array(path, int)
        self.v_s = np.array(s, float)
        n = len(path)
        self.v_speed = np.zeros(n)
        self.v_desired = self.p.speed_limit * rng.uniform(0.7, 1.0, n)
        self.v_xy, self.v_heading = paths.sample(self.v_path, self.v_s)
        self.v_colour = rng.integers(0, 8, n)

    def _spawn_pedestrians(self, rng: np.random.Generator) -> None:
        roads = self.town.roads
        n = self.p.n_pedestrians
        w = roads.length / roads.length.sum()
        self.p_edge = rng.choice(roads.count, n, p=w)
        self.p_s = rng.uniform(1.0, np.maximum(roads.length[self.p_edge] - 1.0, 1.0))
        self.p_d = rng.choice([-PED_OFFSET, PED_OFFSET], n)
        self.p_target = self.p_d.copy()
        self.p_dir = rng.choice([-1.0, 1.0], n)
        self.p_cross = np.zeros(n, bool)
        self.p_speed = rng.uniform(1.0, 1.6, n)
        self.p_xy, self.p_heading = self._ped_pose()
        self.p_vel = np.zeros((n, 2))

    # ------------------------------------------------------------------ state
    def lights(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Light states ``[K]`` int (GREEN/YELLOW/RED) and seconds to the next change ``[K]``."""
        p = self.p
        local = (t + self.light_offset - self.town.light_phase * self.period) % self.cycle
        state = np.where(local < p.green, GREEN, np.where(local < p.green + p.yellow, YELLOW, RED))
        ttc = np.where(state == GREEN, p.green - local,
                       np.where(state == YELLOW, p.green + p.yellow - local, self.cycle - local))
        return state, ttc

    def _ped_pose(self) -> tuple[np.ndarray, np.ndarray]:
        c, h = self.town.roads.sample(self.p_edge, self.p_s)
        xy = c + np.stack([np.sin(h), -np.cos(h)], 1) * self.p_d[:, None]
        heading = np.where(self.p_dir > 0, h, h + np.pi)
        crossing = np.where(self.p_target > self.p_d, h - np.pi / 2, h + np.pi / 2)
        return xy, np.where(self.p_cross, crossing, heading)

    def step(self, dt: float, light_state: np.ndarray, ego_xy: np.ndarray, ego_vel: np.ndarray,
             ego_heading: float) -> None:
        """Advance every actor by ``dt`` [s] given the lights and the ego state."""
        self._step_vehicles(dt, light_state, ego_xy, ego_vel, ego_heading)
        self._step_pedestrians(dt, ego_xy)

    def _step_vehicles(self, dt: float, light_state: np.ndarray, ego_xy: np.ndarray,
                       ego_vel: np.ndarray, ego_heading: float) -> None:
        n = len(self.v_s)
        if n == 0:
            return
        town, paths = self.town, self.town.paths
        hd = self.v_heading
        c, s = np.cos(hd), np.sin(hd)
        # leaders: every NPC, the ego and the pedestrians, in each NPC's frame
        ox = np.concatenate([self.v_xy[:, 0], ego_xy[:1], self.p_xy[:, 0]])
        oy = np.concatenate([self.v_xy[:, 1], ego_xy[1:], self.p_xy[:, 1]])
        ovx = np.concatenate([self.v_speed * c, ego_vel[:1], self.p_vel[:, 0]])
        ovy = np.concatenate([self.v_speed * s, ego_vel[1:], self.p_vel[:, 1]])
        npd = len(self.p_s)
        half_len = np.concatenate([np.full(n + 1, CAR_LENGTH / 2), np.full(npd, PED_SIZE / 2)])
        reach = np.concatenate([np.full(n + 1, 1.0 + CAR_WIDTH / 2), np.full(npd, 2.0)])
        rx = ox[None, :] - self.v_xy[:, :1]
        ry = oy[None, :] - self.v_xy[:, 1:]
        fwd = rx * c[:, None] + ry * s[:, None]
        lat = -rx * s[:, None] + ry * c[:, None]
        ahead = (fwd > 0.1) & (fwd < self.LOOKAHEAD) & (np.abs(lat) < reach[None, :])
        # NPCs ignore NPCs crossing or coming the other way (lights keep those apart)
        ego_c, ego_s = math.cos(ego_heading), math.sin(ego_heading)
        oc = np.concatenate([c, [ego_c]])
        osn = np.concatenate([s, [ego_s]])
        same = (c[:, None] * oc[None, :] + s[:, None] * osn[None, :]) > 0.3
        same[:, n] = True
        ahead[:, : n + 1] &= same
        gap = np.where(ahead, fwd - half_len[None, :] - CAR_LENGTH / 2, np.inf)
        j = np.argmin(gap, axis=1)
        rows = np.arange(n)
        g = gap[rows, j]
        v_lead = ovx[j] * c + ovy[j] * s
        # stop lines of red, and of yellow lights the NPC can still stop for
        lid = town.lane_light[self.v_path]
        st = np.where(lid >= 0, light_state[np.maximum(lid, 0)], GREEN)
        to_line = paths.length[self.v_path] - self.v_s - CAR_LENGTH / 2 - 0.5
        v = self.v_speed
        stop = (st == RED) | ((st == YELLOW) & (to_line > v * v / (2 * 4.0)))
        line_gap = np.where(stop & (to_line > -1.0), np.maximum(to_line, 0.01), np.inf)
        use_line = line_gap < g
        g = np.where(use_line, line_gap, g)
        v_lead = np.where(use_line, 0.0, v_lead)
        # IDM
        v0 = np.minimum(self.v_desired, town.speed_cap[self.v_path])
        s_star = self.IDM_S0 + np.maximum(
            0.0, v * self.IDM_T + v * (v - v_lead) / (2 * math.sqrt(self.IDM_A * self.IDM_B)))
        acc = self.IDM_A * (1 - (v / v0) ** 4 - (s_star / np.maximum(g, 0.01)) ** 2)
        v = np.maximum(v + np.clip(acc, -9.0, self.IDM_A) * dt, 0.0)
        self.v_speed = v
        self.v_s = self.v_s + v * dt
        over = np.flatnonzero(self.v_s > paths.length[self.v_path])
        for i in over:
            while self.v_s[i] > paths.length[self.v_path[i]]:
                self.v_s[i] -= paths.length[self.v_path[i]]
                options = town.next[self.v_path[i]]
                self.v_path[i] = options[int(self.rng.integers(len(options)))]
        self.v_xy, self.v_heading = paths.sample(self.v_path, self.v_s)

    def _step_pedestrians(self, dt: float, ego_xy: np.ndarray) -> None:
        if len(self.p_s) == 0:
            return
        length = self.town.roads.length[self.p_edge]
        walking = ~self.p_cross
        self.p_s = self.p_s + np.where(walking, self.p_dir * self.p_speed * dt, 0.0)
        turn = walking & ((self.p_s < 1.0) | (self.p_s > length - 1.0))
        self.p_dir = np.where(turn, -self.p_dir, self.p_dir)
        self.p_s = np.clip(self.p_s, 1.0, np.maximum(length - 1.0, 1.0))
        # start crossing only mid-block and with no vehicle close to where they step out
        start = walking & (self.rng.random(len(self.p_s)) < self.p.cross_rate * dt)
        start &= (self.p_s > 5.0) & (self.p_s < length - 5.0)
        for i in np.flatnonzero(start):
            vx = np.concatenate([self.v_xy[:, 0], ego_xy[:1]]) - self.p_xy[i, 0]
            vy = np.concatenate([self.v_xy[:, 1], ego_xy[1:]]) - self.p_xy[i, 1]
            if np.min(vx * vx + vy * vy) > self.p.ped_clearance**2:
                self.p_cross[i] = True
                self.p_target[i] = -self.p_d[i]
        crossing = self.p_cross
        step = np.clip(self.p_target - self.p_d, -self.p_speed * dt, self.p_speed * dt)
        self.p_d = self.p_d + np.where(crossing, step, 0.0)
        self.p_cross = crossing & (np.abs(self.p_target - self.p_d) > 1e-6)
        old = self.p_xy
        self.p_xy, self.p_heading = self._ped_pose()
        self.p_vel = (self.p_xy - old) / dt


# ---------------------------------------------------------------------- geometry tests


def boxes_overlap(a: tuple[float, float, float, float, float],
                  b: tuple[float, float, float, float, float]) -> bool:
    """Separating-axis test of two oriented boxes ``(x, y, heading, length, width)`` [m]."""
    ax, ay, ah, al, aw = a
    bx, by, bh, bl, bw = b
    dx, dy = bx - ax, by - ay
    axes = ((math.cos(ah), math.sin(ah)), (-math.sin(ah), math.cos(ah)),
            (math.cos(bh), math.sin(bh)), (-math.sin(bh), math.cos(bh)))
    for ux, uy in axes:
        ra = abs(al / 2 * (math.cos(ah) * ux + math.sin(ah) * uy)) + abs(
            aw / 2 * (-math.sin(ah) * ux + math.cos(ah) * uy))
        rb = abs(bl / 2 * (math.cos(bh) * ux + math.sin(bh) * uy)) + abs(
            bw / 2 * (-math.sin(bh) * ux + math.cos(bh) * uy))
        if abs(dx * ux + dy * uy) > ra + rb:
            return False
    return True


def crossed_lines(p0: np.ndarray, p1: np.ndarray, lines: np.ndarray,
                  headings: np.ndarray) -> np.ndarray:
    """Which of ``[K, 2, 2]`` segments the move ``p0 -> p1`` crosses in their direction ``[K]``."""
    d = p1 - p0
    if d[0] == 0.0 and d[1] == 0.0:
        return np.zeros(len(lines), bool)
    a, b = lines[:, 0], lines[:, 1]
    e = b - a

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    den = cross(np.broadcast_to(d, e.shape), e)
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = cross(a - p0, e) / den
    u = cross(a - p0, np.broadcast_to(d, e.shape)) / den
    along = d[0] * np.cos(headings) + d[1] * np.sin(headings) > 0
    return ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1) & along
