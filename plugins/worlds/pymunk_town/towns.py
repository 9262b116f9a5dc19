"""Town generation: a jittered, pruned grid of two-way roads with curved edges.

A town is a road graph (nodes = intersections or bends, edges = roads) turned into a
lane graph: every road carries one lane per direction (right-hand traffic), every node
carries connector paths from each incoming lane to each outgoing lane of another road.
Lanes and connectors are stored together in one :class:`PathSet` so that NPC motion is
a single vectorised interpolation.

World frame: x east, y north [m]; headings counter-clockwise from +x [rad].
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

LEFT, RIGHT, STRAIGHT, LANEFOLLOW = 1, 2, 3, 4

LANE_WIDTH = 3.5  # [m] one driving lane
SHOULDER = 2.0  # [m] parking strip between the edge line and the kerb
SIDEWALK = 3.0  # [m]
ROAD_HALF = LANE_WIDTH + SHOULDER  # [m] centre line to kerb
PED_OFFSET = ROAD_HALF + SIDEWALK / 2  # [m] centre line to the middle of the sidewalk
PARK_OFFSET = LANE_WIDTH + SHOULDER / 2  # [m] centre line to a parked car's centre


@dataclass(frozen=True)
class TownSpec:
    """Parameters that fully determine a town.

    Parameters
    ----------
    name : str
        ``train_townNN`` or ``test_townNN``.
    seed : int
        Generator seed of the layout.
    nx, ny : int
        Grid nodes along x and y.
    spacing : float
        Nominal node spacing [m].
    jitter : float
        Uniform node displacement bound [m].
    prune : float
        Fraction of grid edges the generator tries to remove.
    curve : float
        Fraction of edges drawn as curves.
    """

    name: str
    seed: int
    nx: int
    ny: int
    spacing: float
    jitter: float
    prune: float
    curve: float


TOWN_SPECS: dict[str, TownSpec] = {
    s.name: s
    for s in (
        TownSpec("train_town01", 101, 4, 4, 75.0, 8.0, 0.15, 0.30),
        TownSpec("train_town02", 102, 5, 3, 70.0, 10.0, 0.20, 0.40),
        TownSpec("train_town03", 103, 4, 5, 65.0, 6.0, 0.10, 0.50),
        TownSpec("train_town04", 104, 5, 4, 60.0, 9.0, 0.25, 0.25),
        TownSpec("test_town05", 205, 4, 4, 70.0, 9.0, 0.20, 0.35),
        TownSpec("test_town06", 206, 5, 4, 65.0, 7.0, 0.15, 0.45),
        TownSpec("test_town07", 207, 4, 5, 72.0, 10.0, 0.25, 0.30),
        TownSpec("test_town08", 208, 5, 5, 60.0, 8.0, 0.20, 0.40),
    )
}


def town_names(split: str) -> list[str]:
    """Names of the ``"train"`` or ``"test"`` towns, sorted."""
    return sorted(n for n in TOWN_SPECS if n.startswith(split + "_"))


# --------------------------------------------------------------------------- geometry


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def resample(poly: np.ndarray, step: float = 1.0) -> np.ndarray:
    """Resample a ``[n, 2]`` polyline at (about) ``step`` metre spacing, keeping both ends."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(s[-1] / step)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def cut(poly: np.ndarray, s0: float, s1: float, step: float = 1.0) -> np.ndarray:
    """The part of a polyline between arc lengths ``s0`` and ``s1`` [m], resampled."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil((s1 - s0) / step)), 1) + 1
    t = np.linspace(s0, s1, n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=1)


def right_normals(poly: np.ndarray) -> np.ndarray:
    """``[n, 2]`` unit normals pointing to the right of the direction of travel."""
    t = np.gradient(poly, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([t[:, 1], -t[:, 0]], axis=1)


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float) -> np.ndarray:
    """A cubic Hermite curve from ``p0`` heading ``h0`` to ``p1`` heading ``h1``, ~1 m spacing."""
    chord = float(np.linalg.norm(p1 - p0))
    turn = abs(float(wrap(h1 - h0)))
    # 1.17 x chord makes a quarter turn close to a circular arc; 1.0 keeps straights uniform
    k = chord * (1.0 + 0.17 * min(turn / (np.pi / 2), 1.0))
    m0 = k * np.array([np.cos(h0), np.sin(h0)])
    m1 = k * np.array([np.cos(h1), np.sin(h1)])
    t = np.linspace(0.0, 1.0, 64)[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return resample(h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1)


class PathSet:
    """Many polylines packed end to end for vectorised sampling.

    Parameters
    ----------
    polys : list[numpy.ndarray]
        ``[n_i, 2]`` polylines [m], each with ``n_i >= 2``.
    """

    GAP = 10.0  # [m] arc-length gap between packed paths, so a lookup never crosses paths

    def __init__(self, polys: list[np.ndarray]) -> None:
        self.count = len(polys)
        self.xy = np.concatenate(polys).astype(np.float64)
        seg = [np.linalg.norm(np.diff(p, axis=0), axis=1) for p in polys]
        self.length = np.array([s.sum() for s in seg])
        sizes = np.array([len(p) for p in polys])
        self.start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self.end = self.start + sizes  # exclusive
        self.offset = np.concatenate([[0.0], np.cumsum(self.length + self.GAP)[:-1]])
        self.gs = np.concatenate([o + np.concatenate([[0.0], np.cumsum(s)]) for o, s in
                                  zip(self.offset, seg, strict=True)])
        d = np.diff(self.xy, axis=0)
        self.seg_len = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        self.seg_dir = d / self.seg_len[:, None]
        self.seg_heading = np.arctan2(d[:, 1], d[:, 0])
        # complex copies for the per-slot hot path (one complex op replaces two real ones)
        self.cxy = self.xy[:, 0] + 1j * self.xy[:, 1]
        self.cdir = self.seg_dir[:, 0] + 1j * self.seg_dir[:, 1]
        self.s_max = self.length - 1e-6  # keeps a lookup on the path's own last segment

    def poly(self, p: int) -> np.ndarray:
        """The ``[n, 2]`` points of path ``p``."""
        return self.xy[self.start[p]:self.end[p]]

    def sample(self, p: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points and headings at arc lengths ``s`` [m] of paths ``p``.

        Input: ``p`` ``[k]`` int, ``s`` ``[k]`` float. Output: ``[k, 2]`` positions [m],
        ``[k]`` headings [rad] (of the segment the point lies on).
        """
        g = self.offset[p] + np.clip(s, 0.0, self.length[p])
        i = np.searchsorted(self.gs, g, side="right") - 1
        i = np.clip(i, self.start[p], self.end[p] - 2)
        t = (g - self.gs[i]) / self.seg_len[i]
        return self.xy[i] + t[:, None] * (self.xy[i + 1] - self.xy[i]), self.seg_heading[i]

    def csample(self, p: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`sample` for ``s >= 0``, as complex ``x + iy`` points and unit directions."""
        return self.csample_at(self.offset[p], self.s_max[p], s)

    def csample_at(self, offset: np.ndarray, s_max: np.ndarray, s: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`csample` with ``offset[p]`` and ``s_max[p]`` looked up by the caller."""
        g = offset + np.minimum(s, s_max)
        i = np.searchsorted(self.gs, g, side="right") - 1
        return self.cxy[i] + (g - self.gs[i]) * self.cdir[i], self.cdir[i]


# --------------------------------------------------------------------------- town


@dataclass
class Light:
    """Static description of one traffic light (one incoming lane of an intersection)."""

    id: int
    node: int
    lane: int  # path index of the controlled lane
    phase: int  # position of this approach in the intersection's cycle
    n_phases: int
    stop_line: np.ndarray  # [2, 2] [m]
    heading: float  # direction of travel through the stop line [rad]
    pole: np.ndarray  # [2] pole position on the far-side kerb, across the junction [m]


class Town:
    """A generated town: road graph, lane graph, lights and drawing geometry.

    Parameters
    ----------
    spec : TownSpec
        Layout parameters.

    Attributes
    ----------
    nodes : numpy.ndarray
        ``[V, 2]`` node positions [m].
    degree : numpy.ndarray
        ``[V]`` road count per node (>= 3: intersection with lights; 2: bend).
    radius : numpy.ndarray
        ``[V]`` junction radius [m]: lanes stop and connectors start there.
    edges : list[tuple[int, int]]
        Roads as node pairs.
    centre : list[numpy.ndarray]
        Per road, the trimmed centre line ``[n, 2]`` from ``edges[e][0]`` to ``edges[e][1]``.
    roads : PathSet
        The trimmed centre lines (pedestrians walk at a lateral offset from them).
    paths : PathSet
        Lanes (index < ``n_lanes``) then connectors.
    """

    def __init__(self, spec: TownSpec) -> None:
        self.spec = spec
        self.name = spec.name
        rng = np.random.default_rng(spec.seed)
        self._graph(rng)
        self._lanes()
        self._lights()

    # -- road graph
    def _graph(self, rng: np.random.Generator) -> None:
        sp = self.spec
        ij = [(i, j) for j in range(sp.ny) for i in range(sp.nx)]
        nodes = np.array([(i * sp.spacing, j * sp.spacing) for i, j in ij], dtype=float)
        nodes += rng.uniform(-sp.jitter, sp.jitter, nodes.shape)
        idx = {p: k for k, p in enumerate(ij)}
        edges = []
        for (i, j), k in idx.items():
            if i + 1 < sp.nx:
                edges.append((k, idx[(i + 1, j)]))
            if j + 1 < sp.ny:
                edges.append((k, idx[(i, j + 1)]))
        keep = set(edges)
        deg = np.zeros(len(nodes), int)
        for a, b in edges:
            deg[a] += 1
            deg[b] += 1
        for k in rng.permutation(len(edges))[: int(sp.prune * len(edges))]:
            a, b = edges[k]
            if deg[a] <= 2 or deg[b] <= 2:
                continue
            trial = keep - {(a, b)}
            if _connected(len(nodes), trial):
                keep = trial
                deg[a] -= 1
                deg[b] -= 1
        self.nodes = nodes
        self.edges = sorted(keep)
        self.degree = deg
        # raw centre lines, some curved (quadratic Bezier through an offset control point)
        raw = []
        curved = set(rng.permutation(len(self.edges))[: int(round(sp.curve * len(self.edges)))])
        for e, (a, b) in enumerate(self.edges):
            pa, pb = nodes[a], nodes[b]
            d = pb - pa
            length = float(np.linalg.norm(d))
            ctrl = (pa + pb) / 2
            if e in curved:
                normal = np.array([-d[1], d[0]]) / length
                ctrl = ctrl + normal * rng.choice([-1, 1]) * rng.uniform(0.18, 0.3) * length
            t = np.linspace(0.0, 1.0, 80)[:, None]
            raw.append(resample((1 - t) ** 2 * pa + 2 * (1 - t) * t * ctrl + t**2 * pb))
        # junction radius: adjacent roads (by angle) must not overlap before the junction
        dirs: list[list[float]] = [[] for _ in nodes]
        for e, (a, b) in enumerate(self.edges):
            pa, pb = raw[e][1] - raw[e][0], raw[e][-2] - raw[e][-1]
            dirs[a].append(float(np.arctan2(pa[1], pa[0])))
            dirs[b].append(float(np.arctan2(pb[1], pb[0])))
        radius = np.zeros(len(nodes))
        for v, hs in enumerate(dirs):
            hs = np.sort(np.array(hs))
            gaps = np.diff(np.concatenate([hs, hs[:1] + 2 * np.pi]))
            half = np.clip(gaps.min() / 2, 0.35, np.pi / 2)
            radius[v] = max(9.0, (ROAD_HALF + 1.0) / np.tan(half) + 1.0)
        self.radius = radius
        self.centre = []
        for e, (a, b) in enumerate(self.edges):
            seg = np.linalg.norm(np.diff(raw[e], axis=0), axis=1).sum()
            self.centre.append(cut(raw[e], radius[a], seg - radius[b]))
        self.roads = PathSet(self.centre)

    # -- lane graph
    def _lanes(self) -> None:
        lanes, lane_edge, lane_from, lane_to = [], [], [], []
        for e, (a, b) in enumerate(self.edges):
            c = self.centre[e]
            for poly, u, v in ((c, a, b), (c[::-1].copy(), b, a)):
                lanes.append(poly + right_normals(poly) * (LANE_WIDTH / 2))
                lane_edge.append(e)
                lane_from.append(u)
                lane_to.append(v)
        self.n_lanes = len(lanes)
        self.lane_edge = np.array(lane_edge)
        self.lane_from = np.array(lane_from)
        self.lane_to = np.array(lane_to)
        polys = list(lanes)
        commands = [LANEFOLLOW] * self.n_lanes
        conn_node, conn_in, conn_out = [], [], []
        nexts: list[list[int]] = [[] for _ in lanes]
        for i in range(self.n_lanes):
            v = lane_to[i]
            pi = lanes[i]
            h0 = float(np.arctan2(*(pi[-1] - pi[-2])[::-1]))
            for o in range(self.n_lanes):
                if lane_from[o] != v or lane_edge[o] == lane_edge[i]:
                    continue
                po = lanes[o]
                h1 = float(np.arctan2(*(po[1] - po[0])[::-1]))
                turn = float(wrap(h1 - h0))
                if self.degree[v] < 3:
                    cmd = LANEFOLLOW
                elif abs(turn) < np.radians(35):
                    cmd = STRAIGHT
                else:
                    cmd = LEFT if turn > 0 else RIGHT
                nexts[i].append(len(polys))
                polys.append(hermite(pi[-1], h0, po[0], h1))
                commands.append(cmd)
                conn_node.append(v)
                conn_in.append(i)
                conn_out.append(o)
        for c in range(len(conn_in)):
            nexts.append([conn_out[c]])
        self.paths = PathSet(polys)
        self.command = np.array(commands, dtype=np.int8)
        self.next = nexts
        n = len(polys)
        self.path_node = np.concatenate([self.lane_to, np.array(conn_node, int)])
        self.conn_in = np.concatenate([np.full(self.n_lanes, -1), np.array(conn_in, int)])
        # NPCs slow down on turns: speed cap per path [m/s]
        cap = np.full(n, np.inf)
        turning = (self.command == LEFT) | (self.command == RIGHT)
        cap[turning] = 5.0
        self.speed_cap = cap

    # -- traffic lights: one per incoming lane of every intersection
    def _lights(self) -> None:
        self.lights: list[Light] = []
        self.lane_light = np.full(self.paths.count, -1)
        for v in range(len(self.nodes)):
            if self.degree[v] < 3:
                continue
            incoming = [i for i in range(self.n_lanes) if self.lane_to[i] == v]
            ends = [self.paths.poly(i)[-1] for i in incoming]
            ang = [np.arctan2(*(p - self.nodes[v])[::-1]) for p in ends]
            for phase, k in enumerate(np.argsort(ang)):
                lane = incoming[k]
                poly = self.paths.poly(lane)
                h = float(np.arctan2(*(poly[-1] - poly[-2])[::-1]))
                rn = np.array([np.sin(h), -np.cos(h)])
                end = poly[-1]
                line = np.stack([end - rn * LANE_WIDTH / 2, end + rn * LANE_WIDTH / 2])
                # far-side signal, as in US towns: a car waiting at the stop line still has
                # its light in view (a near-side pole is behind the camera there)
                across = float((self.nodes[v] - end) @ np.array([np.cos(h), np.sin(h)]))
                pole = (end + np.array([np.cos(h), np.sin(h)]) * (across + ROAD_HALF + 1.0)
                        + rn * (LANE_WIDTH / 2 + SHOULDER + 0.6))
                lid = len(self.lights)
                self.lights.append(Light(lid, v, lane, phase, len(incoming), line, h, pole))
                self.lane_light[lane] = lid
        self.light_node = np.array([lt.node for lt in self.lights], int)
        self.light_phase = np.array([lt.phase for lt in self.lights], float)
        self.light_nphases = np.array([lt.n_phases for lt in self.lights], float)
        self.stop_lines = np.array([lt.stop_line for lt in self.lights])  # [K, 2, 2]
        self.light_heading = np.array([lt.heading for lt in self.lights])
        self.light_pole = np.array([lt.pole for lt in self.lights])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the drawn area [m]."""
        m = 30.0
        lo, hi = self.paths.xy.min(0) - m, self.paths.xy.max(0) + m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _connected(n: int, edges: set[tuple[int, int]]) -> bool:
    adj: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for w in adj[stack.pop()]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    return len(seen) == n


@functools.lru_cache(maxsize=16)
def get_town(name: str) -> Town:
    """The town called ``name`` (generated once per process)."""
    return Town(TOWN_SPECS[name])
