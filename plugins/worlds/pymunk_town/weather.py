"""Weathers: lighting and colour, rain streaks, sensor noise, night with a headlight cone.

Each weather is a :class:`WeatherSpec`; :class:`WeatherEffects` precomputes, for one
camera size and one episode seed, everything a frame needs (a colour look-up table, the
sky, a headlight/ambient mask, banks of rain layers and noise frames), so applying a
weather costs a few saturating OpenCV array operations per frame. The bank entry used
at each slot is drawn from the episode's generator: frames are deterministic per seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class WeatherSpec:
    """One weather.

    Parameters
    ----------
    name : str
        CARLA-style name.
    sky_top, sky_horizon : tuple[int, int, int]
        RGB sky gradient.
    gain : tuple[float, float, float]
        Per-channel tint of the scene.
    desaturate : float
        Blend of each pixel towards its grey level in [0, 1] (overcast, rain).
    lift : float
        Grey level added after the tint (haze) [0..255].
    ambient : float
        Scene brightness away from the headlights, 1 = daylight.
    headlights : bool
        Night: the ego's headlight cone lights the road, NPC lights glow.
    rain : float
        Rain streak density in [0, 1].
    noise : float
        Sensor noise standard deviation [grey levels].
    friction : float
        Tyre-road friction coefficient mu.
    """

    name: str
    sky_top: tuple[int, int, int]
    sky_horizon: tuple[int, int, int]
    gain: tuple[float, float, float]
    desaturate: float
    lift: float
    ambient: float
    headlights: bool
    rain: float
    noise: float
    friction: float


WEATHERS: dict[str, WeatherSpec] = {
    w.name: w
    for w in (
        WeatherSpec("ClearNoon", (60, 120, 215), (175, 205, 235), (1.0, 1.0, 1.0), 0.0, 0.0,
                    1.0, False, 0.0, 2.0, 1.0),
        WeatherSpec("CloudySunset", (85, 80, 115), (245, 160, 95), (1.10, 0.85, 0.68), 0.3, 0.0,
                    0.85, False, 0.0, 3.0, 1.0),
        WeatherSpec("SoftRainDawn", (110, 115, 135), (205, 180, 170), (0.92, 0.90, 1.0), 0.45,
                    18.0, 0.7, False, 0.35, 4.0, 0.8),
        WeatherSpec("HardRainNight", (8, 10, 22), (28, 30, 45), (0.85, 0.9, 1.05), 0.5, 0.0,
                    0.15, True, 0.9, 7.0, 0.65),
    )
}

BANK = 6  # rain layers and noise frames per episode


class WeatherEffects:
    """Per-frame weather operations for one camera size and one episode.

    Parameters
    ----------
    spec : WeatherSpec
        The weather.
    height, width : int
        Frame size [px].
    horizon : int
        First row below the horizon (0 for a top-down view: no sky); the weather
        tints and darkens from there down.
    sky_rows : int
        Rows filled by :attr:`sky` (the ground is drawn below them, haze between the
        horizon and them).
    cone : numpy.ndarray | None
        ``[height, width]`` float32 headlight intensity in [0, 1] (night only).
    rng : numpy.random.Generator
        Episode generator for the banks.
    """

    def __init__(self, spec: WeatherSpec, height: int, width: int, horizon: int, sky_rows: int,
                 cone: np.ndarray | None, rng: np.random.Generator) -> None:
        self.spec = spec
        day = 1.0 if spec.headlights else spec.ambient
        grey = np.full((3, 3), 1.0 / 3.0)
        mix = (1 - spec.desaturate) * np.eye(3) + spec.desaturate * grey
        tint = np.zeros((3, 4))
        tint[:, :3] = day * np.diag(spec.gain) @ mix
        tint[:, 3] = spec.lift
        identity = np.allclose(tint[:, :3], np.eye(3)) and spec.lift == 0
        self.tint = None if identity else tint
        t = np.clip(np.arange(max(sky_rows, 1)) / max(horizon, 1), 0.0, 1.0)[:, None]
        sky = (1 - t) * np.array(spec.sky_top) + t * np.array(spec.sky_horizon)
        self.sky = np.ascontiguousarray(
            np.broadcast_to(sky[:, None, :], (max(sky_rows, 1), width, 3)).astype(np.uint8))
        self.horizon = horizon
        self.mask = None
        if spec.headlights:
            light = spec.ambient + (1.0 - spec.ambient) * (cone if cone is not None else 0.0)
            light = np.clip(light[horizon:], 0.0, 1.0)
            self.mask = np.repeat((255 * light)[:, :, None], 3, 2).astype(np.uint8)
        self.rain = []
        n_streaks = int(spec.rain * height * width / 180)
        for _ in range(BANK if n_streaks else 0):
            layer = np.zeros((height, width, 3), np.uint8)
            x0 = rng.uniform(0, width, n_streaks)
            y0 = rng.uniform(0, height, n_streaks)
            ln = rng.uniform(0.04, 0.12, n_streaks) * height
            lvl = rng.uniform(25, 70, n_streaks)
            for a, b, c, d in zip(x0, y0, ln, lvl, strict=True):
                cv2.line(layer, (int(a), int(b)), (int(a - 0.25 * c), int(b + c)),
                         (int(d), int(d), int(d + 10)), 1)
            self.rain.append(layer)
        # noise frames with a rain layer folded into their positive part: two ops per frame
        self.noise = []
        for k in range(BANK if spec.noise > 0 or self.rain else 0):
            n = rng.normal(0.0, spec.noise, (height, width, 3))
            pos = np.clip(n, 0, 255).astype(np.uint8)
            if self.rain:
                pos = cv2.add(pos, self.rain[k])
            self.noise.append((pos, np.clip(-n, 0, 255).astype(np.uint8)))

    def apply(self, img: np.ndarray) -> np.ndarray:
        """Tint and darken, in place, the ground rows of ``img`` ``[H, W, 3]`` uint8.

        The sky is drawn in the weather's colours already; emissive lights come after.
        """
        ground = img[self.horizon:]
        if self.tint is not None:
            cv2.transform(ground, self.tint, dst=ground)
        if self.mask is not None:
            cv2.multiply(ground, self.mask, dst=ground, scale=1.0 / 255.0)
        return img

    def finish(self, img: np.ndarray, k: int) -> np.ndarray:
        """Rain and sensor noise, using bank entry ``k``."""
        if self.noise:
            pos, neg = self.noise[k % len(self.noise)]
            img = cv2.subtract(cv2.add(img, pos), neg)
        return img
