"""The plugin contract: what a world, codec, channel or agent is, what they pass each other,
what a trainable plugin gives ``tocd-bench train``, and how a plugin registers.

A plugin imports from here, and from nothing else of the core it does not use::

    from tocd_bench.contract import Codec, Payload, Decoded, PluginConfig, register_codec

- :mod:`.base`: the four kinds, their payloads and units;
- :mod:`.rate_control`: :class:`RateControlledCodec`, a byte codec fitted to a bandwidth;
- :mod:`.training`: :class:`Trainable`, what ``tocd-bench train`` fits, and
  :class:`LatentTraining`, a latent codec's part of its agent's training;
- :mod:`.registry`: ``@register_*``, discovery (built-in, folders, entry points), ``create``.
"""

from tocd_bench.contract import registry
from tocd_bench.contract.base import (
    Action,
    Agent,
    Channel,
    ChannelOutput,
    Codec,
    Decoded,
    Delay,
    EdgeObservation,
    Event,
    Labeller,
    LabelPlan,
    Measurements,
    Observation,
    Payload,
    Plugin,
    PluginConfig,
    Route,
    StepInfo,
    VehicleSpec,
    World,
)
from tocd_bench.contract.rate_control import RateControlledCodec
from tocd_bench.contract.registry import (
    register_agent,
    register_channel,
    register_codec,
    register_world,
)
from tocd_bench.contract.training import LatentTraining, Trainable

__all__ = [
    "Action", "Agent", "Channel", "ChannelOutput", "Codec", "Decoded", "Delay",
    "EdgeObservation", "Event", "LabelPlan", "Labeller", "Measurements", "Observation",
    "Payload", "Plugin", "PluginConfig", "RateControlledCodec", "Route", "StepInfo",
    "LatentTraining", "Trainable", "VehicleSpec", "World", "register_agent", "register_channel",
    "register_codec", "register_world", "registry",
]
