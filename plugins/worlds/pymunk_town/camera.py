"""OpenCV camera: a static top-down map per town, warped onto the ground plane.

The forward camera is a pinhole at ``mount_height`` above the ego, pitched down by
``pitch``. The ground below the horizon is one ``cv2.warpPerspective`` of the town map
(the image-to-ground homography composed with the ego pose and the map scale); the sky
is a precomputed gradient; other actors are projected 3D boxes drawn far to near;
traffic lights are poles with a coloured head drawn after the weather has darkened the
scene, so that their state stays visible at night. The optional top-down mode is an
ego-centred ``cv2.warpAffine`` crop of the same map with actor footprints on top.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from .sim import CAR_LENGTH, CAR_WIDTH, PED_SIZE
from .towns import LANE_WIDTH, ROAD_HALF, SIDEWALK, Town, get_town, right_normals

GRASS = (78, 112, 62)
SIDEWALK_C = (172, 168, 158)
ASPHALT = (62, 62, 66)
WHITE = (232, 232, 232)
YELLOW_LINE = (225, 190, 60)
CAR_COLOURS = np.array([(200, 40, 40), (40, 70, 190), (230, 230, 235), (30, 30, 30),
                        (200, 170, 40), (40, 140, 70), (150, 150, 160), (120, 30, 120)])
PARKED_COLOUR = (110, 100, 90)
PED_COLOUR = (240, 120, 20)
LIGHT_COLOURS = ((40, 255, 60), (255, 210, 0), (255, 30, 30))
TAIL_LAMP, HEAD_LAMP = (255, 40, 30), (255, 245, 200)
SHIFT = 2  # fixed-point bits for sub-pixel polygon drawing


@dataclass
class MapImage:
    """A town's static top-down map: pixel ``(col, row) = ((x - x0), (y1 - y)) * ppm``."""

    image: np.ndarray  # [rows, cols, 3] uint8 RGB
    x0: float  # [m]
    y1: float  # [m]
    ppm: float  # [px/m]

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """``[..., 2]`` world points [m] to pixel coordinates (float)."""
        return np.stack([(xy[..., 0] - self.x0) * self.ppm, (self.y1 - xy[..., 1]) * self.ppm], -1)


def _fp(px: np.ndarray) -> np.ndarray:
    return np.round(px * (1 << SHIFT)).astype(np.int32)


