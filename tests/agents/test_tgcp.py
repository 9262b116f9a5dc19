"""The TGCP agent: TCP's controller and fusion, acting from a checkpoint, the optimised
network, its auxiliary head in training, one-line errors.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, replace

import numpy as np
import pytest
from conftest import one_line_error
from fixtures.tiny import CAMERA, FAST, NET, RUN, SMALL, H, W, curve_rows

torch = pytest.importorskip("torch")

from tocd_bench_plugins.agents._tcp.controller import (  # noqa: E402
    BranchCommand,
    TrajectoryController,
    fuse,
)
from tocd_bench_plugins.agents._tcp.network import TgcpNet  # noqa: E402
from tocd_bench_plugins.agents._tcp.training import TgcpTraining  # noqa: E402
from tocd_bench_plugins.agents.tgcp import TgcpAgent, TgcpConfig  # noqa: E402
from tocd_bench_plugins.agents.tgcp.agent import __version__ as tgcp_version  # noqa: E402
from tocd_bench_plugins.agents.tgcp.agent import fold_batch_norm  # noqa: E402

from tocd_bench.cli import main  # noqa: E402
from tocd_bench.contract import (  # noqa: E402
    Action,
    Delay,
    EdgeObservation,
    Measurements,
    VehicleSpec,
)
from tocd_bench.data.dataset import Dataset  # noqa: E402
from tocd_bench.train import checkpoint  # noqa: E402
from tocd_bench.train import trainer as training  # noqa: E402


def test_scene_fact_head_trains_on_the_experts_facts_and_its_checkpoint_drives(
        sandbox, capsys, data, tmp_path) -> None:
    """agent.net.affordances adds an auxiliary head trained on the dataset's scene facts
    (scaled by agent.affordance_scales); its checkpoint records the names and scales, and
    drives (without the head: nothing acts on it)."""
    facts = ["agent.net.affordances=[light_stop,lead_gap]"]
    out = tmp_path / "out"
    assert main(["train", *NET, *FAST, *facts, f"train.data={data.train}",
                 f"train.val_data={data.val}", "train.batch_size=8", "train.max_steps=6",
                 "train.log_every=3", "train.val_every=6", f"train.out={out}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    rows = curve_rows(out)
    assert {r["split"] for r in rows} == {"train", "val"}
    assert all(np.isfinite(float(r["affordance"])) for r in rows)
    meta = checkpoint.load(out / training.MODEL, "agent", "tgcp")["meta"]
    assert meta["net"]["affordances"] == ["light_stop", "lead_gap"]
    assert meta["affordance_scales"] == {"light_stop": 1.0, "lead_gap": 50.0}

    cfg = TgcpConfig(net=replace(SMALL, affordances=("light_stop", "lead_gap")))
    trainable = TgcpTraining(cfg)
    train = Dataset(data.train)
    trainable.check(train)
    batch = next(train.batches(8))
    names = train.affordances
    expected = batch["affordances"][:, [names.index("light_stop"), names.index("lead_gap")]]
    got = trainable.targets(batch)["affordances"].numpy()
    np.testing.assert_allclose(got, expected / np.array([1.0, 50.0]), rtol=1e-6)
    # a smaller scale clips the fact there: a gap of 30 m or the 50 m horizon reads 1
    near = TgcpTraining(replace(cfg, affordance_scales={**cfg.affordance_scales, "lead_gap": 10.0}))
    near.check(train)
    clipped = near.targets(batch)["affordances"].numpy()[:, 1]
    np.testing.assert_allclose(clipped, np.minimum(expected[:, 1], 10.0) / 10.0, rtol=1e-6)
    assert (expected[:, 1] > 10.0).any() and clipped.max() <= 1.0

    assert main([*RUN, *CAMERA, f"agent.checkpoint={out / training.MODEL}",
                 f"hydra.run.dir={tmp_path / 'drive'}"]) == 0

    ok = [*NET, *FAST, "train.max_steps=1", f"train.data={data.train}", "train.batch_size=8"]
    cases = [
        (["agent.net.affordances=[colour]"], "agent.net.affordances names ['colour'] without "
                                             "a scale"),
        (["agent.net.affordances=[colour]", "+agent.affordance_scales.colour=1.0"],
         f"dataset {data.train} has no scene facts ['colour']"),
        (["agent.net.affordances=[light_stop,light_stop]"], "names one twice"),
    ]
    for i, (argv, message) in enumerate(cases):
        err = one_line_error(capsys, ["train", *ok, *argv, f"hydra.run.dir={tmp_path}/e{i}"])
        assert message in err, (argv, err)


def test_a_trained_checkpoint_drives(sandbox, trained, tmp_path) -> None:
    assert main([*RUN, *CAMERA, f"agent.checkpoint={trained.model}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    record = json.loads((tmp_path / "job" / "record.json").read_text())
    assert record["status"] == "ok" and record["episodes"][0]["slots"] == 5
    version = record["versions"]["plugins"]["agent"]["version"]
    assert version.startswith(f"{tgcp_version}+") and not version.endswith("+none")  # its hash


def test_run_checkpoint_errors_are_one_line(sandbox, capsys, trained, tmp_path) -> None:
    missing = tmp_path / "missing.pt"
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(1).bytes(2048))
    codec = checkpoint.save(tmp_path / "codec.pt", "codec", "jpeg", {}, {}, {})
    default = TgcpConfig()
    meta = {"net": asdict(default.net), "waypoint_stride": 10, "ctrl_stride": 5}
    torch.manual_seed(0)
    mismatch = checkpoint.save(tmp_path / "mismatch.pt", "agent", "tgcp", meta,
                               TgcpNet(SMALL).state_dict(), {})
    no_meta = checkpoint.save(tmp_path / "no_meta.pt", "agent", "tgcp", {},
                              TgcpNet(SMALL).state_dict(), {})
    cases = [
        (missing, f"checkpoint {missing} not found"),
        (garbage, f"checkpoint {garbage} is corrupt or not a torch file"),
        (codec, f"checkpoint {codec} is for codec 'jpeg', not agent 'tgcp'"),
        (mismatch, f"checkpoint {mismatch} does not fit the model"),
        (no_meta, f"checkpoint {no_meta}: bad meta"),
        (trained.model, f"frame 96x256 but checkpoint {trained.model} was trained on 48x96"),
    ]
    for i, (path, message) in enumerate(cases):
        err = one_line_error(capsys, [*RUN, f"agent.checkpoint={path}",
                                      f"hydra.run.dir={tmp_path / f'job{i}'}"])
        assert message in err, err
        if path != mismatch:  # load_weights takes no hint (see checkpoint.load_weights)
            assert "tocd-bench train agent=tgcp" in err  # the way to a right one
        record = json.loads((tmp_path / f"job{i}" / "record.json").read_text())
        assert record["status"] == "failed" and message in record["error"]


def test_fusion_settings_errors_are_one_line(sandbox, capsys, tmp_path) -> None:
    cases = [("agent.lambda_c=0.3", "agent.lambda_c must be in [0.5, 1], got 0.3"),
             ("agent.action_estimate=median", "agent.action_estimate must be mean or mode")]
    for i, (override, message) in enumerate(cases):
        err = one_line_error(capsys, [*RUN, override, f"hydra.run.dir={tmp_path / f'job{i}'}"])
        assert message in err, err


STRAIGHT = np.array([[2.5, 0.0], [5.0, 0.0], [7.5, 0.0], [10.0, 0.0]])  # 5 m/s
EGO = VehicleSpec(wheelbase=2.8, rear_axle=1.5, max_steer=0.61, length=4.6, width=1.9)


def _controller() -> TrajectoryController:
    cfg = TgcpConfig()
    return TrajectoryController(EGO, 0.05, 0.5, cfg.speed, cfg.brake_speed, cfg.brake_ratio,
                                cfg.max_throttle)


def _curve(sign: float) -> np.ndarray:
    return STRAIGHT + np.array([[0.0, 0.2], [0.0, 0.8], [0.0, 1.8], [0.0, 3.2]]) * sign


@pytest.mark.parametrize(("waypoints", "speed", "expect"), [
    (STRAIGHT, 3.0, "go"),
    (_curve(+1.0), 3.0, "right"),
    (_curve(-1.0), 3.0, "left"),
    (np.zeros((4, 2)), 0.0, "stop"),  # standstill plan
    (np.zeros((4, 2)), 3.0, "stop"),
    (STRAIGHT, 8.0, "stop"),  # faster than brake_ratio (1.1) * 5 m/s
], ids=["straight", "right", "left", "standstill", "standstill-moving", "too-fast"])
def test_trajectory_controller(waypoints, speed, expect) -> None:
    controller = _controller()
    cmd = controller(waypoints.astype(np.float32), speed)
    assert isinstance(cmd, BranchCommand)
    if expect == "stop":
        assert cmd.brake == 1.0 and cmd.throttle == 0.0 and controller.pid.integral == 0.0
        return
    assert cmd.brake == 0.0 and 0.0 < cmd.throttle <= controller.max_throttle
    if expect == "go":
        assert cmd.steer == pytest.approx(0.0, abs=1e-9)
    elif expect == "right":
        assert 0.05 < cmd.steer <= 1.0
    else:
        assert -1.0 <= cmd.steer < -0.05


def test_trajectory_controller_tracks_speed_and_steers_the_bound_vehicle() -> None:
    controller = _controller()
    slow = controller(STRAIGHT, 4.5).throttle  # 0.5 m/s short
    controller.reset()
    slower = controller(STRAIGHT, 4.0).throttle  # 1 m/s short
    assert 0.0 < slow < slower
    right = controller(_curve(1.0), 3.0).steer
    sharper = controller(_curve(2.0), 3.0).steer
    assert 0.0 < right < sharper  # more lateral offset, more steer
    # pure pursuit on the world's vehicle: a longer wheelbase, a wider steer range
    longer = TrajectoryController(replace(EGO, wheelbase=4.0), 0.05, 0.5, controller.pid.gains,
                                  0.4, 1.1, 0.75)
    wider = TrajectoryController(replace(EGO, max_steer=1.0), 0.05, 0.5, controller.pid.gains,
                                 0.4, 1.1, 0.75)
    assert longer(_curve(1.0), 3.0).steer > right > wider(_curve(1.0), 3.0).steer


@pytest.mark.parametrize(("turning", "trusted"), [(True, "ctrl"), (False, "traj")])
def test_fusion_trusts_the_control_branch_when_turning_as_tcp(turning, trusted) -> None:
    """TCP's fusion: lambda_c on the control branch when turning, on the trajectory branch
    otherwise; throttle capped at max_throttle."""
    traj, ctrl = BranchCommand(0.4, 0.6, 0.0), BranchCommand(-0.2, 0.2, 0.0)
    first, second = (ctrl, traj) if trusted == "ctrl" else (traj, ctrl)
    action = fuse(traj, ctrl, trust_ctrl=turning, lambda_c=0.7, max_throttle=0.75)
    assert action.steer == pytest.approx(0.7 * first.steer + 0.3 * second.steer)
    assert action.throttle == pytest.approx(0.7 * first.throttle + 0.3 * second.throttle)
    assert action.brake == 0.0
    assert fuse(BranchCommand(0.0, 1.0, 0.0), BranchCommand(0.0, 1.0, 0.0), False, 0.5,
                0.75).throttle == 0.75


def test_fusion_releases_the_throttle_only_under_a_brake_over_half() -> None:
    """The one pedal rule of TCP's agent: a blended brake over 0.5 zeroes the throttle; a
    lighter brake and the throttle go through as blended."""
    braking, driving = BranchCommand(0.0, 0.0, 1.0), BranchCommand(0.0, 0.6, 0.0)
    hard = fuse(braking, driving, trust_ctrl=False, lambda_c=0.7, max_throttle=0.75)
    assert (hard.throttle, hard.brake) == (0.0, pytest.approx(0.7))
    light = fuse(braking, driving, trust_ctrl=True, lambda_c=0.7, max_throttle=0.75)
    assert (light.throttle, light.brake) == (pytest.approx(0.42), pytest.approx(0.3))


def _obs(rng: np.random.Generator, speed: float, command: int, image=True) -> EdgeObservation:
    m = Measurements(speed=speed, command=command,
                     target_point=rng.normal(0.0, 10.0, 2).astype(np.float32), timestamp=0)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8) if image else None
    return EdgeObservation(now=0, measurements=m, delay=Delay(), image=frame)


def _bound(**kw) -> TgcpAgent:
    agent = TgcpAgent(TgcpConfig(**kw))
    agent.vehicle = EGO
    return agent


def test_act_fuses_the_branches_into_a_valid_action(trained) -> None:
    for lambda_c in (0.5, 0.7, 1.0):
        agent = _bound(checkpoint=str(trained.model), lambda_c=lambda_c)
        agent.reset(None)
        rng = np.random.default_rng(0)
        for i in range(24):
            action = agent.act(_obs(rng, float(rng.uniform(0.0, 8.0)), 1 + i % 4))
            assert isinstance(action, Action)
            assert -1.0 <= action.steer <= 1.0
            assert 0.0 <= action.throttle <= agent.cfg.max_throttle
            assert 0.0 <= action.brake <= 1.0
            out = agent.last_output
            assert out["waypoints"].shape == (SMALL.n_waypoints, 2)
            assert out["turning"] == (abs(out["traj"].steer) > agent.cfg.turning_steer)
            assert action == fuse(out["traj"], out["ctrl"], out["turning"], lambda_c, 0.75)
        assert agent.act(_obs(rng, 3.0, 4, image=False)) == Action(brake=1.0)


def test_a_world_without_a_vehicle_is_a_one_line_error(trained) -> None:
    agent = TgcpAgent(TgcpConfig(checkpoint=str(trained.model)))
    with pytest.raises(ValueError, match="publishes no VehicleSpec"):
        agent.reset(None)


def test_the_optimised_network_acts_as_the_eager_one(trained) -> None:
    """By default the agent runs its network traced, frozen and optimised, on the current
    control step alone: the waypoints and branch commands of the eager network, and the
    current step of its full forward, to float rounding."""
    fast = _bound(checkpoint=str(trained.model))
    eager = _bound(checkpoint=str(trained.model), optimize=False)
    rng = np.random.default_rng(3)
    for i in range(8):
        obs = _obs(rng, float(rng.uniform(0.0, 8.0)), 1 + i % 4)
        fast.act(obs)
        eager.act(obs)
        a, b = fast.last_output, eager.last_output
        np.testing.assert_allclose(a["waypoints"], b["waypoints"], atol=1e-4)
        for branch in ("traj", "ctrl"):
            np.testing.assert_allclose(list(asdict(a[branch]).values()),
                                       list(asdict(b[branch]).values()), atol=1e-4)
    assert isinstance(fast._acting, torch.jit.ScriptModule)
    net = eager._net
    x = _obs(rng, 3.0, 2)
    inputs = (torch.from_numpy(x.image).permute(2, 0, 1)[None], torch.tensor([3.0]),
              torch.tensor([2]), torch.from_numpy(x.measurements.target_point)[None])
    with torch.no_grad():
        full, now = net(*inputs), net(*inputs, future=False)
    assert now["alpha"].shape[1] == 1 and full["alpha"].shape[1] == 1 + SMALL.n_future_ctrl
    for key in ("waypoints", "speed"):
        torch.testing.assert_close(full[key], now[key], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(full["alpha"][:, :1], now["alpha"], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(full["beta"][:, :1], now["beta"], rtol=1e-6, atol=1e-6)


def test_blend_weights_each_pedal() -> None:
    a, b = BranchCommand(1.0, 1.0, 0.0), BranchCommand(-1.0, 0.0, 1.0)
    assert a.blend(b, 0.75) == BranchCommand(steer=0.5, throttle=0.75, brake=0.25)


def test_fold_batch_norm_keeps_the_outputs() -> None:
    torch.manual_seed(0)
    net = TgcpNet(SMALL)
    g = torch.Generator().manual_seed(1)

    def inputs(batch: int) -> tuple[torch.Tensor, ...]:
        return (torch.randint(0, 256, (batch, 3, H, W), dtype=torch.uint8, generator=g),
                8.0 * torch.rand(batch, generator=g), torch.randint(1, 5, (batch,), generator=g),
                10.0 * torch.randn(batch, 2, generator=g))

    with torch.no_grad():  # non-trivial BN statistics and affine parameters
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.momentum = 0.5
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
        for _ in range(3):
            net(*inputs(8))
    net.eval()
    reference = copy.deepcopy(net)
    fused = fold_batch_norm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    x = inputs(4)
    with torch.no_grad():
        want, got = reference(*x), fused(*x)
    for key in want:
        assert torch.allclose(want[key], got[key], atol=1e-4, rtol=1e-4), key


def test_standstill_thinning_keeps_every_moving_slot_and_a_share_of_standing_ones() -> None:
    n = 4000
    rng = np.random.default_rng(0)
    speed = np.where(np.arange(n) < n // 2, 0.0, 5.0).astype(np.float32)
    waypoints = np.zeros((n, 40, 2), np.float32)
    waypoints[n // 4:, :, 0] = 3.0  # the second quarter stands but is told to go
    keep = TgcpTraining(TgcpConfig(standstill_keep=0.2)).select(
        {"speed": speed, "waypoints": waypoints}, rng)
    staying = np.arange(n) < n // 4
    assert keep[~staying].all()
    assert 0.15 < keep[staying].mean() < 0.25
