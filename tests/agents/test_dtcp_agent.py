"""The DTCP agent: the delay it faces sets the step it sends, and it pairs only with a
codec that delivers a latent."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from tocd_bench_plugins.agents._tcp.config import TgcpNetConfig
from tocd_bench_plugins.agents.dtcp.agent import DtcpAgent, pose_along, seen_from
from tocd_bench_plugins.agents.dtcp.config import DtcpConfig
from tocd_bench_plugins.agents.dtcp.network import DtcpNet
from tocd_bench_plugins.codecs._jscc_config import JsccNetConfig

from tocd_bench.contract import Delay, EdgeObservation, Measurements, registry
from tocd_bench.loop.closed_loop import check_pairing
from tocd_bench.train import checkpoint

JSCC = JsccNetConfig()


def untrained(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    net = DtcpNet(TgcpNetConfig(), JSCC.latent_channels(), JSCC.grid())
    meta = {"net": dataclasses.asdict(net.cfg), "latent_channels": JSCC.latent_channels(),
            "latent_grid": list(JSCC.grid()), "waypoint_stride": 10, "ctrl_stride": 5}
    return checkpoint.save(tmp_path / "dtcp.pt", "agent", "dtcp", meta, net.state_dict(), {})


def agent(tmp_path: Path, **kw) -> DtcpAgent:
    registry.discover()
    a = DtcpAgent(DtcpConfig(name="dtcp", checkpoint=str(untrained(tmp_path)), **kw))
    a.bind_world(registry.create("world", "pymunk_town"))
    a.reset(None)
    return a


def observation(now: int, captured: int, delay: Delay) -> EdgeObservation:
    latent = np.random.default_rng(0).standard_normal(
        (JSCC.latent_channels(), *JSCC.grid())).astype(np.float32)
    return EdgeObservation(now=now, delay=delay, latent=latent, measurements=Measurements(
        speed=4.0, command=4, target_point=np.array([20.0, 0.0]), timestamp=captured))


def test_the_delay_is_the_frames_age_plus_the_known_stages(tmp_path) -> None:
    always = agent(tmp_path, delta_t=0.0, predict_straight=True)  # DTCP-5
    always.act(observation(now=12, captured=5, delay=Delay(uplink=7, downlink=3, control=1)))
    assert always.last_output["delta"] == 7 + 3 + 1
    assert always.last_output["horizon"] == 11
    always.act(observation(now=30, captured=0, delay=Delay(uplink=30)))
    assert always.last_output["horizon"] == always.longest_horizon() == 20  # capped: 20 predicted
    never = agent(tmp_path, delta_t=math.inf)  # DTCP-4
    never.act(observation(now=12, captured=0, delay=Delay(uplink=12)))
    assert never.last_output["horizon"] == 0


def test_a_command_is_finite_and_in_range(tmp_path) -> None:
    a = agent(tmp_path).act(observation(now=4, captured=0, delay=Delay(uplink=4)))
    assert -1 <= a.steer <= 1 and 0 <= a.throttle <= 0.75 and 0 <= a.brake <= 1


def test_the_path_seen_from_a_later_step_is_in_that_steps_frame() -> None:
    # a straight path along x at 1 m per slot, then seen 10 slots on: the same straight path
    straight = np.array([[10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [40.0, 0.0]])
    assert pose_along(straight, 10, 5)[0].tolist() == [5.0, 0.0]
    assert np.allclose(seen_from(straight, 10, 10), [[10.0, 0.0], [20.0, 0.0]])
    # a path turning to y: seen from where it points along y, ahead is along x again
    turn = np.array([[0.0, 10.0], [0.0, 20.0], [0.0, 30.0], [0.0, 40.0]])
    assert np.allclose(seen_from(turn, 10, 10), [[10.0, 0.0], [20.0, 0.0]])


def test_it_pairs_only_with_a_codec_that_delivers_a_latent(tmp_path) -> None:
    registry.discover()
    dtcp = DtcpAgent(DtcpConfig(name="dtcp"))
    with pytest.raises(ValueError, match="agent 'dtcp' needs latent but codec 'jpeg' "
                                         "delivers image"):
        check_pairing(registry.create("codec", "jpeg"), dtcp, "jpeg", "dtcp")
    with pytest.raises(ValueError, match="agent 'tgcp' needs image but codec 'jscc_vib' "
                                         "delivers latent"):
        check_pairing(registry.create("codec", "jscc_vib"), registry.create("agent", "tgcp"),
                      "jscc_vib", "tgcp")


def test_a_wrong_rule_is_one_line() -> None:
    with pytest.raises(ValueError, match=r"agent.delta_t must be >= 0 slots"):
        DtcpAgent(DtcpConfig(name="dtcp", delta_t=-1.0))


def test_the_optimised_network_acts_as_the_eager_one(tmp_path) -> None:
    obs = observation(now=12, captured=0, delay=Delay(uplink=12))
    fast, eager = agent(tmp_path, delta_t=0.0), agent(tmp_path, delta_t=0.0, optimize=False)
    a, b = fast.act(obs), eager.act(obs)
    assert fast.last_output["horizon"] == eager.last_output["horizon"]
    assert np.allclose(fast.last_output["waypoints"], eager.last_output["waypoints"],
                       atol=1e-4)
    assert abs(a.steer - b.steer) < 1e-3 and abs(a.throttle - b.throttle) < 1e-3
