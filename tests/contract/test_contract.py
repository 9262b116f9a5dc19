"""One contract test over every built-in plugin, whatever its kind (STYLE.md #9)."""

from __future__ import annotations

import numpy as np
import pytest

from tocd_bench.contract import (
    Action,
    ChannelOutput,
    Decoded,
    Delay,
    EdgeObservation,
    Observation,
    Payload,
    Route,
    StepInfo,
    World,
    registry,
)

registry.discover()
BUILTIN = [p for p in registry.list_plugins(include_broken=True) if p.source == "built-in"]


def of_kind(kind: str) -> list[str]:
    return [p.name for p in BUILTIN if p.kind == kind]


def test_every_builtin_imports() -> None:
    assert [p for p in BUILTIN if p.status != "ok"] == []
    for kind in registry.KINDS:
        assert of_kind(kind), f"no built-in {kind}"


@pytest.fixture(scope="module")
def world_sample() -> tuple[World, Observation, dict]:
    world = registry.create("world", "pymunk_town")
    town = world.towns("test")[0]
    obs, info = world.reset(1, {"town": town, "route": world.routes(town)[0],
                                "weather": world.weathers()[0]})
    return world, obs, info


@pytest.mark.parametrize("name", of_kind("world"))
def test_world_contract(name: str) -> None:
    world = registry.create("world", name)
    assert type(world) is registry.get("world", name).cls
    train, test = world.towns("train"), world.towns("test")
    assert train and test and not set(train) & set(test)
    town, weather = test[0], world.weathers()[0]
    obs, info = world.reset(3, {"town": town, "route": world.routes(town)[0], "weather": weather})
    assert isinstance(info["route"], Route) and isinstance(info["step"], StepInfo)
    assert obs.image.dtype == np.uint8 and obs.image.ndim == 3 and obs.image.shape[2] == 3
    obs2, reward, terminated, truncated, info2 = world.step(Action(throttle=0.5))
    assert obs2.image.shape == obs.image.shape
    assert obs2.measurements.timestamp == obs.measurements.timestamp + 1
    assert isinstance(info2["step"], StepInfo)
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    with pytest.raises(ValueError, match="unknown town"):
        world.validate({"town": "atlantis", "route": 0, "weather": weather})


@pytest.mark.parametrize("name", of_kind("codec"))
def test_codec_contract(name: str, world_sample) -> None:
    codec = registry.create("codec", name)
    assert type(codec) is registry.get("codec", name).cls
    _, obs, _ = world_sample
    codec.seed(np.random.default_rng(0))
    payload = codec.encode(obs.image)
    assert isinstance(payload, Payload)
    assert (payload.data is None) != (payload.symbols is None)
    assert (payload.data is not None) == (codec.payload == "bytes")
    if payload.symbols is not None:
        power = np.mean(np.abs(payload.symbols) ** 2)
        assert power <= 1.0 + 1e-5
    decoded = codec.decode(payload, None)
    assert isinstance(decoded, Decoded) and decoded.ok
    if codec.delivers == "image":
        assert decoded.image.shape == obs.image.shape and decoded.image.dtype == np.uint8
    else:
        assert decoded.latent is not None


@pytest.mark.parametrize("name", of_kind("channel"))
def test_channel_contract(name: str) -> None:
    channel = registry.create("channel", name)
    assert type(channel) is registry.get("channel", name).cls
    channel.seed(np.random.default_rng(0))
    rng = np.random.default_rng(1)
    z = ((rng.normal(size=600) + 1j * rng.normal(size=600)) / np.sqrt(2)).astype(np.complex64)
    out = channel.transmit(z)
    assert isinstance(out, ChannelOutput)
    assert out.symbols.shape == out.csi.shape == out.noise_var.shape == z.shape
    assert np.isfinite(out.symbols).all() and (out.noise_var >= 0).all()


@pytest.mark.parametrize("name", of_kind("agent"))
def test_agent_contract(name: str, world_sample) -> None:
    agent = registry.create("agent", name)
    assert type(agent) is registry.get("agent", name).cls
    assert set(agent.consumes) <= {"image", "latent", "symbols", "privileged"}
    world, obs, info = world_sample
    agent.bind_world(world)
    agent.seed(np.random.default_rng(0))
    agent.reset(info["route"])
    edge = EdgeObservation(now=0, measurements=obs.measurements, delay=Delay(),
                           image=obs.image,
                           privileged=obs.privileged if agent.reads_privileged else None)
    action = agent.act(edge)
    assert isinstance(action, Action)
    assert action == action.clipped()
