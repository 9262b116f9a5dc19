"""Joint training of DTCP and its codec (paper Algorithm 1): L'_VIB = L_DTCP + beta KL.

Per batch, the codec's part (:class:`~tocd_bench.contract.LatentTraining`, JSCC-VIB's:
the strongest l symbols over the channel plugin at a drawn SNR, the edge's VIB) turns the
frames into the latent the DTCP network reads; the loss is TGCP's
(:func:`~.._tcp.network.tgcp_loss`, the paper's weights: waypoints, the Beta NLL of the
expert's action now and at every future control step, speed) plus the codec's penalty
(beta times the VIB's KL to N(0, I)). Labels are the expert's, as for TGCP
(:class:`~.._tcp.training.TgcpTraining`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from tocd_bench.contract import LatentTraining

from .._tcp.training import TgcpTraining
from .config import DtcpConfig

if TYPE_CHECKING:
    from tocd_bench.data.dataset import Dataset


class DtcpTraining(TgcpTraining):
    """The codec's part (``codec``) and DTCP as one model, trained on expert data; installs
    as the agent's checkpoint and the codec's (:meth:`companions`)."""

    def __init__(self, cfg: DtcpConfig, codec: LatentTraining) -> None:
        super().__init__(cfg)
        self.codec = codec

    def model(self) -> Any:
        from torch import nn

        from .network import DtcpNet

        channels, *grid = self.codec.latent_shape()
        model = nn.ModuleDict({"codec": self.codec.model(),
                               "agent": DtcpNet(self.cfg.net, channels, tuple(grid))})
        if self.cfg.init_tgcp is not None:
            self._warm_start(model["agent"], self.cfg.init_tgcp)
        return model

    @staticmethod
    def _warm_start(net: Any, path: str) -> None:
        """TGCP's weights into everything of DTCP but its front end: the same shapes, or
        one line."""
        from tocd_bench.train import checkpoint

        state = {k: v for k, v in checkpoint.load(path, "agent", "tgcp")["state_dict"].items()
                 if not k.startswith(("encoder.", "affordance_head."))}
        own = net.state_dict()
        wrong = [k for k, v in state.items() if k not in own or own[k].shape != v.shape]
        if wrong:
            raise ValueError(f"agent.init_tgcp={path} does not fit: {wrong[0]} differs; a "
                             f"warm start needs the same agent.net sizes")
        net.load_state_dict(state, strict=False)

    def check(self, dataset: Dataset) -> None:
        super().check(dataset)
        self.codec.check(dataset)

    def meta(self) -> dict[str, Any]:
        channels, *grid = self.codec.latent_shape()
        return {**super().meta(), "latent_channels": channels, "latent_grid": list(grid),
                "codec": self.codec.meta()}

    def acting(self, meta: dict[str, Any], state: dict[str, Any]
               ) -> tuple[dict[str, Any], dict[str, Any]]:
        """The agent's part: DTCP's meta and weights (TGCP's auxiliary head left out)."""
        agent_meta = {k: v for k, v in meta.items() if k != "codec"}
        agent_state = {k[len("agent."):]: v for k, v in state.items() if k.startswith("agent.")}
        return super().acting(agent_meta, agent_state)

    def companions(self, meta: dict[str, Any], state: dict[str, Any]
                   ) -> dict[str, tuple[str, dict[str, Any], dict[str, Any]]]:
        """The codec's part, installed as its own checkpoint: kind -> (plugin, meta, state)."""
        return {"codec": (self.codec.plugin, meta["codec"],
                          {k[len("codec."):]: v for k, v in state.items()
                           if k.startswith("codec.")})}

    def loss(self, model: Any, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        import torch

        from .._tcp.network import tgcp_loss

        t = self.targets(batch)

        def drive(condition: Any) -> dict[str, Any]:
            latent, codec_terms = self.codec.latents(model["codec"], t["image"], condition)
            out = model["agent"](latent, t["speed"], t["command"], t["target_point"])
            terms = tgcp_loss(out, t, self.cfg.loss)
            penalty = codec_terms.pop("penalty")
            terms.update(codec_terms)
            terms["total"] = terms["total"] + penalty
            return terms

        if model.training:
            return drive(self.codec.draw())
        runs = {name: drive(c) for name, c in self.codec.validation().items()}
        terms = {f"total_{name}": r["total"] for name, r in runs.items()}
        terms["total"] = torch.stack(list(terms.values())).mean()
        return terms
