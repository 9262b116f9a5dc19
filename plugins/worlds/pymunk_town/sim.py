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
    DECIDE_EVERY = 2  # [slots] NPC reaction period (0.1 s), positions still move every slot
    PARK_CLEAR = 12.0  # [m] parked cars keep this far from either end of a road
    CROSS_CLEAR = 9.0  # [m] pedestrians start crossing this far from either end of a road
    PED_MARGIN = 0.5  # [m] a crossing pedestrian waits this close to a vehicle's footprint

    def __init__(self, town: Town, p: TrafficParams, rng: np.random.Generator,
                 ego_xy: np.ndarray) -> None:
        self.town, self.p, self.rng = town, p, rng
        n_nodes = len(town.nodes)
        self.period = p.green + p.yellow + p.all_red
        self.cycle = town.light_nphases * self.period
        self.light_offset = rng.uniform(0.0, 1.0, n_nodes)[town.light_node] * self.cycle
        self._idm_k = 1.0 / (2 * math.sqrt(self.IDM_A * self.IDM_B))
        self._next_change = -np.inf
        self._tick = 0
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
            # clear of junction exits, where turning cars run wide
            if roads.length[e] < 2 * self.PARK_CLEAR + 4.0:
                continue
            s = float(rng.uniform(self.PARK_CLEAR, roads.length[e] - self.PARK_CLEAR))
            side = int(rng.choice([-1, 1]))
            if any(q == e and sd == side and abs(s - t) < 7.0 for q, sd, t in placed):
                continue
            placed.append((e, side, s))
        e = np.array([q[0] for q in placed], int)
        side = np.array([q[1] for q in placed], float)
        s = np.array([q[2] for q in placed], float)
        c, d = roads.csample(e, s)
        self.parked_pos = c - 1j * d * side * PARK_OFFSET
        self.parked_dir = d * side
        self.parked_xy = _xy(self.parked_pos)
        self.parked_heading = np.angle(self.parked_dir)

    def _spawn_vehicles(self, rng: np.random.Generator, ego_xy: np.ndarray) -> None:
        paths = self.town.paths
        nl = self.town.n_lanes
        w = paths.length[:nl] / paths.length[:nl].sum()
        ego = complex(ego_xy[0], ego_xy[1])
        path, s, pts = [], [], []
        for _ in range(self.p.n_vehicles * 30):
            if len(path) >= self.p.n_vehicles:
                break
            lane = int(rng.choice(nl, p=w))
            si = float(rng.uniform(3.0, max(paths.length[lane] - 3.0, 3.0)))
            pos, _ = paths.csample(np.array([lane]), np.array([si]))
            if abs(pos[0] - ego) < 20.0 or (pts and np.min(np.abs(np.array(pts) - pos[0])) < 12.0):
                continue
            path.append(lane)
            s.append(si)
            pts.append(pos[0])
        self.v_path = np.array(path, int)
        self.v_s = np.array(s, float)
        n = self.nv = len(path)
        self.v_speed = np.zeros(n)
        self.v_desired = self.p.speed_limit * rng.uniform(0.7, 1.0, n)
        self.v_pos, self.v_dir = paths.csample(self.v_path, self.v_s)
        self.v_colour = rng.integers(0, 8, n)
        self._acc = np.zeros(n)
        self._rows = np.arange(n)
        self._path_changed()

    def _path_changed(self) -> None:
        """Refresh the per-NPC copies of their paths' attributes."""
        paths, p = self.town.paths, self.v_path
        self.v_len = paths.length[p]
        self.v_off = paths.offset[p]
        self.v_smax = paths.s_max[p]
        self.v_light = self.town.lane_light[p]
        self.v_cap = np.minimum(self.v_desired, self.town.speed_cap[p])

    def _spawn_pedestrians(self, rng: np.random.Generator) -> None:
        roads = self.town.roads
        n = self.np_ = self.p.n_pedestrians
        w = roads.length / roads.length.sum()
        self.p_edge = rng.choice(roads.count, n, p=w)
        self.p_len = roads.length[self.p_edge]
        self.p_off, self.p_smax = roads.offset[self.p_edge], roads.s_max[self.p_edge]
        self.p_s = rng.uniform(1.0, np.maximum(self.p_len - 1.0, 1.0))
        self.p_d = rng.choice([-PED_OFFSET, PED_OFFSET], n)
        self.p_target = self.p_d.copy()
        self.p_dir = rng.choice([-1.0, 1.0], n)
        self.p_cross = np.zeros(n, bool)
        self.p_speed = rng.uniform(1.0, 1.6, n)
        self.p_pos, self.p_face = self._ped_pose()
        self.p_cvel = np.zeros(n, complex)
        # static per-leader constants of the NPC leader search: NPCs, the ego, pedestrians
        nv = self.nv
        self._half_len = np.concatenate([np.full(nv + 1, CAR_LENGTH / 2),
                                         np.full(n, PED_SIZE / 2)]) + CAR_LENGTH / 2
        self._reach = np.concatenate([np.full(nv + 1, 1.0 + CAR_WIDTH / 2), np.full(n, 2.0)])

    # ------------------------------------------------------------------ views
    @property
    def v_xy(self) -> np.ndarray:
        """``[N, 2]`` NPC vehicle positions [m]."""
        return _xy(self.v_pos)

    @property
    def v_heading(self) -> np.ndarray:
        """``[N]`` NPC headings [rad]."""
        return np.angle(self.v_dir)

    @property
    def p_xy(self) -> np.ndarray:
        """``[P, 2]`` pedestrian positions [m]."""
        return _xy(self.p_pos)

    @property
    def p_heading(self) -> np.ndarray:
        """``[P]`` pedestrian headings [rad]."""
        return np.angle(self.p_face)

    @property
    def p_vel(self) -> np.ndarray:
        """``[P, 2]`` pedestrian velocities [m/s]."""
        return _xy(self.p_cvel)

    # ------------------------------------------------------------------ state
    def lights(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Light states ``[K]`` int (GREEN/YELLOW/RED) and seconds to the next change ``[K]``.

        States are recomputed only when some light changes (they are piecewise constant).
        """
        if t + 1e-9 >= self._next_change:
            p = self.p
            local = (t + self.light_offset - self.town.light_phase * self.period) % self.cycle
            state = np.where(local < p.green, GREEN,
                             np.where(local < p.green + p.yellow, YELLOW, RED))
            ttc = np.where(state == GREEN, p.green - local,
                           np.where(state == YELLOW, p.green + p.yellow - local,
                                    self.cycle - local))
            self._state = state
            self._state_ext = np.append(state, GREEN)  # index -1: a lane without a light
            self._change_at = t + ttc
            self._next_change = float(self._change_at.min()) if len(ttc) else np.inf
        return self._state, self._change_at - t

    def invalidate_lights(self) -> None:
        """Recompute light states at the next call (after changing ``light_offset``)."""
        self._next_change = -np.inf

    def _ped_pose(self) -> tuple[np.ndarray, np.ndarray]:
        c, d = self.town.roads.csample_at(self.p_off, self.p_smax, self.p_s)
        right = -1j * d
        if self.p_cross.any():
            face = np.where(self.p_cross, right * np.sign(self.p_target - self.p_d),
                            d * self.p_dir)
        else:
            face = d * self.p_dir
        return c + right * self.p_d, face

    def step(self, dt: float, ego_pos: complex, ego_vel: complex, ego_dir: complex) -> None:
        """Advance every actor by ``dt`` [s] given the ego state (complex ``x + iy``)."""
        self._step_vehicles(dt, ego_pos, ego_vel)
        self._step_pedestrians(dt, ego_pos, ego_dir)

    def _step_vehicles(self, dt: float, ego_pos: complex, ego_vel: complex) -> None:
        n = self.nv
        if n == 0:
            return
        town, paths = self.town, self.town.paths
        self._tick += 1
        if self._tick % self.DECIDE_EVERY == 1 or self.DECIDE_EVERY == 1:
            self._acc = self._decide(ego_pos, ego_vel)
        v = np.maximum(self.v_speed + self._acc * dt, 0.0)
        self.v_speed = v
        self.v_s = self.v_s + v * dt
        over = self.v_s > self.v_len
        if over.any():
            for i in np.flatnonzero(over):
                while self.v_s[i] > paths.length[self.v_path[i]]:
                    self.v_s[i] -= paths.length[self.v_path[i]]
                    options = town.next[self.v_path[i]]
                    self.v_path[i] = options[int(self.rng.integers(len(options)))]
            self._path_changed()
        self.v_pos, self.v_dir = paths.csample_at(self.v_off, self.v_smax, self.v_s)

    def _decide(self, ego_pos: complex, ego_vel: complex) -> np.ndarray:
        """IDM accelerations ``[N]`` [m/s^2] from the leaders and stop lines of now."""
        n = self.nv
        pos, dirn = self.v_pos, self.v_dir
        back = dirn.conj()
        # leaders: every NPC, the ego and the pedestrians on the road, in each NPC's frame
        on_road = np.flatnonzero(self.p_cross)
        others = np.concatenate([pos, [ego_pos], self.p_pos[on_road]])
        m = len(others)
        rel = (others[None, :] - pos[:, None]) * back[:, None]
        fwd = rel.real
        ahead = (fwd > 0.1) & (fwd < self.LOOKAHEAD) & (np.abs(rel.imag) < self._reach[:m])
        # NPCs ignore NPCs crossing or coming the other way (the lights keep those apart)
        ahead[:, :n] &= (dirn[None, :] * back[:, None]).real > 0.3
        # a pedestrian beside the car, not ahead of its bumper, is not in its way (and
        # waits for it to pass: stopping for it would leave both waiting for ever)
        ahead[:, n + 1 :] &= fwd[:, n + 1 :] > CAR_LENGTH / 2
        gap = np.where(ahead, fwd - self._half_len[:m], np.inf)
        j = gap.argmin(1)
        g = gap[self._rows, j]
        ovel = np.concatenate([self.v_speed * dirn, [ego_vel], self.p_cvel[on_road]])
        v_lead = (ovel[j] * back).real
        # stop lines of red lights, and of yellow ones the NPC can still stop for
        v = self.v_speed
        st = self._state_ext[self.v_light]
        to_line = self.v_len - self.v_s - (CAR_LENGTH / 2 + 0.5)
        stop = (st == RED) | ((st == YELLOW) & (to_line > v * v * 0.125))
        line = np.where(stop & (to_line > -1.0), np.maximum(to_line, 0.01), np.inf)
        use_line = line < g
        g = np.minimum(g, line)
        v_lead[use_line] = 0.0
        # intelligent driver model
        v0 = self.v_cap
        s_star = self.IDM_S0 + np.maximum(0.0, v * self.IDM_T + v * (v - v_lead) * self._idm_k)
        acc = self.IDM_A * (1 - (v / v0) ** 4 - (s_star / np.maximum(g, 0.01)) ** 2)
        return np.clip(acc, -9.0, self.IDM_A)

    def _step_pedestrians(self, dt: float, ego_pos: complex, ego_dir: complex) -> None:
        if self.np_ == 0:
            return
        walking = ~self.p_cross
        s = self.p_s + walking * self.p_dir * self.p_speed * dt
        turn = walking & ((s < 1.0) | (s > self.p_len - 1.0))
        if turn.any():
            self.p_dir[turn] *= -1.0
            s = np.clip(s, 1.0, np.maximum(self.p_len - 1.0, 1.0))
        self.p_s = s
        # start crossing only mid-block and with no vehicle close to where they step out
        start = self.rng.random(self.np_) < self.p.cross_rate * dt
        if start.any():
            # not where a car queued at a stop line would stand
            start &= walking & (s > self.CROSS_CLEAR) & (s < self.p_len - self.CROSS_CLEAR)
            cars = np.append(self.v_pos, ego_pos)
            for i in np.flatnonzero(start):
                if np.min(np.abs(cars - self.p_pos[i])) > self.p.ped_clearance:
                    self.p_cross[i] = True
                    self.p_target[i] = -self.p_d[i]
        if self.p_cross.any():
            step = np.clip(self.p_target - self.p_d, -self.p_speed * dt, self.p_speed * dt)
            step = np.where(self._blocked(step, ego_pos, ego_dir), 0.0, step)
            self.p_d = self.p_d + self.p_cross * step
            self.p_cross &= np.abs(self.p_target - self.p_d) > 1e-6
        old = self.p_pos
        self.p_pos, self.p_face = self._ped_pose()
        self.p_cvel = (self.p_pos - old) / dt


    def _blocked(self, step: np.ndarray, ego_pos: complex, ego_dir: complex) -> np.ndarray:
        """``[P]`` bool: crossing pedestrians whose next step would walk into a vehicle.

        A pedestrian waits for a car standing or passing in its way (as people do),
        rather than walking into its side; cars yield to pedestrians already on the road.
        """
        crossing = np.flatnonzero(self.p_cross)
        blocked = np.zeros(self.np_, bool)
        if len(crossing) == 0:
            return blocked
        now = self.p_pos[crossing]
        nxt = now + self.p_face[crossing] * np.abs(step[crossing])
        cars = np.append(self.v_pos, ego_pos)
        back = np.append(self.v_dir, ego_dir).conj()

        def near(p: np.ndarray) -> np.ndarray:
            rel = (p[:, None] - cars[None, :]) * back[None, :]
            return (np.abs(rel.real) < CAR_LENGTH / 2 + self.PED_MARGIN) & (
                np.abs(rel.imag) < CAR_WIDTH / 2 + self.PED_MARGIN
            )

        # only steps that walk up to a car: one already that close (a car stopped
        # just before it) walks on and clears, instead of both waiting for each other
        blocked[crossing] = (near(nxt) & ~near(now)).any(1)
        return blocked


def _xy(c: np.ndarray) -> np.ndarray:
    return np.stack([c.real, c.imag], axis=1)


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
