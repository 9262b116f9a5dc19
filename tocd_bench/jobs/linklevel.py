"""Link-level mode: codec x channel on frames rendered from the world, without a closed loop.

``tocd-bench link [overrides]`` (primary config ``link.yaml``, schema
:class:`~tocd_bench.config.schema.LinkRunConfig`) renders test frames by driving
``agent`` (the expert by default) through the world's towns in every weather, sends
each frame through the same :class:`~tocd_bench.loop.transport.Transport` the closed loop
uses (codec -> digital link or channel -> decoder) and measures per frame:

- PSNR [dB] over the RGB pixels, ``10 log10(255^2 / MSE)``, capped at
  :data:`PSNR_CAP` for an identical frame;
- SSIM (:func:`ssim`, Wang et al. 2004, mean over the R, G and B channels);
- the achieved bandwidth ratio l_z / l_x (channel uses over ``H * W * 3``);
- block errors, and frame failure: the decoder gave up or any block failed its CRC.

What a lost frame counts for follows ``loop.failure_policy``, as at the edge of the
closed loop: ``hold`` (default) scores the last frame that decoded, from the same
route, against the frame that was sent (a stale frame: ``frames.every`` slots older
per loss), or a mid-grey frame when none decoded yet; ``grey`` scores a mid-grey
frame; ``skip`` leaves the frame out of PSNR and SSIM. A frame that decodes despite
block errors is scored as decoded (a damaged image). The frame failure rate is
reported beside the quality in any case, so ``skip`` gives the quality of the frames
that arrived and the rate at which they did not.

The record (kind ``link``) holds one row per weather in ``episodes``; per-frame series
(``psnr``, ``ssim``, ``ratio``, ``lost``, ``block_errors``, ``quality``) go to
``frames.npz`` under ``<row>/<name>``.

Reproducibility: frames come from the episode seeds of the closed loop
(:func:`~tocd_bench.loop.closed_loop.episode_seed` of (``frames.seed``, town, route, weather, 0)),
so they are the frames the loop's first repetition films when the same agent drives
with no delay over an error-free link (checked by hand for the expert). The codec,
channel and link draws of a weather are seeded from (``frames.seed``, weather) alone,
so every point of a sweep sees the same frames and the same random stream.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tocd_bench.config.schema import FramesConfig
from tocd_bench.contract import Agent, Delay, EdgeObservation, World
from tocd_bench.jobs.progress import progress_bar
from tocd_bench.jobs.runner import Job, build_plugins, run_job, to_dataclass
from tocd_bench.link import DigitalLink, LinkConfig
from tocd_bench.loop.closed_loop import FAILURE_POLICIES, episode_seed
from tocd_bench.loop.transport import Transport, plugin_error

PSNR_CAP = 100.0  # [dB] PSNR of an identical frame (MSE = 0)
SSIM_K = (0.01, 0.03)  # Wang et al. 2004 constants K1, K2
SSIM_WINDOW, SSIM_SIGMA = 11, 1.5  # Gaussian window [px] and its standard deviation [px]
GREY = 128

_CACHE: dict[str, list[Segment]] = {}
_CACHE_SIZE = 4  # frame sets kept per process (a sweep reuses one)


# ------------------------------------------------------------------ metrics


def psnr(reference: np.ndarray, image: np.ndarray) -> float:
    """Peak signal-to-noise ratio of ``image`` against ``reference`` [dB].

    Input
    -----
    reference, image : [H, W, C] uint8

    Output
    ------
    : float, ``10 log10(255^2 / MSE)`` over all pixels and channels, at most
    :data:`PSNR_CAP`.
    """
    mse = float(np.mean((reference.astype(np.float64) - image.astype(np.float64)) ** 2))
    if mse == 0.0:
        return PSNR_CAP
    return min(PSNR_CAP, 10.0 * math.log10(255.0**2 / mse))


def ssim(reference: np.ndarray, image: np.ndarray) -> float:
    """Structural similarity (Wang, Bovik, Sheikh, Simoncelli 2004), mean over channels.

    Local means, variances and the covariance are weighted by an 11 x 11 Gaussian window
    (sigma 1.5 px), with C1 = (0.01 L)^2, C2 = (0.03 L)^2 and L = 255, as in the paper's
    reference implementation; the SSIM map is averaged over the positions where the
    window lies wholly inside the image ("valid"), then over the R, G and B channels.

    Input
    -----
    reference, image : [H, W, C] uint8, H and W >= 11

    Output
    ------
    : float in [-1, 1]; 1 for identical images.
    """
    import cv2

    if reference.shape != image.shape:
        raise ValueError(f"ssim needs equal shapes, got {reference.shape} and {image.shape}")
    if min(reference.shape[:2]) < SSIM_WINDOW:
        raise ValueError(f"ssim needs images of at least {SSIM_WINDOW} x {SSIM_WINDOW} px")
    c1, c2 = (SSIM_K[0] * 255.0) ** 2, (SSIM_K[1] * 255.0) ** 2
    x = reference.astype(np.float64)
    y = image.astype(np.float64)
    r = SSIM_WINDOW // 2

    def blur(a: np.ndarray) -> np.ndarray:
        # the window is separable; cropping r px keeps the positions where it fits
        out = cv2.GaussianBlur(a, (SSIM_WINDOW, SSIM_WINDOW), SSIM_SIGMA,
                               borderType=cv2.BORDER_REFLECT)
        return out[r:-r, r:-r]

    mx, my = blur(x), blur(y)
    vx = blur(x * x) - mx * mx
    vy = blur(y * y) - my * my
    cxy = blur(x * y) - mx * my
    score = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(score.mean())


# ------------------------------------------------------------------ frames


@dataclass
class Segment:
    """Frames sampled from one drive.

    Parameters
    ----------
    weather, town : str
    route : int
    seed : int
        The episode seed the world was reset from
        (:func:`~tocd_bench.loop.closed_loop.episode_seed`).
    slots : numpy.ndarray
        ``[n]`` int, capture slot of each frame.
    images : numpy.ndarray
        ``[n, H, W, 3]`` uint8 RGB.
    """

    weather: str
    town: str
    route: int
    seed: int
    slots: np.ndarray
    images: np.ndarray


def frame_plan(world: World, fc: FramesConfig) -> dict[str, list[tuple[str, int]]]:
    """Frames to take per weather and town: ``{weather: [(town, count), ...]}``.

    The ``per_weather`` frames of a weather are spread over the towns as evenly as
    they go (the first towns take one more when it does not divide).
    """
    if fc.per_weather < 1 or fc.every < 1 or fc.warmup < 0:
        raise ValueError(
            "frames.per_weather and frames.every must be >= 1 and frames.warmup >= 0, got "
            f"{fc.per_weather}, {fc.every}, {fc.warmup}"
        )
    towns = list(fc.towns) if fc.towns is not None else world.towns("test")
    weathers = list(fc.weathers) if fc.weathers is not None else world.weathers()
    if not towns or not weathers:
        raise ValueError("frames.towns and frames.weathers must not be empty")
    plan = {}
    for weather in weathers:
        for town in towns:
            world.validate({"town": town, "route": None, "weather": weather})
        share, extra = divmod(fc.per_weather, len(towns))
        counts = [(town, share + (i < extra)) for i, town in enumerate(towns)]
        plan[weather] = [(town, n) for town, n in counts if n > 0]
    return plan


def render_frames(
    world: World, agent: Agent, names: dict[str, str], fc: FramesConfig,
    on_frame: Any = None,
) -> list[Segment]:
    """Drive ``agent`` through ``world`` and sample frames as :class:`FramesConfig` says.

    In each (weather, town) the routes are driven in turn, starting from the route
    numbered like the weather (so weathers see different streets), until the town's
    share of frames is filled; frame j of a route is captured at slot
    ``warmup + j * every``. ``on_frame(n)`` is told of each n frames captured.

    Output
    ------
    : list of :class:`Segment`, in plan order (weather, then town, then route).
    """
    if "latent" in agent.consumes:
        raise ValueError(f"agent {names['agent']!r} needs latents; the frames' driver must "
                         "drive from images or privileged state (e.g. agent=expert)")
    agent.bind_world(world)
    segments = []
    for w_index, (weather, towns) in enumerate(frame_plan(world, fc).items()):
        for town, count in towns:
            routes = world.routes(town)
            taken = 0
            for r_step in range(len(routes)):
                route = routes[(w_index + r_step) % len(routes)]
                seg = _drive(world, agent, names, fc, weather, town, route, count - taken)
                if on_frame is not None:
                    on_frame(len(seg.slots))
                if len(seg.slots):
                    segments.append(seg)
                taken += len(seg.slots)
                if taken == count:
                    break
            if taken < count:
                raise ValueError(
                    f"the routes of {town} in {weather} yield only {taken} of {count} frames "
                    f"at frames.every={fc.every}, frames.warmup={fc.warmup}: lower them or "
                    "frames.per_weather, or add frames.towns"
                )
    return segments


def _drive(
    world: World, agent: Agent, names: dict[str, str], fc: FramesConfig,
    weather: str, town: str, route: int, wanted: int,
) -> Segment:
    seed = episode_seed(int(fc.seed), town, route, weather, 0)
    # the closed loop's split of the episode seed (world, codec, channel, agent)
    world_ss, _, _, agent_ss = np.random.SeedSequence(seed).spawn(4)
    agent.seed(np.random.default_rng(agent_ss))
    try:
        obs, info = world.reset(int(world_ss.generate_state(1)[0]),
                                {"town": town, "route": route, "weather": weather})
    except ValueError:
        raise
    except Exception as exc:
        raise plugin_error(names, "world", exc) from exc
    agent.reset(info["route"])
    slots, images = [], []
    last = fc.warmup + (wanted - 1) * fc.every
    for slot in range(last + 1):
        if slot >= fc.warmup and (slot - fc.warmup) % fc.every == 0:
            slots.append(slot)
            images.append(obs.image.copy())
        if slot == last:
            break
        edge = EdgeObservation(now=slot, measurements=obs.measurements, delay=Delay(),
                               image=obs.image, latent=None, csi=None,
                               privileged=obs.privileged if agent.reads_privileged else None,
                               stale=0)
        try:
            action = agent.act(edge).clipped()
        except Exception as exc:
            raise plugin_error(names, "agent", exc) from exc
        try:
            obs, _, terminated, truncated, _ = world.step(action)
        except Exception as exc:
            raise plugin_error(names, "world", exc) from exc
        if terminated or truncated:
            break
    shape = (0, *obs.image.shape)
    return Segment(weather, town, route, seed, np.asarray(slots, dtype=np.int64),
                   np.stack(images) if images else np.zeros(shape, np.uint8))


def cached_frames(
    cfg: DictConfig, world: World, agent: Agent, names: dict[str, str], fc: FramesConfig,
    on_frame: Any = None,
) -> list[Segment]:
    """:func:`render_frames`, memoised per process on the world, agent and frames config."""
    key = json.dumps(
        [OmegaConf.to_container(cfg[k], resolve=True) for k in ("world", "agent", "frames")],
        sort_keys=True, default=str,
    )
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = render_frames(world, agent, names, fc, on_frame)
    elif on_frame is not None:
        on_frame(sum(len(s.slots) for s in _CACHE[key]))
    return _CACHE[key]


# ------------------------------------------------------------------ the job


def link_job(cfg: DictConfig) -> str:
    """Hydra task of ``tocd-bench link``: measure ``cfg``'s codec and channel; returns the
    job's output folder (its record, kind ``link``, is written there even on failure)."""
    return run_job(cfg, "link", {"frames.seed": int(cfg.frames.seed)}, _link)