@functools.lru_cache(maxsize=3)
def town_map(name: str, ppm: float) -> MapImage:
    """Render (once per process) the static map of town ``name`` at ``ppm`` px/m."""
    town = get_town(name)
    x0, y0, x1, y1 = town.bounds
    w, h = int(math.ceil((x1 - x0) * ppm)), int(math.ceil((y1 - y0) * ppm))
    rng = np.random.default_rng(town.spec.seed)
    # grass texture (0.5 m cells, interpolated) gives the forward view a sense of motion
    small = rng.normal(0.0, 9.0, (int(h / ppm * 2) + 1, int(w / ppm * 2) + 1, 1))
    small = np.clip(np.array(GRASS) + small * np.array([0.8, 1.0, 0.6]), 0, 255).astype(np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    m = MapImage(img, x0, y1, ppm)
    lt = cv2.LINE_AA

    def band(poly: np.ndarray, half: float) -> np.ndarray:
        n = right_normals(poly)
        return np.concatenate([poly - n * half, (poly + n * half)[::-1]])

    def fill(poly: np.ndarray, colour: tuple[int, int, int]) -> None:
        cv2.fillPoly(img, [_fp(m.to_px(poly))], colour, lt, SHIFT)

    def line(poly: np.ndarray, colour: tuple[int, int, int], width: float) -> None:
        t = max(int(round(width * ppm)), 1)
        cv2.polylines(img, [_fp(m.to_px(poly))], False, colour, t, lt, SHIFT)

    def junction(v: int, half: float) -> np.ndarray:
        pts = []
        for e, (a, b) in enumerate(town.edges):
            if v not in (a, b):
                continue
            c = town.centre[e]
            end, nb = (c[0], c[1]) if a == v else (c[-1], c[-2])
            d = (nb - end) / np.linalg.norm(nb - end)
            n = np.array([d[1], -d[0]])
            pts += [end + n * half, end - n * half]
        return np.array(pts)

    for half, colour in ((ROAD_HALF + SIDEWALK, SIDEWALK_C), (ROAD_HALF, ASPHALT)):
        for c in town.centre:
            fill(band(c, half), colour)
        for v in range(len(town.nodes)):
            hull = cv2.convexHull(_fp(m.to_px(junction(v, half))).reshape(-1, 1, 2))
            cv2.fillConvexPoly(img, hull, colour, lt, SHIFT)
    for c in town.centre:
        n = right_normals(c)
        for side in (-1, 1):
            line(c + n * side * LANE_WIDTH, WHITE, 0.15)
        # dashed centre line: 3 m dash, 3 m gap
        for k in range(0, len(c) - 3, 6):
            line(c[k:k + 4], YELLOW_LINE, 0.15)
    for light in town.lights:
        line(light.stop_line, WHITE, 0.4)
    return m


@functools.lru_cache(maxsize=3)
def town_map_far(name: str, ppm: float) -> MapImage:
    """The map at a quarter of the resolution, for the far ground (a one-level mipmap)."""
    m = town_map(name, ppm)
    small = cv2.resize(m.image, None, fx=FAR_SCALE, fy=FAR_SCALE, interpolation=cv2.INTER_AREA)
    return MapImage(small, m.x0, m.y1, m.ppm * FAR_SCALE)


FAR_SCALE = 0.25
FAR_FROM = 12.0  # [m] ground farther than this is sampled from the quarter-resolution map


class Camera:
    """Renders the ego's view.

    Parameters
    ----------
    town : Town
        The town (its map is rendered once per process).
    height, width : int
        Frame size [px].
    mode : str
        ``"forward"`` or ``"topdown"``.
    fov : float
        Horizontal field of view [deg].
    mount_height : float
        Camera height above the road [m].
    mount_forward : float
        Camera position ahead of the ego centre [m].
    pitch : float
        Downward tilt [deg].
    max_distance : float
        Actors and lights are drawn up to this distance [m].
    ppm : float
        Map resolution [px/m].
    topdown_range : float
        Width of the top-down view [m].
    smooth : bool
        Bilinear map sampling (else nearest neighbour: about twice as fast).
    """

    def __init__(self, town: Town, height: int, width: int, mode: str, fov: float,
                 mount_height: float, mount_forward: float, pitch: float, max_distance: float,
                 ppm: float, topdown_range: float, smooth: bool = False) -> None:
        if mode not in ("forward", "topdown"):
            raise ValueError(f"unknown camera mode {mode!r}; choose from ['forward', 'topdown']")
        self.town = town
        self.map = town_map(town.name, ppm)
        self.far = town_map_far(town.name, ppm)
        self.interp = (cv2.INTER_LINEAR if smooth else cv2.INTER_NEAREST) | cv2.WARP_INVERSE_MAP
        self.h, self.w, self.mode = height, width, mode
        self.f = (width / 2) / math.tan(math.radians(fov) / 2)
        self.cx, self.cy = width / 2, height / 2
        self.mh, self.mf = mount_height, mount_forward
        self.th = math.radians(pitch)
        self.maxd = max_distance
        self.td_ppm = width / topdown_range
        st, ct = math.sin(self.th), math.cos(self.th)
        # the ground starts one row below the horizon (rows that far map off the town: grass)
        self.vh = int(np.clip(math.floor(self.cy - self.f * st / ct) + 1, 1, height - 1))
        self.v0 = self.vh
        if mode == "topdown":
            self.v0 = self.vh = 0
        f, h, v0, cy = self.f, self.mh, self.v0, self.cy
        # image (u, v - v0) -> homogeneous ground point (forward, right, w) in the camera frame
        self.G = np.array([
            [0.0, -h * st / f, h * (ct - st * (v0 - cy) / f)],
            [h / f, 0.0, -h * self.cx / f],
            [0.0, ct / f, ct * (v0 - cy) / f + st],
        ])
        mp = self.map
        self.M = np.array([[mp.ppm, 0.0, -mp.x0 * mp.ppm], [0.0, -mp.ppm, mp.y1 * mp.ppm],
                           [0.0, 0.0, 1.0]])
        self.M_far = np.diag([FAR_SCALE, FAR_SCALE, 1.0]) @ self.M
        # rows above vs see ground beyond FAR_FROM
        b = (mount_height * ct - FAR_FROM * st) / (FAR_FROM * ct + mount_height * st)
        self.vs = int(np.clip(math.ceil(self.cy + self.f * b), self.v0, height))
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, self.vs - self.v0], [0.0, 0.0, 1.0]])
        self.G_near = self.G @ shift
        self.border = tuple(int(c) for c in GRASS)
        self.st, self.ct = st, ct
        self.tan_half = self.w / (2 * self.f)
        self.pole = town.light_pole[:, 0] + 1j * town.light_pole[:, 1]
        self.pole_dir = np.exp(1j * town.light_heading)

    def horizon(self) -> tuple[int, int]:
        """The first row below the horizon and the first row of drawn ground [px]."""
        return self.vh, self.v0

    def headlight_cone(self) -> np.ndarray:
        """``[H, W]`` float32 headlight intensity on the ground in [0, 1]."""
        cone = np.zeros((self.h, self.w), np.float32)
        if self.mode == "topdown":
            return cone + 0.6
        u, v = np.meshgrid(np.arange(self.w), np.arange(self.v0, self.h))
        p = self.G @ np.stack([u.ravel(), (v - self.v0).ravel(), np.ones(u.size)])
        fwd, right = p[0] / p[2], p[1] / p[2]
        spread = 0.45 * fwd + 1.5
        val = np.exp(-((right / spread) ** 2)) * np.clip(1.2 - fwd / 30.0, 0.0, 1.0)
        cone[self.v0:] = np.clip(val, 0, 1).reshape(u.shape)
        return cone

    # ------------------------------------------------------------------ frames
    def render(self, ego: tuple[float, float, float], scene: Scene, effects) -> np.ndarray:
        """One ``[H, W, 3]`` uint8 RGB frame.

        Parameters
        ----------
        ego : tuple[float, float, float]
            Ego ``(x, y, heading)`` [m], [rad].
        scene : Scene
            Other actors and the light states.
        effects : WeatherEffects
            The weather (``effects.k`` picks the bank entries of this frame).
        """
        if self.mode == "topdown":
            return self._topdown(ego, scene, effects)
        x, y, psi = ego
        c, s = math.cos(psi), math.sin(psi)
        camx, camy = x + self.mf * c, y + self.mf * s
        T = np.array([[c, s, camx], [s, -c, camy], [0.0, 0.0, 1.0]])
        img = np.empty((self.h, self.w, 3), np.uint8)
        img[: self.v0] = effects.sky
        v0, vs = self.v0, self.vs
        if vs > v0:
            cv2.warpPerspective(self.far.image, self.M_far @ T @ self.G, (self.w, vs - v0),
                                dst=img[v0:vs], flags=self.interp,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=self.border)
        if self.h > vs:
            cv2.warpPerspective(self.map.image, self.M @ T @ self.G_near, (self.w, self.h - vs),
                                dst=img[vs:], flags=self.interp,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=self.border)
        cam, back = complex(camx, camy), complex(c, -s)
        lamps = self._boxes(img, cam, back, scene)
        heads = self._poles(img, cam, back, scene.light_state) + lamps
        img = effects.apply(img)
        for centre, r, col in heads:
            cv2.circle(img, centre, r, col, -1, cv2.LINE_AA, SHIFT)
        return effects.finish(img, effects.k)

    def _uv(self, fwd: np.ndarray, right: np.ndarray, up: np.ndarray | float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel ``(u, v)`` and depth of camera-relative points (forward, right, up) [m]."""
        zc = self.ct * fwd - self.st * up
        zs = np.maximum(zc, 1e-3)
        v = self.cy - self.f * (self.st * fwd + self.ct * up) / zs
        return self.cx + self.f * right / zs, v, zc

    def _boxes(self, img: np.ndarray, cam: complex, back: complex, scene: Scene
               ) -> list[tuple[tuple[int, int], int, tuple[int, int, int]]]:
        """Actors as projected 3D boxes, far to near (``back`` = conj of the view direction).

        Returns the lamps of the first ``scene.lamps`` actors (emissive, drawn later).
        """
        rel = (scene.pos - cam) * back
        fwd, right = rel.real, -rel.imag
        idx = np.flatnonzero((fwd > 1.0) & (fwd < self.maxd)
                             & (np.abs(right) < fwd * self.tan_half + 4.0))
        lamps: list[tuple[tuple[int, int], int, tuple[int, int, int]]] = []
        if not len(idx):
            return lamps
        idx = idx[np.argsort(-fwd[idx])]
        f, st, ct = self.f, self.st, self.ct
        one = 1 << SHIFT
        rc = (scene.pos[idx, None] + scene.dir[idx, None] * scene.corners[idx] - cam) * back
        fw = rc.real[:, :, None]  # [k, 4, 1]
        up = scene.up[idx][:, None, :]  # [k, 1, 2]: bottom, top relative to the camera
        z = ct * fw - st * up  # [k, 4, 2]
        inv = f / np.maximum(z, 1e-3)
        u = self.cx - rc.imag[:, :, None] * inv
        v = self.cy - (st * fw + ct * up) * inv
        pts = (np.stack([u, v], -1) * one).astype(np.int32)
        tops = np.ascontiguousarray(pts[:, :, 1, :])
        ok = (z.reshape(len(idx), 8).min(1) > 0.3).tolist()
        colours, sel = scene.colours, idx.tolist()
        for n, k in enumerate(sel):
            if not ok[n]:
                continue
            body, lid = colours[k]
            cv2.fillConvexPoly(img, cv2.convexHull(pts[n].reshape(8, 2)), body, cv2.LINE_AA,
                               SHIFT)
            cv2.fillConvexPoly(img, tops[n], lid, cv2.LINE_AA, SHIFT)
            if k >= scene.lamps:  # lamps on at night only
                continue
            rear = (scene.dir[k] * back).real > 0
            # seen from behind: red tail lamps at the rear corners, else white head lamps
            spots = [(a, 0.55, 0.15 * inv[n, 0, 0]) for a in (0.0, 1.0)]
            colour = TAIL_LAMP if rear else HEAD_LAMP
            # spot: at fraction a from the left to the right corner of the face seen (rear:
            # corners 2, 3; front: 0, 1), at height fraction w of the box, radius [px]
            c0, c1 = pts[n, 2:4] if rear else pts[n, 0:2]  # each [2 (bottom, top), 2 (u, v)]
            for a, w, radius in spots:
                (u, vb), (_, vt) = c0 + (c1 - c0) * a
                r = max(int(radius * one), one // 2)
                lamps.append(((int(u), int(vb + (vt - vb) * w)), r, colour))
        return lamps

    def _poles(self, img: np.ndarray, cam: complex, back: complex, state: np.ndarray
               ) -> list[tuple[tuple[int, int], int, tuple[int, int, int]]]:
        """Draw light poles; return the heads (emissive, drawn after the weather)."""
        rel = (self.pole - cam) * back
        fwd, right = rel.real, -rel.imag
        vis = np.flatnonzero((fwd > 2.0) & (fwd < self.maxd) & (np.abs(right) < fwd * 1.5))
        if not len(vis):
            return []
        # few lights are in view: plain float arithmetic beats numpy's per-call cost here
        f, cx, cy, st, ct, mh = self.f, self.cx, self.cy, self.st, self.ct, self.mh
        one = 1 << SHIFT
        facing = (self.pole_dir[vis] * back).real.tolist()
        heads = []
        for k, fw, rt, lit in zip(vis.tolist(), fwd[vis].tolist(), right[vis].tolist(), facing,
                                  strict=True):
            z0, z1 = ct * fw + st * mh, ct * fw - st * (3.4 - mh)
            u0, u1 = cx + f * rt / z0, cx + f * rt / z1
            v0 = cy - f * (st * fw - ct * mh) / z0
            v1 = cy - f * (st * fw + ct * (3.4 - mh)) / z1
            p1 = (int(u1 * one), int(v1 * one))
            cv2.line(img, (int(u0 * one), int(v0 * one)), p1, (90, 90, 90), 1, cv2.LINE_AA,
                     SHIFT)
            colour = LIGHT_COLOURS[int(state[k])] if lit > 0.5 else (45, 45, 45)
            heads.append((p1, max(int(0.35 * f / z1 * one), one), colour))
        return heads

    def _topdown(self, ego: tuple[float, float, float], scene: Scene, effects) -> np.ndarray:
        x, y, psi = ego
        c, s = math.cos(psi), math.sin(psi)
        k = 1.0 / self.td_ppm
        ucen, vcen = self.w / 2, self.h * 0.7
        # dst (u, v) -> world: forward = (vcen - v) k, right = (u - ucen) k
        A = np.array([[s * k, -c * k, x - s * k * ucen + c * k * vcen],
                      [-c * k, -s * k, y + c * k * ucen + s * k * vcen],
                      [0.0, 0.0, 1.0]])
        A = (self.M @ A)[:2]
        img = cv2.warpAffine(self.map.image, A, (self.w, self.h), flags=self.interp,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=self.border)
        ego_c, back = complex(x, y), complex(c, -s)

        def to_img(p: np.ndarray) -> np.ndarray:
            rel = (p - ego_c) * back
            return _fp(np.stack([ucen - rel.imag / k, vcen - rel.real / k], -1))

        pts = to_img(scene.pos[:, None] + scene.dir[:, None] * scene.corners)
        for i in range(len(pts)):
            cv2.fillConvexPoly(img, pts[i], scene.colours[i][0], cv2.LINE_AA, SHIFT)
        ego_pts = to_img(ego_c + complex(c, s) * (CAR_LENGTH * LX + 1j * CAR_WIDTH * LY))
        cv2.fillConvexPoly(img, ego_pts, (255, 255, 255), cv2.LINE_AA, SHIFT)
        img = effects.apply(img)
        lp = to_img(self.pole).tolist()
        st = scene.light_state.tolist()
        for i in range(len(lp)):
            cv2.circle(img, lp[i], 3 << SHIFT, LIGHT_COLOURS[st[i]], -1, cv2.LINE_AA, SHIFT)
        return effects.finish(img, effects.k)


LX = np.array([1, 1, -1, -1]) * 0.5  # footprint corners, along the heading
LY = np.array([1, -1, -1, 1]) * 0.5  # and to the left of it


@dataclass
class Scene:
    """What the camera draws besides the map; positions are complex ``x + iy`` [m].

    Parameters
    ----------
    pos, dir : numpy.ndarray
        ``[M]`` complex centres [m] and unit heading directions of the actors.
    corners : numpy.ndarray
        ``[M, 4]`` complex footprint corners in the actor frame [m] (static).
    up : numpy.ndarray
        ``[M, 2]`` heights of the box bottom and top relative to the camera [m].
    colours : list[tuple[tuple[int, int, int], tuple[int, int, int]]]
        Per actor, RGB of the sides and of the top.
    light_state : numpy.ndarray
        ``[K]`` int light states (index into ``LIGHT_COLOURS``).
    lamps : int
        The first ``lamps`` actors show head/tail lamps (NPC vehicles at night).
    """

    pos: np.ndarray
    dir: np.ndarray
    corners: np.ndarray
    up: np.ndarray
    colours: list[tuple[tuple[int, int, int], tuple[int, int, int]]]
    light_state: np.ndarray
    lamps: int = 0


def actor_shapes(n_vehicles: int, n_peds: int, n_parked: int, vehicle_colour: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """Static per-actor drawing data for vehicles, then pedestrians, then parked cars.

    Returns length, width, height ``[M]`` [m], footprint corners ``[M, 4]`` complex [m]
    and the side/top colours (see :class:`Scene`).
    """
    length = np.concatenate([np.full(n_vehicles, CAR_LENGTH), np.full(n_peds, PED_SIZE),
                             np.full(n_parked, CAR_LENGTH)])
    width = np.concatenate([np.full(n_vehicles, CAR_WIDTH), np.full(n_peds, PED_SIZE),
                            np.full(n_parked, CAR_WIDTH)])
    height = np.concatenate([np.full(n_vehicles, 1.5), np.full(n_peds, 1.75),
                             np.full(n_parked, 1.5)])
    corners = length[:, None] * LX + 1j * width[:, None] * LY
    sides = [tuple(int(q) for q in CAR_COLOURS[k]) for k in vehicle_colour]
    sides += [PED_COLOUR] * n_peds + [PARKED_COLOUR] * n_parked
    colours = [(c, tuple(min(int(q * 1.25 + 20), 255) for q in c)) for c in sides]
    return length, width, height, corners, colours


def route_map(name: str, points: np.ndarray, ppm: float = 4.0) -> np.ndarray:
    """The map of town ``name`` with a route ``[N, 2]`` [m] drawn on it, ``[rows, cols, 3]`` RGB.

    Lights are dots at their poles; the route runs from a green dot to a red one.
    """
    m = town_map(name, ppm)
    img = m.image.copy()
    px = _fp(m.to_px(points))
    cv2.polylines(img, [px], False, (30, 120, 255), max(int(0.8 * ppm), 1), cv2.LINE_AA, SHIFT)
    for pole in get_town(name).light_pole:
        cv2.circle(img, tuple(_fp(m.to_px(pole))), int(0.8 * ppm) << SHIFT, (255, 60, 60), -1,
                   cv2.LINE_AA, SHIFT)
    for pt, col in ((points[0], (0, 200, 0)), (points[-1], (220, 0, 0))):
        cv2.circle(img, tuple(_fp(m.to_px(pt))), int(3 * ppm) << SHIFT, col, -1, cv2.LINE_AA,
                   SHIFT)
    return img
