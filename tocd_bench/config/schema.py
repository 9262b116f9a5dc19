"""Typed schemas of the primary configs: every key outside the plugin groups.

``tocd-bench run`` composes ``run.yaml`` on :class:`RunConfig` (stored in Hydra's
ConfigStore as ``run_schema``), ``tocd-bench link`` composes ``link.yaml`` on
:class:`LinkRunConfig` (``link_schema``), ``tocd-bench collect`` composes ``collect.yaml``
on :class:`CollectRunConfig` (``collect_schema``), ``tocd-bench train`` composes
``train.yaml`` on :class:`TrainRunConfig` (``train_schema``). Each schema comes first in its file's
defaults list, so a typo (``eval.repetition=2``) or a wrong type
(``delay.uplink=abc``) fails at composition with the key named.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from tocd_bench.contract import Delay
from tocd_bench.link import LinkConfig
from tocd_bench.loop.score import ScoreConfig


@dataclass
class SectionConfig:
    """A section of a fixed route, driven as a route of its own (its own start and end)."""

    town: str = ""
    route: int = 0
    start: float = 0.0  # [m] along the route
    end: float = 0.0  # [m] along the route


@dataclass
class EvalConfig:
    """Evaluation protocol; ``None`` means the world's own default.

    ``sections`` replaces towns and routes: each section is driven in every weather,
    ``repetitions`` times (``eval=paper``: the sections ``tocd-bench select-sections``
    chose, and how it chose them in ``selection``).
    """

    towns: list[str] | None = None  # default: the world's test towns
    routes: list[int] | None = None  # default: each town's fixed evaluation routes
    sections: list[SectionConfig] | None = None  # drive these instead of whole routes
    weathers: list[str] | None = None  # default: all the world's weathers
    repetitions: int = 3
    seed: int = 0  # base of every episode seed
    workers: int = 1  # episodes driven in parallel processes (same record as 1)
    selection: Any = None  # how the sections were chosen (select-sections writes it)


@dataclass
class LoopConfig:
    failure_policy: str = "hold"  # hold | grey | skip, when a frame fails to decode
    max_slots: int | None = None  # [slots] cut episodes short (smoke runs); null: no cap


@dataclass
class PluginsConfig:
    paths: list[str] = field(default_factory=list)  # extra drop-in plugin folders


@dataclass
class RunConfig:
    world: Any = None
    codec: Any = None
    channel: Any = None
    agent: Any = None
    delay: Delay = field(default_factory=Delay)  # [slots]
    link: LinkConfig = field(default_factory=LinkConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)
    plugins: PluginsConfig = field(default_factory=PluginsConfig)
    progress: bool = True  # rich progress bars


@dataclass
class FramesConfig:
    """The link-level mode's test frames, rendered by driving ``agent`` through the world.

    Per weather, the frames are spread over the towns (as evenly as they go) and,
    in each town, taken every ``every`` slots from the evaluation routes in turn.
    """

    towns: list[str] | None = None  # default: the world's test towns
    weathers: list[str] | None = None  # default: all the world's weathers
    per_weather: int = 25  # frames per weather
    every: int = 10  # [slots] between two sampled frames
    warmup: int = 20  # [slots] driven before the first sample of a route
    seed: int = 0  # base of the frames' (and the transmissions') seeds


@dataclass
class LinkRunConfig:
    world: Any = None
    codec: Any = None
    channel: Any = None
    agent: Any = None  # drives the car that films the frames
    link: LinkConfig = field(default_factory=LinkConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)  # failure_policy: what a lost frame shows
    frames: FramesConfig = field(default_factory=FramesConfig)
    plugins: PluginsConfig = field(default_factory=PluginsConfig)
    progress: bool = True  # rich progress bars


@dataclass
class PerturbConfig:
    """Noise injected into the executed command so that recovery states are seen.

    An episode is perturbed with probability ``episode_prob``. In a perturbed episode,
    after ``warmup`` slots, noise windows start at ``rate`` per second (a Bernoulli draw
    per slot outside a window). A share ``brake_share`` of the windows are brake windows:
    full brake for a uniform whole number of slots in ``brake_duration``, so that the car
    slows or stands where the expert wants to drive (without them, standing and being
    told to go is a few slots per stop, and a learner concludes that standing means
    staying). The others are steering windows: ``duration`` slots of a constant steering
    offset of uniform magnitude in ``magnitude`` and random sign. The expert then corrects.
    """

    episode_prob: float = 0.5  # probability that an episode is perturbed
    rate: float = 0.25  # [1/s] window starts in a perturbed episode
    duration: list[int] = field(default_factory=lambda: [5, 15])  # [slots] min, max
    magnitude: list[float] = field(default_factory=lambda: [0.2, 0.5])  # steer offset min, max
    brake_share: float = 0.4  # share of the windows that brake instead of steering
    brake_duration: list[int] = field(default_factory=lambda: [10, 40])  # [slots] min, max
    warmup: int = 40  # [slots] unperturbed start of each episode


@dataclass
class DaggerConfig:
    """On-policy collection (DAgger, Ross et al. 2011): a learned agent drives, the labeller labels.

    With a ``driver`` (an agent config, e.g. ``{name: tgcp}``), every episode is cut into
    control windows of a uniform whole number of slots in ``window``; the labeller drives a
    window with probability ``beta``, the driver otherwise. The labels are always the
    labeller's, so the set holds the states the learner gets itself into (stopped short of
    a stop line, standing at a green light) with what the expert would do there.
    """

    driver: Any = None  # agent config that drives; null: the labeller drives (plain BC data)
    # what the driver sees the frames through (no delay): codec and channel configs, e.g.
    # {name: jscc_vib} and {name: ofdm, snr_db: 20}; both null: the camera's frames
    codec: Any = None  # null with a channel: raw
    channel: Any = None  # null with a codec: ideal
    beta: float = 0.3  # share of control windows the labeller drives
    window: list[int] = field(default_factory=lambda: [40, 200])  # [slots] min, max


@dataclass
class CollectConfig:
    """Expert dataset collection (``tocd-bench collect``).

    Episode i drives town ``towns[i % T]`` in weather ``weathers[(i + i // T) % W]`` on a
    route id drawn from ``routes`` (a half-open range ``[start, stop)``) by a hash of
    (``seed``, town, weather, i), with episode seed
    :func:`~tocd_bench.loop.closed_loop.episode_seed` of (``seed``, town, route, weather, i).
    """

    episodes: int = 8
    max_slots: int | None = 600  # [slots] per episode; null: until the route ends
    towns: list[str] | None = None  # default: the world's training towns
    weathers: list[str] | None = None  # default: all the world's weathers
    routes: list[int] = field(default_factory=lambda: [0, 1000])  # route ids [start, stop)
    future_slots: int = 30  # [slots] K of the future actions recorded per slot (refused
    # below what every learning agent trains on: PluginConfig.dataset_needs)
    seed: int = 0  # base of every episode seed
    out: str | None = None  # dataset folder; null: the job's Hydra run dir
    image_encoding: str = "png"  # frames on disk: png (lossless, ~45 KB a frame) or raw
    # (74 KB, nothing to decode when training: tocd_bench.data.dataset)
    slot_stride: int = 1  # keep every k-th slot of each episode, labels from all of them:
    # k times the episodes in the same rows (tocd_bench.data.dataset)
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    dagger: DaggerConfig = field(default_factory=DaggerConfig)


@dataclass
class CollectRunConfig:
    world: Any = None
    codec: Any = None  # unused (the expert reads the world's state); kept for the job record
    channel: Any = None  # unused, as codec
    agent: Any = None  # the labeller: an agent exposing ``last_plan`` (agent=expert)
    collect: CollectConfig = field(default_factory=CollectConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)  # ends episodes as the loop does
    plugins: PluginsConfig = field(default_factory=PluginsConfig)
    progress: bool = True  # rich progress bars


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping of ``tocd-bench train`` (``train.*``)."""

    target: str | None = None  # plugin kind to train; null: the trainable kind named on
    # the command line (`train codec=jscc_ae`), else the agent
    data: Any = None  # dataset folder (tocd-bench collect), or a list trained on as one set
    # (e.g. [data/train,data/dagger]); required
    val_data: str | None = None  # held-out dataset folder (test towns); null: no validation
    epochs: int = 1
    max_steps: int | None = None  # stop after this many optimiser steps; null: epochs
    batch_size: int = 32
    lr: float = 3e-4  # peak learning rate (AdamW)
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    min_lr_ratio: float = 0.05  # cosine decays to lr * this
    grad_clip: float = 1.0  # max global gradient norm; 0: off
    mix: int = 8  # shards shuffled together (memory: their encoded frames)
    prefetch: int = 0  # batches a thread reads ahead; 0: read between steps (on 2 cores
    # a reading thread slows the step's threads by more than the reading takes)
    log_every: int = 25  # [steps] training rows in curves.csv
    val_every: int = 500  # [steps] validation (and checkpoint) period
    val_batches: int | None = 40  # cap on validation batches; null: the whole set
    threads: int | None = None  # torch intra-op threads; null: torch's default
    ema_decay: float | None = None  # validate and save an exponential moving average of
    # the weights with this decay per step (e.g. 0.999, ramped up over the first steps);
    # null: the last step's weights
    seed: int = 0
    resume: str | None = None  # a last.pt to continue from
    init: str | None = None  # a model.pt / last.pt whose weights start a new run (fine-tuning)
    out: str | None = None  # output folder; null: the job's Hydra run dir
    install: str | None = None  # also install the trained model here as a shipped
    # checkpoint (DEST.pt + DEST.json, the recipe with each dataset's manifest summary and
    # the chain of train.init recipes), keeping what the plugin needs to act
    # where a joint training installs the checkpoints of the other plugins it trains
    # (kind -> DEST.pt, e.g. {codec: PATH}); a kind it trains but that is not named here is
    # installed beside train.install as <plugin>.pt
    install_companions: dict[str, str] = field(default_factory=dict)


@dataclass
class TrainRunConfig:
    world: Any = None
    codec: Any = None
    channel: Any = None
    agent: Any = None
    train: TrainConfig = field(default_factory=TrainConfig)
    plugins: PluginsConfig = field(default_factory=PluginsConfig)
    progress: bool = True  # rich progress bars


def store() -> None:
    """The schemas, and every plugin registered so far, into Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    from tocd_bench.contract import registry

    registry.store_configs()
    ConfigStore.instance().store(name="run_schema", node=RunConfig)
    ConfigStore.instance().store(name="link_schema", node=LinkRunConfig)
    ConfigStore.instance().store(name="collect_schema", node=CollectRunConfig)
    ConfigStore.instance().store(name="train_schema", node=TrainRunConfig)