def transmit_seed(base: int, weather: str) -> int:
    """Seed of the codec, channel and link draws of one weather (63 bits)."""
    key = f"{base}|link|{weather}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "little") >> 1


def _link(cfg: DictConfig, job: Job) -> None:
    policy = str(cfg.loop.failure_policy)
    if policy not in FAILURE_POLICIES:
        raise ValueError(f"unknown loop.failure_policy {policy!r}; "
                         f"choose from {', '.join(FAILURE_POLICIES)}")
    fc = to_dataclass(FramesConfig, cfg.frames)
    built = build_plugins(cfg, job)
    codec, channel, names = built["codec"], built["channel"], job.choices
    link = DigitalLink(to_dataclass(LinkConfig, cfg.link))
    transport = Transport(codec, channel, link, names)
    world = built["world"]
    fc_plan = frame_plan(world, fc)
    total = sum(n for towns in fc_plan.values() for _, n in towns)
    with progress_bar(job.progress, "frames {task.fields[psnr]}") as progress:
        label = f"{names['codec']} · {names['channel']}"
        render = progress.add_task(f"frames ({names['agent']} drives)", total=total, psnr="")
        segments = cached_frames(cfg, world, built["agent"], names, fc,
                                 lambda n: progress.advance(render, n))
        task = progress.add_task(label, total=total, psnr="-")
        for weather in fc_plan:
            mine = [s for s in segments if s.weather == weather]
            row, series = _measure(transport, link, codec, channel, mine, fc, policy,
                                   lambda p: progress.update(task, advance=1, psnr=p))
            job.frames.update({f"{len(job.episodes)}/{k}": v for k, v in series.items()})
            job.episodes.append(row)
    world.close()


