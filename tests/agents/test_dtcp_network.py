"""The DTCP network: TGCP's heads on the JSCC-VIB latent map, warm-startable from TGCP."""

from __future__ import annotations

import pytest
import torch
from tocd_bench_plugins.agents._tcp.config import TgcpNetConfig
from tocd_bench_plugins.agents._tcp.network import TgcpNet
from tocd_bench_plugins.agents.dtcp.network import DtcpNet
from tocd_bench_plugins.codecs._jscc_config import JsccNetConfig

TGCP = TgcpNetConfig()
JSCC = JsccNetConfig()


def inputs(b: int = 3) -> tuple[torch.Tensor, ...]:
    return (torch.randn(b, JSCC.latent_channels(), *JSCC.grid()), torch.rand(b) * 8,
            torch.full((b,), 4, dtype=torch.int64), torch.randn(b, 2) * 10)


def test_it_outputs_what_tgcp_outputs_from_a_latent_map() -> None:
    torch.manual_seed(0)
    net = DtcpNet(TGCP, JSCC.latent_channels(), JSCC.grid()).eval()
    out = net(*inputs())
    assert out["waypoints"].shape == (3, TGCP.n_waypoints, 2)
    assert out["alpha"].shape == out["beta"].shape == (3, 1 + TGCP.n_future_ctrl, 2)
    assert bool((out["alpha"] > 1).all()) and bool((out["beta"] > 1).all())


def test_everything_but_the_front_end_loads_from_tgcp() -> None:
    tgcp = TgcpNet(TGCP).state_dict()
    net = DtcpNet(TGCP, JSCC.latent_channels(), JSCC.grid())
    missing, unexpected = net.load_state_dict(
        {k: v for k, v in tgcp.items() if not k.startswith("encoder.")}, strict=False)
    assert missing and all(k.startswith("encoder.") for k in missing) and not unexpected


def test_a_grid_or_latent_that_does_not_fit_is_one_line() -> None:
    with pytest.raises(ValueError, match=r"latent grid \(3, 8\) is not TGCP's feature grid "
                                         r"\(6, 16\)"):
        DtcpNet(TGCP, 4, (3, 8))
    net = DtcpNet(TGCP, JSCC.latent_channels(), JSCC.grid())
    latent, *rest = inputs()
    with pytest.raises(ValueError, match=r"latent shape \(3, 5, 6, 16\) != \[B, 22, 6, 16\]"):
        net(latent[:, :5], *rest)
