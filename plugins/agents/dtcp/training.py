"""Joint training of JSCC-VIB and DTCP (paper Algorithm 1): L'_VIB = L_DTCP + beta KL.

Per batch: the JSCC encoder f_e maps the frames to l_z unit-power symbols, l of them (drawn
per batch from the codec's ``train_selected``, on the paper's 168-symbol grid) are sent
through the channel plugin at an SNR drawn from ``train_snr_db``, the edge's VIB gives
N(f_mu, f_sigma^2) of the zero-filled, LMMSE-scaled symbols and their CSI, a sample of it
feeds the DTCP network, and the loss is TGCP's (:func:`~..tgcp.network.tgcp_loss`, the
paper's weights: waypoints, the Beta NLL of the expert's action now and at every future
control step, speed) plus beta times the KL of the VIB to N(0, I). Labels are the
expert's, as for TGCP (:class:`~..tgcp.training.TgcpTraining`).

The channel passes the gradient straight through: a ZF-equalised perfect-CSI channel is
``y = z + n / h``, so the symbols sent are detached, transmitted by the plugin, and the
noise it added is added back to the differentiable ones (as the JSCC baselines train).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from tocd_bench.contract import Channel

from ..tgcp.training import TgcpTraining
from .config import DtcpConfig

if TYPE_CHECKING:
    from tocd_bench_plugins.codecs.jscc_vib import JsccVibCodec

STEP = 168  # the paper's selection grid: one 5G resource block (12 subcarriers x 14 symbols)


def selection_grid(low: int, high: int) -> list[int]:
    """The l a batch may draw: multiples of 168 in [low, high], and ``high`` itself."""
    return sorted({*range(-(-low // STEP) * STEP, high + 1, STEP), high} - {0})


class DtcpTraining(TgcpTraining):
    """JSCC-VIB (``codec``) and DTCP (``agent``) as one model, trained on expert data over
    ``channel``; installs as the agent's checkpoint and the codec's (:meth:`companions`)."""

    def __init__(self, cfg: DtcpConfig, codec: JsccVibCodec, channel: Channel) -> None:
        super().__init__(cfg)
        self.codec, self.channel = codec, channel
        lo, hi = codec.cfg.train_snr_db
        self.snr_range = (float(lo), float(hi))
        self.val_snrs = sorted({float(lo), (lo + hi) / 2.0, float(hi)})
        self.grid = selection_grid(*codec.train_selected)

    def model(self) -> Any:
        from tocd_bench_plugins.codecs._jscc_net import JsccVibNet
        from torch import nn

        from .network import DtcpNet

        jscc = self.codec.net_config()
        model = nn.ModuleDict({"codec": JsccVibNet(jscc),
                               "agent": DtcpNet(self.cfg.net, jscc.latent_channels(),
                                                jscc.grid())})
        self._warm_start(model)
        return model

    def _warm_start(self, model: Any) -> None:
        """TGCP's weights into everything of DTCP but its front end (``init_tgcp``), and
        JSCC-AE's encoder into the vehicle's (``init_jscc``): the same shapes, or one line."""
        from tocd_bench.train import checkpoint

        if self.cfg.init_tgcp is not None:
            state = checkpoint.load(self.cfg.init_tgcp, "agent", "tgcp")["state_dict"]
            _load_part(model["agent"], self.cfg.init_tgcp, "tgcp", {
                k: v for k, v in state.items()
                if not k.startswith(("encoder.", "affordance_head."))})
        if self.cfg.init_jscc is not None:
            state = checkpoint.load(self.cfg.init_jscc, "codec", "jscc_ae")["state_dict"]
            _load_part(model["codec"].encoder, self.cfg.init_jscc, "jscc_ae", {
                k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")})

    def meta(self) -> dict[str, Any]:
        jscc = self.codec.net_config()
        agent = {**super().meta(), "latent_channels": jscc.latent_channels(),
                 "latent_grid": list(jscc.grid())}
        return {**agent, "codec": {"net": dataclasses.asdict(jscc), "l_z": jscc.l_z}}

    def acting(self, meta: dict[str, Any], state: dict[str, Any]
               ) -> tuple[dict[str, Any], dict[str, Any]]:
        """The agent's part: DTCP's meta and weights (TGCP's auxiliary head left out)."""
        agent_meta = {k: v for k, v in meta.items() if k != "codec"}
        agent_state = {k[len("agent."):]: v for k, v in state.items() if k.startswith("agent.")}
        return super().acting(agent_meta, agent_state)

    def companions(self, meta: dict[str, Any], state: dict[str, Any]
                   ) -> dict[str, tuple[str, dict[str, Any], dict[str, Any]]]:
        """The codec's part, installed as its own checkpoint: kind -> (plugin, meta, state)."""
        return {"codec": ("jscc_vib", meta["codec"],
                          {k[len("codec."):]: v for k, v in state.items()
                           if k.startswith("codec.")})}

    def _through_channel(self, sent: Any, kept: Any, snr_db: float, seed: int
                         ) -> tuple[Any, Any]:
        """Sent reals ``[B, 2 l_z]`` (zeros where not sent) -> the VIB's inputs: the
        LMMSE-scaled received reals and every symbol's noise variance."""
        import torch
        from tocd_bench_plugins.codecs._symbols import lmmse_gain, to_complex, to_real
        from tocd_bench_plugins.codecs.jscc_vib import UNSENT_NOISE_VAR

        channel = self.channel.at_snr(snr_db)
        channel.seed(np.random.default_rng(seed))
        z = to_complex(sent.detach().numpy())
        mask = kept.numpy()
        received = np.zeros_like(z)
        noise_var = np.full(z.shape, UNSENT_NOISE_VAR, np.float32)
        for row in range(len(z)):
            out = channel.transmit(z[row][mask[row]])
            if not (np.isfinite(out.symbols).all() and np.isfinite(out.noise_var).all()):
                raise FloatingPointError(f"channel {self.channel.cfg.name!r} returned NaN or "
                                         f"Inf symbols at {snr_db:.1f} dB: check the channel")
            received[row][mask[row]] = out.symbols
            noise_var[row][mask[row]] = out.noise_var
        added = torch.from_numpy(to_real(received) - to_real(z))
        return (sent + added) * torch.from_numpy(lmmse_gain(noise_var)), torch.from_numpy(
            noise_var)

    def loss(self, model: Any, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        import torch
        from tocd_bench_plugins.codecs._jscc_net import (
            kl_to_standard_normal,
            power_normalise,
            sample_latent,
            send_strongest,
            strongest,
        )

        from ..tgcp.network import tgcp_loss

        t = self.targets(batch)
        z = power_normalise(model["codec"].encoder(t["image"]))

        def drive(selected: int, snr_db: float, seed: int) -> dict[str, Any]:
            kept = torch.zeros(z.shape[0], z.shape[1] // 2, dtype=torch.bool)
            kept.scatter_(1, strongest(z.detach(), selected), True)
            received, noise_var = self._through_channel(send_strongest(z, selected), kept,
                                                        snr_db, seed)
            mean, log_var = model["codec"].vib(received, noise_var)
            latent = sample_latent(mean, log_var) if model.training else mean
            out = model["agent"](latent, t["speed"], t["command"], t["target_point"])
            terms = tgcp_loss(out, t, self.cfg.loss)
            terms["kl"] = kl_to_standard_normal(mean, log_var)
            terms["total"] = terms["total"] + self.codec.cfg.beta * terms["kl"]
            return terms

        if model.training:
            # torch's RNG (restored on resume) draws l, the SNR and the channel's seed
            selected = self.grid[int(torch.randint(len(self.grid), ()))]
            lo, hi = self.snr_range
            snr = lo + (hi - lo) * float(torch.rand(()))
            return drive(selected, snr, int(torch.randint(2**31 - 1, ())))
        runs = {f"{snr:g}dB": drive(self.grid[-1], snr, k)
                for k, snr in enumerate(self.val_snrs)}
        terms = {f"total_{name}": r["total"] for name, r in runs.items()}
        terms["total"] = torch.stack(list(terms.values())).mean()
        return terms


def _load_part(part: Any, path: str, plugin: str, state: dict[str, Any]) -> None:
    own = part.state_dict()
    wrong = [k for k, v in state.items() if k not in own or own[k].shape != v.shape]
    if wrong:
        raise ValueError(f"{path} does not fit: {wrong[0]} differs; a warm start needs the "
                         f"same {plugin} network sizes")
    part.load_state_dict(state, strict=False)
