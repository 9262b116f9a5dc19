"""JSCC-VIB: the paper's task-oriented JSCC (Sec. IV), trained with DTCP for driving.

On the vehicle, the same encoder f_e as JSCC-AE and JSCC-VAE maps the frame to ``l_z``
symbols at unit average power; the ``selected`` strongest (|z_i|^2, the paper's l) are
sent, at unit average power over those sent, straight to the channel (no bits, no FEC).
The indices of the sent symbols are side information the paper does not charge to the
channel: ``Payload.meta["side_bits"]`` says how many bits they take.

At the edge the symbols are zero-filled back to ``l_z``, shrunk by their known noise
(LMMSE, as the other JSCC codecs) and the VIB's f_mu, f_sigma turn them and their CSI
into p(z_hat | x) = N(f_mu, f_sigma^2 I); the agent (``dtcp``) reads the mean, a
``[latent_channels, h, w]`` float32 map. It delivers a latent, not an image: an image
agent paired with it fails before any episode.

Trained only jointly with its agent (``tocd-bench train codec=jscc_vib agent=dtcp``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tocd_bench.contract import ChannelOutput, Codec, Decoded, Payload, register_codec

from ._jscc import JsccCodec, JsccConfig
from ._jscc_config import JsccNetConfig
from ._symbols import lmmse_gain, to_complex, to_real

UNSENT_NOISE_VAR = 1e3  # what the edge's VIB is told of a symbol not sent: -30 dB


@dataclass
class JsccVibConfig(JsccConfig):
    selected: int | None = None  # the paper's l: symbols sent, the strongest; null: l_z
    beta: float = 1e-4  # weight of the VIB's KL term [per nat and latent dimension]
    # training draws l per batch from [low, high] so that one checkpoint serves every l;
    # null: [168, l_z] (168: one 5G resource block, the paper's step)
    train_selected: list[int] | None = None


@register_codec("jscc_vib", config=JsccVibConfig)
class JsccVibCodec(JsccCodec):
    """Task-oriented JSCC: ``selected`` of ``l_z`` analog symbols per frame, a latent at
    the edge.

    Input
    -----
    image : [H, W, 3] uint8 RGB, the checkpoint's size (default 96x256).

    Output
    ------
    Payload.symbols ``[l]`` complex64, (1/selected) sum |z_i|^2 = 1;
    ``meta["index"]`` ``[l]`` int64 positions in 0..l_z-1, ``meta["side_bits"]`` the
    bits they take.
    The edge decodes ``Decoded.latent`` ``[latent_channels, h, w]`` float32.
    """

    delivers = "latent"
    # no training of its own: its agent trains both, taking this codec as a peer
    trainable = Codec.trainable

    def __init__(self, cfg: JsccVibConfig) -> None:
        super().__init__(cfg)
        self.selected = cfg.l_z if cfg.selected is None else int(cfg.selected)
        self.train_selected = ([min(168, cfg.l_z), cfg.l_z] if cfg.train_selected is None
                               else [int(v) for v in cfg.train_selected])
        for name, value in (("selected", self.selected),
                            *(("train_selected", v) for v in self.train_selected)):
            if not 1 <= value <= cfg.l_z:
                raise ValueError(f"codec.{name} must be in 1..{cfg.l_z} (codec.l_z), got "
                                 f"{value}")
        low, high = (self.train_selected + [0, 0])[:2]
        if len(self.train_selected) != 2 or low > high:
            raise ValueError(f"codec.train_selected must be [low, high] with low <= high, "
                             f"got {self.train_selected}")
        if not cfg.beta >= 0:
            raise ValueError(f"codec.beta must be >= 0, got {cfg.beta}")
        self._vib: Any = None

    def net_config(self) -> JsccNetConfig:
        return JsccNetConfig(**{**super().net_config().__dict__, "variational": False})

    def train_hint(self) -> str:
        return ("train it with its agent: `tocd-bench train codec=jscc_vib agent=dtcp "
                "channel=ofdm train.data=DATASET`, then set codec.checkpoint=PATH")

    def _load(self) -> None:
        import torch

        from tocd_bench.train import checkpoint

        from ._jscc_net import JsccVibNet

        net = checkpoint.load_model(
            self.checkpoint_path, "codec", "jscc_vib",
            lambda meta: JsccVibNet(JsccNetConfig(**meta["net"])),
            meta={"l_z": self.cfg.l_z}, hint=self.train_hint())
        if self.cfg.threads is not None:
            torch.set_num_threads(int(self.cfg.threads))
        self._encoder, self._vib = net.encoder.eval(), net.vib.eval()

    def encode(self, image: np.ndarray) -> Payload:
        import torch

        from ._jscc_net import index_bits, power_normalise, send_strongest, strongest

        if self._encoder is None:
            self._load()
        self._check_frame(image)
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(image[None])).permute(0, 3, 1, 2)
            z = power_normalise(self._encoder(x))
            index = strongest(z, self.selected)[0].numpy()
            sent = to_complex(send_strongest(z, self.selected).numpy())[0]
        return Payload(symbols=sent[index], meta={
            "index": index, "side_bits": index_bits(self.cfg.l_z, self.selected)})

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        """Received symbols (+ their noise variance) -> ``Decoded.latent``, the VIB's mean."""
        import torch

        assert payload.symbols is not None, "a JSCC payload carries symbols"
        if self._vib is None:
            self._load()
        index = np.asarray(payload.meta["index"])
        if payload.symbols.shape != index.shape:
            raise ValueError(f"received {payload.symbols.shape[0]} symbols for "
                             f"{index.shape[0]} sent indices")
        l_z = self.cfg.l_z
        z = np.zeros(l_z, np.complex64)
        z[index] = payload.symbols
        noise_var = np.full(l_z, UNSENT_NOISE_VAR, np.float32)
        noise_var[index] = 0.0 if csi is None else csi.noise_var
        with torch.inference_mode():
            received = torch.from_numpy(to_real(z[None]) * lmmse_gain(noise_var[None]))
            mean, _ = self._vib(received, torch.from_numpy(noise_var[None]))
        return Decoded(latent=mean[0].numpy())
