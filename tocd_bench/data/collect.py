"""Expert dataset collection: ``tocd-bench collect [overrides]``.

A labelling agent (``agent=expert``: a :class:`~tocd_bench.contract.Labeller`, whose
``last_plan`` holds ``action``, ``waypoints`` ``[P, 2]``, ``speeds`` ``[P]``,
``target_speed`` and the scene facts its ``affordances`` name) drives
the world's training towns (:class:`~tocd_bench.config.schema.CollectConfig`: towns,
weathers, a range of route ids, seeds) from the privileged state, with no link and no
delay. Perturbed episodes add steering noise to the executed command for short
windows (:class:`~tocd_bench.config.schema.PerturbConfig`), so that the frames show
the car off the lane centre and the expert's correction; the recorded label is
always the expert's own action (``action``), the noisy command is kept beside it
(``executed``) with the ``perturbed`` flag. With ``collect.dagger.driver`` another agent
(a learner) drives most control windows and the labeller still labels every slot
(:class:`~tocd_bench.config.schema.DaggerConfig`): the on-policy data of DAgger. Each
sees the privileged state only if its ``consumes`` declares it; the driver sees the frame
through ``collect.dagger.codec`` and ``collect.dagger.channel`` when they are set (no delay),
so that an agent of a latent codec (``dtcp``) can drive too.
Episodes end as in the closed loop (route completed, the score's deviation / blocked /
timeout rules, ``collect.max_slots``).

Every episode becomes one shard of a :mod:`tocd_bench.data.dataset` folder: by default
the job's Hydra run dir (``hydra.run.dir``), or ``collect.out=PATH``. The job's
record (kind ``collect``) holds one row per episode (ids, slots, the expert's driving
score on it) and ``dataset`` (folder, content hash, counts, frames/s).

Reproducibility: the episode seeds are the closed loop's
(:func:`~tocd_bench.loop.closed_loop.episode_seed` with the episode index as repetition, split
as the loop splits them) plus a perturbation stream, so the same config and seed
give the same shards and the same content hash.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tocd_bench.config.schema import CollectConfig, DaggerConfig, PerturbConfig
from tocd_bench.contract import (
    Action,
    Agent,
    Channel,
    Codec,
    Delay,
    EdgeObservation,
    Labeller,
    World,
    registry,
)
from tocd_bench.data.dataset import IMAGE_ENCODINGS, MANIFEST, DatasetError, DatasetWriter
from tocd_bench.jobs.progress import progress_bar
from tocd_bench.jobs.runner import Job, build_plugins, run_job, to_dataclass
from tocd_bench.link import DigitalLink, LinkConfig
from tocd_bench.loop.closed_loop import check_pairing, episode_end, episode_seed
from tocd_bench.loop.score import ScoreConfig, ScoreTracker
from tocd_bench.loop.transport import Transport, plugin_error
from tocd_bench.report.results import collect_versions


@dataclass
class EpisodeData:
    """One recorded episode: ``n`` frames and the per-slot arrays of
    :func:`~tocd_bench.data.dataset.slot_fields` (future actions are derived on writing)."""

    images: list[np.ndarray]
    arrays: dict[str, np.ndarray]
    row: dict[str, Any]


def check_config(cc: CollectConfig) -> None:
    """Refuse a collection config that cannot run, naming the key."""
    p: PerturbConfig = cc.perturb
    if cc.episodes < 1:
        raise ValueError(f"collect.episodes must be >= 1, got {cc.episodes}")
    if cc.max_slots is not None and cc.max_slots < 1:
        raise ValueError(f"collect.max_slots must be >= 1 or null, got {cc.max_slots}")
    if cc.image_encoding not in IMAGE_ENCODINGS:
        raise ValueError(f"collect.image_encoding must be one of {', '.join(IMAGE_ENCODINGS)}, "
                         f"got {cc.image_encoding!r}")
    if cc.slot_stride < 1:
        raise ValueError(f"collect.slot_stride must be >= 1, got {cc.slot_stride}")
    if cc.future_slots < 1:
        raise ValueError(f"collect.future_slots must be >= 1, got {cc.future_slots}")
    if len(cc.routes) != 2 or not 0 <= cc.routes[0] < cc.routes[1]:
        raise ValueError(f"collect.routes must be [start, stop) with 0 <= start < stop, "
                         f"got {list(cc.routes)}")
    if not 0.0 <= p.episode_prob <= 1.0 or p.rate < 0.0 or p.warmup < 0:
        raise ValueError("collect.perturb: episode_prob in [0, 1], rate >= 0, warmup >= 0")
    if len(p.duration) != 2 or not 1 <= p.duration[0] <= p.duration[1]:
        raise ValueError(f"collect.perturb.duration must be [min, max] slots with "
                         f"1 <= min <= max, got {list(p.duration)}")
    if not 0.0 <= p.brake_share <= 1.0:
        raise ValueError(f"collect.perturb.brake_share must be in [0, 1], got {p.brake_share}")
    if len(p.brake_duration) != 2 or not 1 <= p.brake_duration[0] <= p.brake_duration[1]:
        raise ValueError(f"collect.perturb.brake_duration must be [min, max] slots with "
                         f"1 <= min <= max, got {list(p.brake_duration)}")
    if len(p.magnitude) != 2 or not 0.0 <= p.magnitude[0] <= p.magnitude[1]:
        raise ValueError(f"collect.perturb.magnitude must be [min, max] with "
                         f"0 <= min <= max, got {list(p.magnitude)}")
    d: DaggerConfig = cc.dagger
    if not 0.0 <= d.beta <= 1.0:
        raise ValueError(f"collect.dagger.beta must be in [0, 1], got {d.beta}")
    if len(d.window) != 2 or not 1 <= d.window[0] <= d.window[1]:
        raise ValueError(f"collect.dagger.window must be [min, max] slots with "
                         f"1 <= min <= max, got {list(d.window)}")


def labeller_affordances(agent: Labeller) -> tuple[str, ...]:
    """Names of the scene facts in each of ``agent``'s plans (``last_plan.affordances``)."""
    return tuple(agent.affordances)


