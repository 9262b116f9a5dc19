"""Typed schemas of the primary configs: every key outside the plugin groups.

``tocd-bench run`` composes ``run.yaml`` on :class:`RunConfig` (stored in Hydra's
ConfigStore as ``run_schema``), ``tocd-bench link`` composes ``link.yaml`` on
:class:`LinkRunConfig` (``link_schema``). Each schema comes first in its file's
defaults list, so a typo (``eval.repetition=2``) or a wrong type
(``delay.uplink=abc``) fails at composition with the key named.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from tocd_bench.base import Delay
from tocd_bench.link import LinkConfig
from tocd_bench.score import ScoreConfig


@dataclass
class EvalConfig:
    """Evaluation protocol; ``None`` means the world's own default."""

    towns: list[str] | None = None  # default: the world's test towns
    routes: list[int] | None = None  # default: each town's fixed evaluation routes
    weathers: list[str] | None = None  # default: all the world's weathers
    repetitions: int = 3
    seed: int = 0  # base of every episode seed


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


def store() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="run_schema", node=RunConfig)
    ConfigStore.instance().store(name="link_schema", node=LinkRunConfig)
