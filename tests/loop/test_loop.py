"""The closed loop carries frames and commands with exactly the configured delays."""

from __future__ import annotations

import numpy as np
import pytest
from fixtures.sandbox import FIXTURES

from tocd_bench.contract import Action, Codec, Decoded, Delay, Payload, PluginConfig, registry
from tocd_bench.link import DigitalLink, LinkConfig
from tocd_bench.loop.closed_loop import ClosedLoop, episode_seed
from tocd_bench.loop.score import ScoreConfig

registry.discover([FIXTURES / "slot_plugins"])
from slot_world import SlotAgent, SlotWorld, SlotWorldConfig  # noqa: E402

SLOTS = SlotWorldConfig().slots
class EchoCodec(Codec):
    """Sends the first pixel; fails every frame whose slot is listed in ``fail``, marks
    damaged those in ``damaged``."""

    payload = "bytes"
    delivers = "image"

    def __init__(self, cfg: PluginConfig, fail: frozenset[int] = frozenset(),
                 damaged: frozenset[int] = frozenset()) -> None:
        super().__init__(cfg)
        self.fail, self.damaged = fail, damaged

    def encode(self, image):  # noqa: D102
        return Payload(data=bytes([int(image[0, 0, 0])]))

    def decode(self, payload, csi):  # noqa: D102
        slot = payload.data[0]
        if slot in self.fail:
            return Decoded(ok=False)
        return Decoded(image=np.full((4, 4, 3), slot, dtype=np.uint8),
                       damaged=slot in self.damaged)


class ImageOnlyAgent(SlotAgent):
    """Declares only the image: logs the privileged state it is handed (should be none)."""

    consumes = frozenset({"image"})

    def act(self, obs):  # noqa: D102
        self.handed.append(obs.privileged)
        return Action(throttle=0.1)


def make_loop(delay: Delay, fail=frozenset(), policy="hold", agent=None, damaged=frozenset()):
    from tocd_bench_plugins.channels.ideal import IdealChannel  # the built-in pass-through

    cfg = PluginConfig()
    world, agent = SlotWorld(SlotWorldConfig()), agent or SlotAgent(cfg)
    loop = ClosedLoop(
        world=world, codec=EchoCodec(cfg, fail, damaged), channel=IdealChannel(cfg), agent=agent,
        names={"world": "slot", "codec": "echo", "channel": "ideal", "agent": "slot"},
        link=DigitalLink(LinkConfig()), delay=delay, failure_policy=policy,
        score=ScoreConfig(),
    )
    return loop, world, agent


@pytest.mark.parametrize(
    "delay",
    [Delay(), Delay(encode=1, uplink=2), Delay(agent=1, downlink=2, control=1),
     Delay(encode=2, uplink=3, agent=1, downlink=1, control=2)],
)
def test_delays_are_exact(delay: Delay) -> None:
    loop, world, agent = make_loop(delay)
    row = loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert row["slots"] == SLOTS
    # the edge at slot s sees the frame captured at s - delta_eu, and is told the delay
    for now, captured, stale, total, pixel in agent.seen:
        assert captured == pixel == now - delay.eu
        assert stale == 0
        assert total == delay.total
    # the command decided from frame t executes at t + delta: until then the vehicle brakes
    for slot, throttle in enumerate(world.applied):
        expected = (slot - delay.total) / 100 if slot >= delay.total else 0.0
        assert throttle == pytest.approx(expected)


def test_failed_frames_hold_last_good_and_count_staleness() -> None:
    loop, world, agent = make_loop(Delay(uplink=1), fail=frozenset({5, 6, 7}))
    row = loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert row["link"]["failed_frames"] == 3
    by_now = {now: (captured, stale) for now, captured, stale, _, _ in agent.seen}
    assert by_now[7] == (4, 2)  # frames 5 and 6 failed: still using frame 4
    assert by_now[8] == (4, 3)
    assert by_now[9] == (8, 0)