def episode_plan(world: World, cc: CollectConfig) -> list[dict[str, Any]]:
    """The episodes to drive, each checked by the world: ``town``, ``route``,
    ``weather``, ``episode`` (index) and ``seed`` (the episode seed)."""
    towns = list(cc.towns) if cc.towns is not None else world.towns("train")
    weathers = list(cc.weathers) if cc.weathers is not None else world.weathers()
    if not towns or not weathers:
        raise ValueError("collect.towns and collect.weathers must not be empty")
    start, stop = int(cc.routes[0]), int(cc.routes[1])
    for town in dict.fromkeys(towns):
        world.validate({"town": town, "route": None, "weather": weathers[0]})
        ids = set(world.routes(town))
        outside = next((r for r in range(start, stop) if r not in ids), None)
        if outside is not None:  # the world's own message would list every route id
            raise ValueError(f"collect.routes={[start, stop]} holds route {outside}, which "
                             f"{town} lacks (its ids span {min(ids)}..{max(ids)})")
    plan = []
    for i in range(cc.episodes):
        # shifting the weather by one per pass over the towns pairs every town with
        # every weather within T * W episodes, and shows all weathers from the first pass
        town, weather = towns[i % len(towns)], weathers[(i + i // len(towns)) % len(weathers)]
        key = f"{cc.seed}|route|{town}|{weather}|{i}".encode()
        route = start + int.from_bytes(hashlib.sha256(key).digest()[:8], "little") % (stop - start)
        world.validate({"town": town, "route": route, "weather": weather})
        plan.append({"town": town, "route": route, "weather": weather, "episode": i,
                     "seed": episode_seed(int(cc.seed), town, route, weather, i)})
    return plan


def _observed_by(agent: Agent, obs: Any, slot: int) -> EdgeObservation:
    """What ``agent`` gets of the world's observation at ``slot`` (no link, no delay): the
    privileged state only if its ``consumes`` declares it."""
    return EdgeObservation(now=slot, measurements=obs.measurements, delay=Delay(),
                           image=obs.image,
                           privileged=obs.privileged if agent.reads_privileged else None)


@dataclass
class Driver:
    """The DAgger learner and what it sees the frames through: ``transport`` (a codec and
    a channel, no delay; a frame that fails to decode is replaced by the last good one, as
    the loop's ``hold`` policy does) or, if ``None``, the camera's frames as they are."""

    agent: Agent
    name: str
    transport: Transport | None = None
    _held: Any = None  # the last frame that decoded

    def seed(self, agent_ss: np.random.SeedSequence, link_ss: np.random.SeedSequence) -> None:
        """A new episode's streams (its frames held so far forgotten)."""
        self.agent.seed(np.random.default_rng(agent_ss))
        self._held = None
        if self.transport is not None:
            codec_ss, channel_ss = link_ss.spawn(2)
            self.transport.codec.seed(np.random.default_rng(codec_ss))
            self.transport.channel.seed(np.random.default_rng(channel_ss))

    def act(self, obs: Any, slot: int) -> Action:
        seen = _observed_by(self.agent, obs, slot)
        if self.transport is not None:
            sent = self.transport.send(obs.image)
            if sent.decoded.ok or self._held is None:
                self._held = sent
            seen.image, seen.latent = self._held.decoded.image, self._held.decoded.latent
            seen.csi = self._held.csi
        try:
            return self.agent.act(seen).clipped()
        except Exception as exc:
            raise plugin_error({"agent": self.name}, "agent", exc) from exc


def drive_episode(
    world: World, agent: Agent, names: dict[str, str], ep: dict[str, Any],
    cc: CollectConfig, score: ScoreConfig, on_slot: Any = None, driver: Driver | None = None,
) -> EpisodeData:
    """Drive one planned episode with the labeller (or, in its control windows, with
    ``driver``) and record it.

    ``on_slot()`` is called after every slot (progress).
    """
    # the loop's five streams, then the perturbation's and the control windows'
    world_ss, _, link_ss, agent_ss, _, perturb_ss, dagger_ss = \
        np.random.SeedSequence(ep["seed"]).spawn(7)
    agent.seed(np.random.default_rng(agent_ss))
    rng = np.random.default_rng(perturb_ss)
    dagger_rng = np.random.default_rng(dagger_ss)
    if driver is not None:
        driver.seed(agent_ss, link_ss)
    options = {"town": ep["town"], "route": ep["route"], "weather": ep["weather"]}
    try:
        obs, info = world.reset(int(world_ss.generate_state(1)[0]), options)
    except ValueError:
        raise
    except Exception as exc:
        raise plugin_error(names, "world", exc) from exc
    agent.reset(info["route"])
    if driver is not None:
        try:
            driver.agent.reset(info["route"])
        except Exception as exc:
            raise plugin_error({"agent": driver.name}, "agent", exc) from exc
    tracker = ScoreTracker(score, info["route"], world.tau)
    p = cc.perturb
    perturbed_episode = bool(rng.random() < p.episode_prob)
    start_prob = p.rate * world.tau  # per slot outside a window
    cols: dict[str, list[Any]] = {k: [] for k in (
        "speed", "command", "target_point", "timestamp", "action", "executed", "perturbed",
        "target_speed", "waypoints", "plan_speeds")}
    if labeller_affordances(agent):
        cols["affordances"] = []
    images: list[np.ndarray] = []
    window, offset, braking = 0, 0.0, False
    d = cc.dagger
    control, labeller_drives = 0, True  # slots left in the control window, and whose it is
    completed, reason, slot = False, None, 0
    started = time.perf_counter()
    while True:
        m = obs.measurements
        try:
            label = agent.act(_observed_by(agent, obs, slot)).clipped()
            plan = agent.last_plan
        except Exception as exc:
            raise plugin_error(names, "agent", exc) from exc
        if plan is None:
            raise ValueError(f"agent {names['agent']!r} gave no last_plan after act()")
        if perturbed_episode and window == 0 and slot >= p.warmup and rng.random() < start_prob:
            braking = bool(rng.random() < p.brake_share)
            span = p.brake_duration if braking else p.duration
            window = int(rng.integers(span[0], span[1] + 1))
            offset = float(rng.choice((-1.0, 1.0)) * rng.uniform(p.magnitude[0], p.magnitude[1]))
        command = label
        if driver is not None:
            if control == 0:
                control = int(dagger_rng.integers(d.window[0], d.window[1] + 1))
                labeller_drives = bool(dagger_rng.random() < d.beta)
            control -= 1
            if not labeller_drives:
                command = driver.act(obs, slot)
        noisy = window > 0 or command is not label
        if window == 0:
            executed = command
        elif braking:
            executed = Action(command.steer, 0.0, 1.0)
        else:
            executed = Action(command.steer + offset, command.throttle,
                              command.brake).clipped()
        window = max(window - 1, 0)
        images.append(obs.image.copy())  # the contract does not promise a fresh buffer
        for key, value in (
            ("speed", m.speed), ("command", m.command), ("target_point", m.target_point),
            ("timestamp", m.timestamp), ("action", (label.steer, label.throttle, label.brake)),
            ("executed", (executed.steer, executed.throttle, executed.brake)),
            ("perturbed", noisy), ("target_speed", plan.target_speed),
            ("waypoints", plan.waypoints), ("plan_speeds", plan.speeds),
        ):
            cols[key].append(value)
        if "affordances" in cols:
            cols["affordances"].append(plan.affordances)
        try:
            obs, _, terminated, truncated, info = world.step(executed)
        except Exception as exc:
            raise plugin_error(names, "world", exc) from exc
        reason = tracker.update(slot, info["step"])
        slot += 1
        if on_slot is not None:
            on_slot()
        completed, reason = episode_end(terminated, truncated, reason, slot, cc.max_slots)
        if completed or reason is not None:
            break
    arrays = {k: np.asarray(v) for k, v in cols.items()}
    result = tracker.finish(completed, reason)
    row = {**ep, "perturbed": perturbed_episode, "slots": slot,
           "perturbed_slots": int(arrays["perturbed"].sum()), **asdict(result),
           "wall_time_s": time.perf_counter() - started}
    return EpisodeData(images, arrays, row)


def record_episodes(
    world: World, agent: Agent, names: dict[str, str], plan: list[dict[str, Any]],
    cc: CollectConfig, score: ScoreConfig, folder: Path,
    on_slot: Any = None, on_episode: Any = None, driver: Driver | None = None,
) -> DatasetWriter:
    """Drive ``plan`` and write one shard per episode into ``folder`` (no manifest yet).

    Episode k's shard is encoded and written by a background thread while episode k + 1
    is driven (PNG encoding, hashing and fsync release the GIL), one at a time and in
    order, so the shards are those of a sequential run. ``on_episode(row)`` gets each
    episode's record row (with its ``shard``) once its shard is on disk.
    """
    from concurrent.futures import Future, ThreadPoolExecutor

    writer: DatasetWriter | None = None
    pending: tuple[Future, dict[str, Any]] | None = None

    def settle() -> None:
        if pending is not None:
            future, row = pending
            entry = future.result()
            if on_episode is not None:
                on_episode({**row, "shard": entry["file"]})

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="shard-writer") as pool:
        for ep in plan:
            data = drive_episode(world, agent, names, ep, cc, score, on_slot, driver)
            if writer is None:
                writer = DatasetWriter(folder, data.images[0].shape,
                                       data.arrays["waypoints"].shape[1], cc.future_slots,
                                       labeller_affordances(agent), cc.image_encoding,
                                       cc.slot_stride)
            settle()
            ids = {k: ep[k] for k in ("town", "route", "weather", "episode", "seed")}
            pending = (pool.submit(writer.add_episode, ids, data.arrays, data.images), data.row)
        settle()
    assert writer is not None  # plan is never empty
    return writer


def check_learners(cc: CollectConfig) -> None:
    """Refuse a dataset too short for every learning agent (at its default config) to
    train on: it would take the whole collection to find out."""
    needs = {}
    for info in registry.list_plugins("agent", include_broken=False):
        assert info.config is not None
        need = info.config(name=info.name).dataset_needs().get("future_slots")
        if need:
            needs[info.name] = need
    if needs and cc.future_slots < min(needs.values()):
        wants = ", ".join(f"{n}: {k}" for n, k in sorted(needs.items()))
        raise ValueError(f"collect.future_slots={cc.future_slots} is fewer future actions "
                         f"than any learning agent trains on ({wants}); set "
                         f"collect.future_slots>={min(needs.values())}")


# ------------------------------------------------------------------ the job


def collect_job(cfg: DictConfig) -> str:
    """Hydra task of ``tocd-bench collect``; returns the job's output folder (its record,
    kind ``collect``, is written there even on failure)."""
    return run_job(cfg, "collect", {"collect.seed": int(cfg.collect.seed)}, _collect)


def _collect(cfg: DictConfig, job: Job) -> None:
    cc = to_dataclass(CollectConfig, cfg.collect)
    check_config(cc)
    check_learners(cc)
    score = to_dataclass(ScoreConfig, cfg.score)
    built = build_plugins(cfg, job)
    world, agent, names = built["world"], built["agent"], job.choices
    if not isinstance(agent, Labeller):
        raise ValueError(f"agent {names['agent']!r} is no Labeller (last_plan with action, "
                         "waypoints, speeds, target_speed, affordances): collect needs a "
                         "labelling agent, e.g. agent=expert")
    agent.bind_world(world)
    driver = _driver(cfg, job, world)
    plan = episode_plan(world, cc)
    folder = Path(cc.out) if cc.out else job.out
    if (folder / MANIFEST).exists():  # before driving, not after the first episode
        raise DatasetError(f"{folder / MANIFEST} exists: {folder} already holds a dataset; "
                           "pick another collect.out")
    started = time.perf_counter()
    slots = 0
    with progress_bar(job.progress, "episodes · {task.fields[frames]} frames · "
                      "{task.fields[rate]:>5.0f} frames/s") as progress:
        task = progress.add_task(f"collect · {names['agent']}", total=len(plan), rate=0.0,
                                 frames=0)

        def on_slot() -> None:
            nonlocal slots
            slots += 1
            if slots % 50 == 0:
                progress.update(task, frames=slots,
                                rate=slots / max(time.perf_counter() - started, 1e-9))

        def on_episode(row: dict[str, Any]) -> None:
            job.episodes.append(row)
            progress.update(task, advance=1, frames=slots,
                            rate=slots / max(time.perf_counter() - started, 1e-9))

        writer = record_episodes(world, agent, names, plan, cc, score, folder,
                                 on_slot, on_episode, driver)
    world.close()
    wall = time.perf_counter() - started
    from hydra.core.hydra_config import HydraConfig

    config = OmegaConf.to_container(cfg, resolve=True)
    recipe = {
        "command": " ".join(["tocd-bench collect", *HydraConfig.get().overrides.task]),
        "seed": int(cc.seed),
        "git_commit": job.git_commit,
        "versions": {**collect_versions(), "plugins": job.versions.get("plugins", {})},
        "wall_time_s": wall,
        "frames_per_s": slots / max(wall, 1e-9),
    }
    manifest = writer.finish(config, recipe)
    counts = manifest["counts"]
    job.extra["dataset"] = {"folder": str(folder), "content_hash": manifest["content_hash"],
                            "counts": {k: counts[k] for k in ("episodes", "slots",
                                                              "perturbed_slots", "bytes")},
                            "frames_per_s": recipe["frames_per_s"]}
    _closing_note(job.progress, folder, manifest, wall, slots)


def _driver(cfg: DictConfig, job: Job, world: World) -> Driver | None:
    """The DAgger driver that ``collect.dagger`` names, with the codec and channel it sees
    the frames through (their versions recorded), or None."""
    d = cfg.collect.dagger
    spec = _plugin_spec(d.driver, "driver", "{name:tgcp}")
    if spec is None:
        if d.codec is not None or d.channel is not None:
            raise ValueError("collect.dagger.codec and collect.dagger.channel are the "
                             "driver's link: set collect.dagger.driver too")
        return None
    versions = job.versions.setdefault("plugins", {})

    def create(kind: str, key: str, plugin_spec: DictConfig, cls: type) -> Any:
        plugin = registry.create(kind, plugin_spec)
        if not isinstance(plugin, cls):
            raise ValueError(f"collect.dagger.{key} {plugin_spec.name!r} is not a {kind}")
        record = "driver" if key == "driver" else f"driver_{kind}"
        job.choices[record] = str(plugin_spec.name)
        versions[record] = {"name": str(plugin_spec.name), "version": plugin.version()}
        return plugin

    agent = create("agent", "driver", spec, Agent)
    agent.bind_world(world)
    codec_spec = _plugin_spec(d.codec, "codec", "{name:jscc_vib}")
    channel_spec = _plugin_spec(d.channel, "channel", "{name:ofdm,snr_db:20}")
    if codec_spec is None and channel_spec is None:
        if not agent.consumes <= {"image", "privileged"}:
            raise ValueError(f"collect.dagger.driver {spec.name!r} needs "
                             f"{', '.join(sorted(agent.consumes))}: give it a codec that "
                             f"delivers it (e.g. collect.dagger.codec={{name:jscc_vib}} "
                             f"collect.dagger.channel={{name:ofdm,snr_db:20}})")
        return Driver(agent, str(spec.name))
    codec = create("codec", "codec", codec_spec or OmegaConf.create({"name": "raw"}), Codec)
    channel = create("channel", "channel", channel_spec or OmegaConf.create({"name": "ideal"}),
                     Channel)
    names = {"codec": str(codec.cfg.name), "channel": str(channel.cfg.name)}
    check_pairing(codec, agent, names["codec"], str(spec.name))
    return Driver(agent, str(spec.name), Transport(codec, channel, DigitalLink(LinkConfig()),
                                                   names))


def _plugin_spec(spec: Any, key: str, example: str) -> DictConfig | None:
    if spec is None:
        return None
    if isinstance(spec, str):
        spec = OmegaConf.create({"name": spec})
    if not isinstance(spec, DictConfig) or "name" not in spec:
        kind = "an agent" if key == "driver" else f"a {key}"
        raise ValueError(f"collect.dagger.{key} must name {kind}: "
                         f"'collect.dagger.{key}={example}' (or null)")
    return spec


def _closing_note(show: bool, folder: Path, manifest: dict[str, Any], wall: float,
                  driven: int) -> None:
    from rich.console import Console

    c = manifest["counts"]
    per_frame = c["bytes"] / max(c["slots"], 1)
    kept = f" (one slot in {manifest['slot_stride']} kept)" if manifest["slot_stride"] > 1 else ""
    Console(stderr=True, quiet=not show).print(
        f"dataset {folder}: {c['episodes']} episodes, {c['slots']} frames{kept} "
        f"({c['perturbed_slots']} perturbed); {driven} slots driven in {wall:.1f} s = "
        f"{driven / max(wall, 1e-9):.0f} frames/s; {c['bytes'] / 1e6:.1f} MB "
        f"({per_frame / 1e3:.1f} KB/frame); "
        f"content hash {manifest['content_hash'][:16]}", highlight=False)
