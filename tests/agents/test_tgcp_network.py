"""The TGCP network and its losses: shapes from the config, Beta head, gradients, overfitting."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from tocd_bench_plugins.agents._tcp.network import TgcpNet, beta_to_action, tgcp_loss  # noqa: E402
from tocd_bench_plugins.agents.tgcp import TgcpLossWeights, TgcpNetConfig  # noqa: E402

SMALL = TgcpNetConfig(image_height=48, image_width=96, channels=(8, 16, 16), strides=(2, 2, 2),
                      measurement_dim=16, feature_dim=32, head_dim=16, n_waypoints=6,
                      n_future_ctrl=3)


def _inputs(cfg: TgcpNetConfig, batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    image = torch.randint(0, 256, (batch, 3, cfg.image_height, cfg.image_width),
                          dtype=torch.uint8, generator=g)
    speed = 8.0 * torch.rand(batch, generator=g)
    command = torch.randint(1, 5, (batch,), generator=g)
    target = torch.randn(batch, 2, generator=g) * 10.0
    return image, speed, command, target


def _targets(cfg: TgcpNetConfig, batch: int, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(batch, cfg.n_future_ctrl, dtype=torch.bool)
    mask[0, -1] = False  # an episode that ends before the last future step
    return {
        "waypoints": torch.cumsum(torch.rand(batch, cfg.n_waypoints, 2, generator=g), 1),
        "action": 1.6 * torch.rand(batch, 2, generator=g) - 0.8,
        "future_actions": 1.6 * torch.rand(batch, cfg.n_future_ctrl, 2, generator=g) - 0.8,
        "future_mask": mask,
        "speed": 8.0 * torch.rand(batch, generator=g),
    }


@pytest.mark.parametrize("cfg", [TgcpNetConfig(), SMALL], ids=["96x256", "48x96"])
def test_output_shapes_follow_config(cfg):
    torch.manual_seed(0)
    net = TgcpNet(cfg).eval()
    b, d, n = 2, cfg.feature_dim, cfg.n_future_ctrl
    with torch.no_grad():
        out = net(*_inputs(cfg, b))
    expected = {
        "waypoints": (b, cfg.n_waypoints, 2), "alpha": (b, 1 + n, 2), "beta": (b, 1 + n, 2),
        "speed": (b,), "value_traj": (b,), "value_ctrl": (b,), "traj_feature": (b, d),
        "ctrl_features": (b, 1 + n, d), "traj_hidden": (b, cfg.n_waypoints, d),
    }
    assert {k: tuple(v.shape) for k, v in out.items()} == expected
    assert all(v.dtype == torch.float32 and torch.isfinite(v).all() for v in out.values())
    assert (out["alpha"] > 1).all() and (out["beta"] > 1).all()
    for kind in ("mean", "mode"):
        action = beta_to_action(out["alpha"], out["beta"], kind)
        assert action.shape == (b, 1 + n, 2) and action.abs().max() <= 1.0


def test_default_size_is_cpu_friendly():
    n_params = sum(p.numel() for p in TgcpNet(TgcpNetConfig()).parameters())
    print(f"TGCP default parameters: {n_params}")
    assert 0.5e6 < n_params < 5e6


def test_beta_to_action_known_values():
    alpha = torch.tensor([[2.0, 3.0]])
    beta = torch.tensor([[2.0, 1.0 + 1e-6]])
    # Beta(2, 2) mean = mode = 0.5 -> 0; Beta(3, 1) mean 0.75 -> 0.5, mode 1 -> 1
    assert torch.allclose(beta_to_action(alpha, beta, "mean"), torch.tensor([[0.0, 0.5]]))
    assert torch.allclose(beta_to_action(alpha, beta, "mode"), torch.tensor([[0.0, 1.0]]),
                          atol=1e-4)
    with pytest.raises(ValueError, match="kind"):
        beta_to_action(alpha, beta, "median")


def test_losses_finite_and_backward():
    torch.manual_seed(0)
    net = TgcpNet(SMALL)
    targets = _targets(SMALL, 3)
    out = net(*_inputs(SMALL, 3))
    terms = tgcp_loss(out, targets)
    assert set(terms) == {"total", "wp", "ctrl", "ctrl_future", "speed"}
    with_optional = dict(targets, value=torch.rand(3), traj_feature=torch.randn(3, 32),
                         ctrl_features=torch.randn(3, 4, 32))
    terms = tgcp_loss(out, with_optional)
    assert {"value", "feat_traj", "feat_ctrl"} <= set(terms)
    assert all(torch.isfinite(t) and t.dim() == 0 for t in terms.values())
    terms["total"].backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    with pytest.raises(ValueError, match="lacks targets"):
        tgcp_loss(out, {"waypoints": targets["waypoints"]})


def test_affordance_head_predicts_the_named_facts_and_trains_the_encoder():
    """With ``affordances`` the net gains a head from both branches' joint features; its
    squared error joins the loss and its gradient reaches the image encoder."""
    cfg = TgcpNetConfig(**{**SMALL.__dict__, "affordances": ("light_stop", "light_distance")})
    torch.manual_seed(0)
    net = TgcpNet(cfg)
    out = net(*_inputs(cfg, 3))
    assert out["affordances"].shape == (3, 2)
    targets = dict(_targets(cfg, 3), affordances=torch.tensor([[1.0, 0.2], [0.0, 1.0],
                                                               [0.0, 0.6]]))
    terms = tgcp_loss(out, targets)
    assert torch.allclose(terms["affordance"],
                          ((out["affordances"] - targets["affordances"]) ** 2).mean())
    without = tgcp_loss(out, {k: v for k, v in targets.items() if k != "affordances"})
    weight = TgcpLossWeights().aux * TgcpLossWeights().affordance
    assert torch.allclose(terms["total"], without["total"] + weight * terms["affordance"])
    net.zero_grad()
    terms["affordance"].backward()
    assert net.encoder.net[0].weight.grad.abs().sum() > 0

    with pytest.raises(ValueError, match=r"affordances target \(3, 4\) != prediction"):
        tgcp_loss(out, dict(targets, affordances=torch.zeros(3, 4)))
    plain = TgcpNet(SMALL)(*_inputs(SMALL, 3))
    assert "affordances" not in plain
    with pytest.raises(ValueError, match="no affordance head"):
        tgcp_loss(plain, targets)


def test_map_head_reads_the_encoder_map():
    """``affordance_source=map`` puts the head on the encoder's map, not on the joint
    features."""
    cfg = TgcpNetConfig(**{**SMALL.__dict__, "affordances": ("light_stop",),
                           "affordance_source": "map"})
    torch.manual_seed(0)
    net = TgcpNet(cfg)
    assert isinstance(net.affordance_head[0], torch.nn.Conv2d)
    inputs = _inputs(cfg, 4)
    fmap, _ = net.encoder(inputs[0].float() / 255.0)
    out = net(*inputs)
    assert torch.allclose(out["affordances"], net.affordance_head(fmap))
    # the joint features do not reach it: another command changes them, not the facts
    other = net(inputs[0], inputs[1], inputs[2] % 4 + 1, inputs[3])
    assert not torch.allclose(other["traj_feature"], out["traj_feature"])
    assert torch.allclose(other["affordances"], out["affordances"])


def test_the_auxiliary_head_feeds_no_decoder():
    """The scene-fact head is a training target only: moving its output changes neither the
    waypoints nor the actions."""
    cfg = TgcpNetConfig(**{**SMALL.__dict__, "affordances": ("light_stop", "lead_gap")})
    torch.manual_seed(0)
    net = TgcpNet(cfg)
    inputs = _inputs(cfg, 3)
    with torch.no_grad():
        before = net(*inputs)
        net.affordance_head[-1].bias += 1.0
        after = net(*inputs)
    assert not torch.allclose(after["affordances"], before["affordances"])
    for key in ("waypoints", "alpha", "beta"):
        assert torch.equal(after[key], before[key]), key


def test_masked_future_steps_do_not_count():
    torch.manual_seed(0)
    out = TgcpNet(SMALL)(*_inputs(SMALL, 2))
    targets = _targets(SMALL, 2)
    changed = dict(targets, future_actions=targets["future_actions"].clone())
    changed["future_actions"][0, -1] = -targets["future_actions"][0, -1]  # masked step
    a, b = tgcp_loss(out, targets), tgcp_loss(out, changed)
    assert torch.equal(a["ctrl_future"], b["ctrl_future"])


def test_overfits_a_tiny_batch():
    torch.manual_seed(0)
    net = TgcpNet(SMALL)
    inputs, targets = _inputs(SMALL, 4), _targets(SMALL, 4)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    weights = TgcpLossWeights()
    first = None
    for _ in range(30):
        terms = tgcp_loss(net(*inputs), targets, weights)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        first = terms if first is None else first
    assert terms["total"] < first["total"] - 1.0
    assert terms["wp"] < 0.5 * first["wp"]


def test_same_seed_same_outputs():
    outs = []
    for _ in range(2):
        torch.manual_seed(7)
        net = TgcpNet(SMALL).eval()
        with torch.no_grad():
            outs.append(net(*_inputs(SMALL, 2)))
    assert all(torch.equal(outs[0][k], outs[1][k]) for k in outs[0])


def test_bad_config_and_inputs_raise_one_line():
    with pytest.raises(ValueError, match="must be non-empty and of equal length") as err:
        TgcpNet(TgcpNetConfig(channels=(8, 16), strides=(2, 2, 2)))
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="too small for the encoder") as err:
        TgcpNet(TgcpNetConfig(image_height=8, image_width=256))
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="n_future_ctrl"):
        TgcpNet(TgcpNetConfig(n_waypoints=2, n_future_ctrl=4))
    net = TgcpNet(SMALL)
    image, speed, command, target = _inputs(SMALL, 1)
    with pytest.raises(ValueError, match="image shape"):
        net(image[..., :-8], speed, command, target)
    with pytest.raises(ValueError, match="RoadOption"):
        net(image, speed, torch.tensor([0]), target)