def _measure(
    transport: Transport, link: DigitalLink, codec: Any, channel: Any,
    segments: list[Segment], fc: FramesConfig, policy: str, on_frame: Any,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Send one weather's frames; returns its record row and per-frame series."""
    weather = segments[0].weather
    seed = transmit_seed(int(fc.seed), weather)
    codec_ss, channel_ss, link_ss = np.random.SeedSequence(seed).spawn(3)
    codec.seed(np.random.default_rng(codec_ss))
    channel.seed(np.random.default_rng(channel_ss))
    link.seed(np.random.default_rng(link_ss))
    started = time.perf_counter()
    stage_s = {"encode": 0.0, "link": 0.0, "decode": 0.0, "metrics": 0.0}
    psnrs, ssims = [], []  # per frame; NaN where nothing is shown (skip)
    ratio, lost, decode_failed, block_errors, blocks, quality = [], [], [], [], [], []
    damaged = []  # decoded from a stream the decoder found damaged
    side_bits: list[int] = []  # per frame, for codecs that report side information
    for seg in segments:
        held: np.ndarray | None = None  # last decoded frame of this drive
        for image in seg.images:
            sent = transport.send(image)
            for stage, seconds in sent.stage_s.items():
                stage_s[stage] += seconds
            t0 = time.perf_counter()
            decoded = sent.decoded.image
            # a decoder that returns another shape has failed too; a latent has no pixels
            # to score, only whether it arrived
            ok = sent.decoded.ok and (
                sent.decoded.latent is not None if codec.delivers == "latent"
                else decoded is not None and decoded.shape == image.shape)
            shown: np.ndarray | None
            if codec.delivers == "latent":
                shown = None
            elif ok:
                shown = held = decoded
            elif policy == "hold" and held is not None:
                shown = held
            elif policy == "skip":
                shown = None
            else:
                shown = np.full_like(image, GREY)
            psnrs.append(psnr(image, shown) if shown is not None else math.nan)
            ssims.append(ssim(image, shown) if shown is not None else math.nan)
            stage_s["metrics"] += time.perf_counter() - t0
            ratio.append(sent.channel_uses / image.size)
            decode_failed.append(not ok)
            damaged.append(ok and sent.decoded.damaged)
            lost.append(not ok or sent.block_errors > 0)
            blocks.append(sent.blocks)
            block_errors.append(sent.block_errors)
            if "quality" in sent.meta:
                quality.append(float(sent.meta["quality"]))
            if "side_bits" in sent.meta:
                side_bits.append(int(sent.meta["side_bits"]))
            on_frame(f"{psnrs[-1]:5.1f} dB" if shown is not None else
                     "lost" if not ok else "latent")
    n = len(ratio)
    n_blocks = int(np.sum(blocks))
    row: dict[str, Any] = {
        "weather": weather,
        "towns": sorted({s.town for s in segments}),
        "routes": [[s.town, s.route] for s in segments],
        "seed": seed,
        "frames": n,
        "psnr": _nanmean(psnrs),
        "ssim": _nanmean(ssims),
        "ratio": float(np.mean(ratio)),
        "ratio_min": float(np.min(ratio)),
        "ratio_max": float(np.max(ratio)),
        "block_error_rate": int(np.sum(block_errors)) / n_blocks if n_blocks else None,
        "frame_failure_rate": float(np.mean(lost)),
        "decode_failure_rate": float(np.mean(decode_failed)),
        "counts": {"frames": n, "lost_frames": int(np.sum(lost)),
                   "damaged_frames": int(np.sum(damaged)), "blocks": n_blocks,
                   "block_errors": int(np.sum(block_errors))},
        "wall_time_s": time.perf_counter() - started,
        "timing_ms_per_frame": {k: 1e3 * v / max(n, 1) for k, v in stage_s.items()},
        **({"side_bits_per_frame": float(np.mean(side_bits))} if side_bits else {}),
    }
    series = {"psnr": np.asarray(psnrs, np.float32), "ssim": np.asarray(ssims, np.float32),
              "ratio": np.asarray(ratio, np.float32), "lost": np.asarray(lost, np.uint8),
              "block_errors": np.asarray(block_errors, np.int32)}
    if quality:
        series["quality"] = np.asarray(quality, np.float32)
    return row, series


def _nanmean(values: list[float]) -> float | None:
    shown = [v for v in values if not math.isnan(v)]
    return float(np.mean(shown)) if shown else None