def test_damaged_frames_are_used_and_counted_in_the_record() -> None:
    from tocd_bench.report.results import summarise

    loop, world, agent = make_loop(Delay(), fail=frozenset({5}), damaged=frozenset({8, 9}))
    row = loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert (row["link"]["failed_frames"], row["link"]["damaged_frames"]) == (1, 2)
    assert [stale for now, _, stale, _, _ in agent.seen if now in (8, 9)] == [0, 0]
    counts = summarise([row, row])["link_counts"]
    assert counts == {"frames": 2 * SLOTS, "failed_frames": 2, "damaged_frames": 4}


def test_skip_policy_keeps_last_command() -> None:
    loop, world, agent = make_loop(Delay(), fail=frozenset({10, 11}), policy="skip")
    loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert world.applied[10] == world.applied[11] == pytest.approx(0.09)
    assert world.applied[12] == pytest.approx(0.12)


def test_grey_policy_delivers_grey_frame() -> None:
    loop, world, agent = make_loop(Delay(), fail=frozenset({3}), policy="grey")
    loop.run_episode("line", 0, "clear", 0, base_seed=0)
    now, captured, stale, _, pixel = agent.seen[3]
    assert (now, captured, stale, pixel) == (3, 3, 0, 128)
    assert world.applied[3] == 1.0  # grey 128 -> throttle 1.28, clipped


def test_link_counts_channel_uses() -> None:
    loop, _, _ = make_loop(Delay())
    row = loop.run_episode("line", 0, "clear", 0, base_seed=0)
    # one byte needs one 2048-bit block = 6144 coded bits = 1024 64-QAM symbols
    assert row["link"]["channel_uses_per_frame"] == 1024
    assert row["link"]["bandwidth_ratio"] == pytest.approx(1024 / 48)


def test_incompatible_pairing_fails_before_running() -> None:
    class LatentAgent(SlotAgent):
        consumes = frozenset({"latent"})

    from tocd_bench_plugins.channels.ideal import IdealChannel

    cfg = PluginConfig()
    with pytest.raises(ValueError, match="needs latent"):
        ClosedLoop(
            world=SlotWorld(SlotWorldConfig()), codec=EchoCodec(cfg), channel=IdealChannel(cfg),
            agent=LatentAgent(cfg),
            names={"world": "slot", "codec": "echo", "channel": "ideal", "agent": "latent"},
            link=DigitalLink(LinkConfig()), delay=Delay(), failure_policy="hold",
            score=ScoreConfig(),
        )


def test_episode_seed_depends_on_identity_only() -> None:
    a = episode_seed(0, "t", 1, "w", 2)
    assert a == episode_seed(0, "t", 1, "w", 2)
    assert len({a, episode_seed(1, "t", 1, "w", 2), episode_seed(0, "u", 1, "w", 2),
                episode_seed(0, "t", 2, "w", 2), episode_seed(0, "t", 1, "x", 2),
                episode_seed(0, "t", 1, "w", 3)}) == 6


def test_max_slots_ends_the_episode_with_partial_completion() -> None:
    loop, world, _ = make_loop(Delay())
    loop.max_slots = 10
    row = loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert row["slots"] == 10 and row["termination"] == "max_slots"
    assert 0 < row["route_completion"] < 100


def test_non_finite_command_is_a_one_line_plugin_error() -> None:
    from tocd_bench.loop.closed_loop import PluginRuntimeError

    loop, _, agent = make_loop(Delay())
    agent.act = lambda obs: Action(throttle=float("nan"))
    with pytest.raises(PluginRuntimeError, match="agent plugin 'slot' returned a non-finite"):
        loop.run_episode("line", 0, "clear", 0, base_seed=0)


def test_privileged_state_reaches_only_an_agent_that_declares_it() -> None:
    """The world publishes its privileged state every slot; the loop hands it to an agent
    whose ``consumes`` declares ``privileged`` (SlotAgent asserts it reads it), and to no
    other: a learned image agent gets ``privileged=None``."""
    loop, _, agent = make_loop(Delay())
    loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert len(agent.seen) == SLOTS
    blind = ImageOnlyAgent(PluginConfig())
    blind.handed = []
    loop, _, _ = make_loop(Delay(), agent=blind)
    loop.run_episode("line", 0, "clear", 0, base_seed=0)
    assert len(blind.handed) == SLOTS and set(blind.handed) == {None}
