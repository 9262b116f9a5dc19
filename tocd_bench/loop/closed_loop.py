"""The time-slotted closed loop: vehicle -> uplink -> edge -> agent -> downlink -> vehicle.

One slot is one world step of ``world.tau`` seconds. A frame captured at slot t
reaches the edge at ``t + delay.eu``; the command the agent decides at slot s is
executed at ``s + delay.agent + delay.downlink + delay.control``. Messages in
flight wait in slot-indexed queues, so any split of the delay is exact. The loop
knows no concrete plugin: it talks to the four bases of :mod:`tocd_bench.contract`.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tocd_bench.contract import (
    Action,
    Agent,
    Channel,
    ChannelOutput,
    Codec,
    Decoded,
    Delay,
    EdgeObservation,
    Measurements,
    Observation,
    World,
)
from tocd_bench.link import DigitalLink
from tocd_bench.loop.score import ScoreConfig, ScoreTracker
from tocd_bench.loop.transport import STAGES as TRANSPORT_STAGES
from tocd_bench.loop.transport import PluginRuntimeError, Transport, plugin_error

FAILURE_POLICIES = ("hold", "grey", "skip")
STAGES = (*TRANSPORT_STAGES, "agent", "world", "score")


def episode_seed(base: int, town: str, route: int, weather: str, repetition: int,
                 span: Sequence[float] | None = None) -> int:
    """A 63-bit seed from the episode's identity, independent of sweep order and parallelism;
    a section (``span`` [m] of the route) is another identity."""
    section = "" if span is None else f"|{float(span[0])!r}-{float(span[1])!r}"
    key = f"{base}|{town}|{route}|{weather}|{repetition}{section}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "little") >> 1


def episode_end(
    terminated: bool, truncated: bool, reason: str | None, slots: int, max_slots: int | None
) -> tuple[bool, str | None]:
    """After a world step: ``(completed, reason)``; the episode goes on while both are unset.

    The world's goal counts first, then the score's termination (deviation, blocked,
    timeout), then a world truncation, then the ``max_slots`` budget.
    """
    if terminated:
        return True, None
    if reason is not None:
        return False, reason
    if truncated:
        return False, "truncated"
    return False, "max_slots" if slots == max_slots else None


def check_pairing(codec: Codec, agent: Agent, codec_name: str, agent_name: str) -> None:
    """Refuse, before any episode, an agent that needs what the codec cannot deliver."""
    deliverable = {codec.delivers, "privileged"}
    missing = set(agent.consumes) - deliverable
    if missing:
        raise ValueError(
            f"agent {agent_name!r} needs {', '.join(sorted(missing))} but codec {codec_name!r} "
            f"delivers {codec.delivers}; pick a codec that delivers {', '.join(sorted(missing))}"
        )


@dataclass
class Arrival:
    """A frame as the edge holds it."""

    decoded: Decoded
    measurements: Measurements
    privileged: Any
    csi: ChannelOutput | None
    captured: int


@dataclass
class EpisodeStats:
    """Link and timing counters of one episode."""

    frames: int = 0
    failed_frames: int = 0
    damaged_frames: int = 0  # decoded from a stream the decoder found damaged
    blocks: int = 0
    block_errors: int = 0
    channel_uses: list[int] = field(default_factory=list)  # per frame [symbols]
    quality: list[float] = field(default_factory=list)  # per frame, for codecs that report it
    side_bits: list[int] = field(default_factory=list)  # per frame, for codecs that report it
    staleness_sum: int = 0
    idle_slots: int = 0
    stage_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))


class ClosedLoop:
    """Runs episodes of one (world, codec, channel, agent) configuration.

    Parameters
    ----------
    world, codec, channel, agent
        Built plugins.
    names : dict[str, str]
        Plugin name per kind, for error messages.
    link : DigitalLink
        Carries byte payloads.
    delay : Delay
        Delay split [slots].
    failure_policy : str
        ``hold`` (keep the last good frame), ``grey`` (a mid-grey frame with the new
        measurements) or ``skip`` (no command this slot; the vehicle keeps the last one).
    score : ScoreConfig
        Driving-score rules.
    max_slots : int | None
        End an episode after this many slots (termination ``max_slots``: RC counts
        the progress made); ``None`` lets the score's route timeout decide.
    """

    def __init__(
        self,
        world: World,
        codec: Codec,
        channel: Channel,
        agent: Agent,
        names: dict[str, str],
        link: DigitalLink,
        delay: Delay,
        failure_policy: str,
        score: ScoreConfig,
        max_slots: int | None = None,
    ) -> None:
        if max_slots is not None and max_slots < 1:
            raise ValueError(f"loop.max_slots must be >= 1 or null, got {max_slots}")
        if failure_policy not in FAILURE_POLICIES:
            raise ValueError(
                f"unknown loop.failure_policy {failure_policy!r}; "
                f"choose from {', '.join(FAILURE_POLICIES)}"
            )
        for key, value in asdict(delay).items():
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"delay.{key} must be a whole number of slots >= 0, got {value!r}")
        check_pairing(codec, agent, names["codec"], names["agent"])
        agent.bind_world(world)
        self.transport = Transport(codec, channel, link, names)
        self.world, self.codec, self.channel, self.agent = world, codec, channel, agent
        self.names, self.link, self.delay = names, link, delay
        self.failure_policy, self.score_cfg = failure_policy, score
        self.max_slots = max_slots

    def _fail(self, kind: str, exc: BaseException) -> PluginRuntimeError:
        return plugin_error(self.names, kind, exc)

    def _transmit(
        self, image: np.ndarray, stats: EpisodeStats
    ) -> tuple[Decoded, ChannelOutput | None]:
        sent = self.transport.send(image)
        if "quality" in sent.meta:
            stats.quality.append(float(sent.meta["quality"]))
        if "side_bits" in sent.meta:
            stats.side_bits.append(int(sent.meta["side_bits"]))
        stats.channel_uses.append(sent.channel_uses)
        stats.blocks += sent.blocks
        stats.block_errors += sent.block_errors
        for stage, seconds in sent.stage_s.items():
            stats.stage_s[stage] += seconds
        return sent.decoded, sent.csi

    def run_episode(
        self,
        town: str,
        route: int,
        weather: str,
        repetition: int,
        base_seed: int,
        span: Sequence[float] | None = None,
    ) -> dict[str, Any]:
        """Drive one episode, of the whole route or of its section ``span`` = (start, end)
        [m]; returns its result row (see :mod:`tocd_bench.report.results`)."""
        seed = episode_seed(base_seed, town, route, weather, repetition, span)
        world_seed, codec_ss, channel_ss, agent_ss, link_ss = np.random.SeedSequence(seed).spawn(5)
        self.codec.seed(np.random.default_rng(codec_ss))
        self.link.seed(np.random.default_rng(link_ss))
        self.channel.seed(np.random.default_rng(channel_ss))
        self.agent.seed(np.random.default_rng(agent_ss))
        started = time.perf_counter()
        clock = time.perf_counter
        stats = EpisodeStats()
        try:
            where = {"town": town, "route": route, "weather": weather}
            obs, info = self.world.reset(int(world_seed.generate_state(1)[0]),
                                         where if span is None else {**where, "span": span})
        except ValueError:
            raise
        except Exception as exc:
            raise self._fail("world", exc) from exc
        tracker = ScoreTracker(self.score_cfg, info["route"], self.world.tau)
        self.agent.reset(info["route"])

        delay = self.delay
        uplink: dict[int, Arrival] = {}
        commands: dict[int, Action] = {}
        current: Arrival | None = None
        newest_sent = -1
        action = Action(brake=1.0)  # until the first command arrives
        reason: str | None = None
        slot = 0
        while True:
            obs_now: Observation = obs
            decoded, csi = self._transmit(obs_now.image, stats)
            stats.frames += 1
            if not decoded.ok:
                stats.failed_frames += 1
            elif decoded.damaged:
                stats.damaged_frames += 1
            uplink[slot + delay.eu] = Arrival(
                decoded, obs_now.measurements, obs_now.privileged, csi, slot
            )

            arrived = uplink.pop(slot, None)
            act_now = True
            if arrived is not None:
                newest_sent = arrived.captured
                if arrived.decoded.ok:
                    current = arrived
                elif self.failure_policy == "grey":
                    grey = np.full_like(obs_now.image, 128)
                    current = Arrival(
                        Decoded(image=grey), arrived.measurements, arrived.privileged,
                        arrived.csi, arrived.captured,
                    )
                elif self.failure_policy == "skip":
                    act_now = False
            if current is None:
                act_now = False
            t0 = clock()
            if act_now:
                assert current is not None
                stale = newest_sent - current.captured
                stats.staleness_sum += stale
                edge_obs = EdgeObservation(
                    now=slot,
                    measurements=current.measurements,
                    delay=delay,
                    image=current.decoded.image,
                    latent=current.decoded.latent,
                    csi=current.csi,
                    privileged=current.privileged if self.agent.reads_privileged else None,
                    stale=stale,
                )
                try:
                    command = self.agent.act(edge_obs).clipped()
                except Exception as exc:
                    raise self._fail("agent", exc) from exc
                if not math.isfinite(command.steer + command.throttle + command.brake):
                    raise PluginRuntimeError(
                        f"agent plugin {self.names['agent']!r} returned a non-finite command "
                        f"{command}"
                    )
                commands[slot + delay.agent + delay.downlink + delay.control] = command
            else:
                stats.idle_slots += 1
            t1 = clock()
            action = commands.pop(slot, action)
            try:
                obs, _, terminated, truncated, info = self.world.step(action)
            except Exception as exc:
                raise self._fail("world", exc) from exc
            t2 = clock()
            reason = tracker.update(slot, info["step"])
            stats.stage_s["agent"] += t1 - t0
            stats.stage_s["world"] += t2 - t1
            stats.stage_s["score"] += clock() - t2
            slot += 1
            completed, reason = episode_end(terminated, truncated, reason, slot, self.max_slots)
            if completed or reason is not None:
                break

        score = tracker.finish(completed, reason)
        wall = time.perf_counter() - started
        ratio = np.asarray(stats.channel_uses, dtype=np.float64) / np.prod(obs.image.shape)
        row: dict[str, Any] = {
            "town": town,
            "route": route,
            "weather": weather,
            "repetition": repetition,
            **({} if span is None else {"span": [float(span[0]), float(span[1])]}),
            "seed": seed,
            **asdict(score),
            "slots": slot,
            "wall_time_s": wall,
            "link": {
                "frames": stats.frames,
                "failed_frames": stats.failed_frames,
                "frame_failure_rate": stats.failed_frames / max(stats.frames, 1),
                "damaged_frames": stats.damaged_frames,
                "blocks": stats.blocks,
                "block_errors": stats.block_errors,
                "channel_uses_per_frame": float(np.mean(stats.channel_uses)),
                "bandwidth_ratio": float(ratio.mean()),
                "bandwidth_ratio_min": float(ratio.min()),
                "bandwidth_ratio_max": float(ratio.max()),
                "mean_staleness_slots": stats.staleness_sum / max(slot - stats.idle_slots, 1),
                "idle_slots": stats.idle_slots,
                **({"side_bits_per_frame": float(np.mean(stats.side_bits))}
                   if stats.side_bits else {}),
            },
            "timing_ms_per_slot": {k: 1e3 * v / max(slot, 1) for k, v in stats.stage_s.items()},
            # per-frame series; the runner stores them beside the record, not in it
            "frames": {"bandwidth_ratio": ratio.astype(np.float32),
                       **({"quality": np.asarray(stats.quality, np.float32)}
                          if stats.quality else {})},
        }
        return row
