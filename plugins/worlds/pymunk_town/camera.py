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
    """

    def __init__(self, town: Town, height: int, width: int, mode: str, fov: float,
                 mount_height: float, mount_forward: float, pitch: float, max_distance: float,
                 ppm: float, topdown_range: float) -> None:
        if mode not in ("forward", "topdown"):
            raise ValueError(f"unknown camera mode {mode!r}; choose from ['forward', 'topdown']")
        self.town = town
        self.map = town_map(town.name, ppm)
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
        self.border = tuple(int(c) for c in GRASS)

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
            Other actors and lights.
        effects : WeatherEffects
            The weather (``effects.k`` picks the bank entries of this frame).
        """
        if self.mode == "topdown":
            return self._topdown(ego, scene, effects)
        x, y, psi = ego
        c, s = math.cos(psi), math.sin(psi)
        camx, camy = x + self.mf * c, y + self.mf * s
        T = np.array([[c, s, camx], [s, -c, camy], [0.0, 0.0, 1.0]])
        H = self.M @ T @ self.G
        img = np.empty((self.h, self.w, 3), np.uint8)
        img[: self.v0] = effects.sky
        cv2.warpPerspective(self.map.image, H, (self.w, self.h - self.v0), dst=img[self.v0:],
                            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=self.border)
        heads = self._actors(img, camx, camy, c, s, scene)
        img = effects.apply(img)
        for centre, r, col in heads:
            cv2.circle(img, centre, r, col, -1, cv2.LINE_AA, SHIFT)
        return effects.finish(img, effects.k)

    def _project(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, camx: float, camy: float,
                 c: float, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dx, dy = X - camx, Y - camy
        fwd = dx * c + dy * s
        right = dx * s - dy * c
        up = Z - self.mh
        st, ct = math.sin(self.th), math.cos(self.th)
        zc = ct * fwd - st * up
        yc = -st * fwd - ct * up
        zs = np.maximum(zc, 1e-3)
        return self.cx + self.f * right / zs, self.cy + self.f * yc / zs, zc

    def _actors(self, img: np.ndarray, camx: float, camy: float, c: float, s: float,
                scene: Scene) -> list[tuple[tuple[int, int], int, tuple[int, int, int]]]:
        xy, hd, ln, wd, ht, col = scene.xy, scene.heading, scene.length, scene.width, \
            scene.height, scene.colour
        dx, dy = xy[:, 0] - camx, xy[:, 1] - camy
        fwd = dx * c + dy * s
        right = dx * s - dy * c
        near = (fwd > 1.0) & (fwd < self.maxd) & (np.abs(right) < fwd * self.w / self.f + 4.0)
        idx = np.flatnonzero(near)
        if len(idx):
            idx = idx[np.argsort(-fwd[idx])]
            hc, hs = np.cos(hd[idx]), np.sin(hd[idx])
            lx = np.array([1, 1, -1, -1]) * 0.5
            ly = np.array([1, -1, -1, 1]) * 0.5
            cx_ = (xy[idx, :1] + ln[idx, None] * lx * hc[:, None]
                   - wd[idx, None] * ly * hs[:, None])
            cy_ = (xy[idx, 1:] + ln[idx, None] * lx * hs[:, None]
                   + wd[idx, None] * ly * hc[:, None])
            X = np.concatenate([cx_, cx_], 1)
            Y = np.concatenate([cy_, cy_], 1)
            Z = np.concatenate([np.zeros_like(cx_), np.repeat(ht[idx, None], 4, 1)], 1)
            u, v, zc = self._project(X, Y, Z, camx, camy, c, s)
            ok = zc.min(1) > 0.3
            pts = _fp(np.stack([u, v], -1))
            for k in np.flatnonzero(ok):
                colour = tuple(int(q) for q in col[idx[k]])
                hull = cv2.convexHull(pts[k])
                cv2.fillConvexPoly(img, hull, colour, cv2.LINE_AA, SHIFT)
                top = tuple(int(min(q * 1.25 + 20, 255)) for q in colour)
                cv2.fillConvexPoly(img, pts[k, 4:], top, cv2.LINE_AA, SHIFT)
        # traffic lights: pole (drawn now) and head (emissive, drawn after the weather)
        heads = []
        lp = scene.light_pole
        dx, dy = lp[:, 0] - camx, lp[:, 1] - camy
        fwd = dx * c + dy * s
        right = dx * s - dy * c
        vis = np.flatnonzero((fwd > 2.0) & (fwd < self.maxd) & (np.abs(right) < fwd * 1.5))
        if len(vis):
            X = np.repeat(lp[vis, :1], 2, 1)
            Y = np.repeat(lp[vis, 1:], 2, 1)
            Z = np.tile(np.array([0.0, 3.4]), (len(vis), 1))
            u, v, zc = self._project(X, Y, Z, camx, camy, c, s)
            pts = _fp(np.stack([u, v], -1))
            facing = np.cos(scene.light_heading[vis]) * c + np.sin(scene.light_heading[vis]) * s
            for k in range(len(vis)):
                cv2.line(img, tuple(pts[k, 0]), tuple(pts[k, 1]), (90, 90, 90), 1,
                         cv2.LINE_AA, SHIFT)
                r = max(int(0.35 * self.f / zc[k, 1] * (1 << SHIFT)), 1 << SHIFT)
                if facing[k] > 0.5:
                    colour = LIGHT_COLOURS[int(scene.light_state[vis[k]])]
                else:
                    colour = (45, 45, 45)
                heads.append((tuple(pts[k, 1]), r, colour))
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
        img = cv2.warpAffine(self.map.image, A, (self.w, self.h),
                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=self.border)

        def to_img(px: np.ndarray, py: np.ndarray) -> np.ndarray:
            dx, dy = px - x, py - y
            return _fp(np.stack([ucen + (dx * s - dy * c) / k, vcen - (dx * c + dy * s) / k], -1))

        xy, hd = scene.xy, scene.heading
        lx = np.array([1, 1, -1, -1]) * 0.5
        ly = np.array([1, -1, -1, 1]) * 0.5
        hc, hs = np.cos(hd)[:, None], np.sin(hd)[:, None]
        ln, wd = scene.length[:, None], scene.width[:, None]
        X = xy[:, :1] + ln * lx * hc - wd * ly * hs
        Y = xy[:, 1:] + ln * lx * hs + wd * ly * hc
        pts = to_img(X, Y)
        for i in range(len(xy)):
            cv2.fillConvexPoly(img, pts[i], tuple(int(q) for q in scene.colour[i]),
                               cv2.LINE_AA, SHIFT)
        ego_pts = to_img(x + CAR_LENGTH * lx * c - CAR_WIDTH * ly * s,
                         y + CAR_LENGTH * lx * s + CAR_WIDTH * ly * c)
        cv2.fillConvexPoly(img, ego_pts, (255, 255, 255), cv2.LINE_AA, SHIFT)
        img = effects.apply(img)
        mid = scene.light_pole
        lp = to_img(mid[:, 0], mid[:, 1])
        for i in range(len(mid)):
            cv2.circle(img, tuple(lp[i]), 3 << SHIFT, LIGHT_COLOURS[int(scene.light_state[i])],
                       -1, cv2.LINE_AA, SHIFT)
        return effects.finish(img, effects.k)


@dataclass
class Scene:
    """What the camera draws besides the map (all arrays share the actor axis ``M``).

    ``xy`` ``[M, 2]`` [m], ``heading`` ``[M]`` [rad], ``length``/``width``/``height`` ``[M]``
    [m], ``colour`` ``[M, 3]`` RGB; lights: ``light_pole`` ``[K, 2]`` [m], ``light_heading``
    ``[K]`` [rad], ``light_state`` ``[K]`` int.
    """

    xy: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    colour: np.ndarray
    light_pole: np.ndarray
    light_heading: np.ndarray
    light_state: np.ndarray


def actor_sizes(n_vehicles: int, n_peds: int, n_parked: int) -> tuple[np.ndarray, ...]:
    """Footprint length, width and height ``[M]`` [m] for vehicles, pedestrians, parked cars."""
    length = np.concatenate([np.full(n_vehicles, CAR_LENGTH), np.full(n_peds, PED_SIZE),
                             np.full(n_parked, CAR_LENGTH)])
    width = np.concatenate([np.full(n_vehicles, CAR_WIDTH), np.full(n_peds, PED_SIZE),
                            np.full(n_parked, CAR_WIDTH)])
    height = np.concatenate([np.full(n_vehicles, 1.5), np.full(n_peds, 1.75),
                             np.full(n_parked, 1.5)])
    return length, width, height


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
