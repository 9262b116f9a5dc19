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

Trained only jointly with its agent (``tocd-bench train codec=jscc_vib agent=dtcp``): the
agent's training holds this codec's part (:class:`JsccVibTraining`, paper Algorithm 1).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tocd_bench.contract import (
    Channel,
    ChannelOutput,
    Codec,
    Decoded,
    LatentTraining,
    Payload,
    Plugin,
    register_codec,
)

from ._jscc import UNSENT_NOISE_VAR, JsccCodec, JsccConfig, through_channel
from ._jscc_config import JsccNetConfig
from ._symbols import lmmse_gain, to_complex, to_real

if TYPE_CHECKING:
    from tocd_bench.data.dataset import Dataset

STEP = 168  # the paper's selection grid: one 5G resource block (12 subcarriers x 14 symbols)


@dataclass
class JsccVibConfig(JsccConfig):
    selected: int | None = None  # the paper's l: symbols sent, the strongest; null: l_z
    beta: float = 1e-4  # weight of the VIB's KL term [per nat and latent dimension]
    # training draws l per batch from [low, high] so that one checkpoint serves every l;
    # null: [168, l_z] (168: one 5G resource block, the paper's step)
    train_selected: list[int] | None = None
    init: str | None = None  # warm start of the vehicle's encoder: a jscc_ae checkpoint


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
    # no training of its own: its agent trains both (latent_training)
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

    def latent_training(self, peers: dict[str, Plugin]) -> JsccVibTraining:
        return JsccVibTraining(self, self.training_channel(peers))


def selection_grid(low: int, high: int) -> list[int]:
    """The l a batch may draw: multiples of 168 in [low, high], and ``high`` itself."""
    return sorted({*range(-(-low // STEP) * STEP, high + 1, STEP), high} - {0})


class JsccVibTraining(LatentTraining):
    """JSCC-VIB's part of the joint training (paper Algorithm 1; the agent adds its loss).

    Per batch: the encoder f_e maps the frames to ``l_z`` unit-power symbols, the ``l``
    strongest (l drawn per batch from :func:`selection_grid` of ``train_selected``) travel
    over the channel plugin at an SNR drawn from ``train_snr_db`` at unit power over
    those sent, the edge zero-fills and LMMSE-scales them, and the VIB gives
    N(f_mu, f_sigma^2) from them and their CSI: the agent reads a sample in training, the
    mean otherwise. The penalty is ``beta`` times the VIB's KL to N(0, I) [nats per latent
    dimension]. Validation sends all ``train_selected[1]`` symbols at the low, middle and
    high SNR, with fixed channel draws.
    """

    plugin = "jscc_vib"

    def __init__(self, codec: JsccVibCodec, channel: Channel) -> None:
        self.codec, self.channel = codec, channel
        lo, hi = codec.cfg.train_snr_db
        self.snr_range = (float(lo), float(hi))
        self.grid = selection_grid(*codec.train_selected)
        self.val_snrs = sorted({float(lo), (lo + hi) / 2.0, float(hi)})

    def model(self) -> Any:
        from tocd_bench.train import checkpoint

        from ._jscc_net import JsccVibNet

        net = JsccVibNet(self.codec.net_config())
        init = self.codec.cfg.init
        if init is not None:
            state = checkpoint.load(init, "codec", "jscc_ae")["state_dict"]
            encoder = {k[len("encoder."):]: v for k, v in state.items()
                       if k.startswith("encoder.")}
            own = net.encoder.state_dict()
            wrong = [k for k, v in encoder.items() if k not in own or own[k].shape != v.shape]
            if wrong or set(own) - set(encoder):
                raise ValueError(f"codec.init={init} does not fit: "
                                 f"{(wrong or sorted(set(own) - set(encoder)))[0]} differs; a "
                                 f"warm start needs the same codec.channels and codec.l_z")
            net.encoder.load_state_dict(encoder)
        return net

    def meta(self) -> dict[str, Any]:
        net = self.codec.net_config()
        return {"net": dataclasses.asdict(net), "l_z": net.l_z}

    def latent_shape(self) -> tuple[int, int, int]:
        net = self.codec.net_config()
        return (net.latent_channels(), *net.grid())

    def check(self, dataset: Dataset) -> None:
        net = self.codec.net_config()
        if tuple(dataset.image_shape[:2]) != (net.image_height, net.image_width):
            raise ValueError(f"dataset {dataset.folder} has {dataset.image_shape[0]}x"
                             f"{dataset.image_shape[1]} frames, codec jscc_vib expects "
                             f"{net.image_height}x{net.image_width}: set "
                             f"codec.image_height/image_width")

    def draw(self) -> tuple[int, float, int]:
        """``(l, snr_db, channel seed)`` from torch's RNG."""
        import torch

        selected = self.grid[int(torch.randint(len(self.grid), ()))]
        lo, hi = self.snr_range
        snr = lo + (hi - lo) * float(torch.rand(()))
        return selected, snr, int(torch.randint(2**31 - 1, ()))

    def validation(self) -> dict[str, tuple[int, float, int]]:
        return {f"{snr:g}dB": (self.grid[-1], snr, k) for k, snr in enumerate(self.val_snrs)}

    def latents(self, model: Any, images: Any, condition: tuple[int, float, int]
                ) -> tuple[Any, dict[str, Any]]:
        import torch

        from ._jscc_net import (
            kl_to_standard_normal,
            power_normalise,
            sample_latent,
            send_strongest,
            strongest,
        )

        selected, snr_db, seed = condition
        z = power_normalise(model.encoder(images))
        kept = torch.zeros(z.shape[0], z.shape[1] // 2, dtype=torch.bool)
        kept.scatter_(1, strongest(z.detach(), selected), True)
        received, noise_var = through_channel(self.channel, send_strongest(z, selected),
                                              snr_db, seed, kept)
        mean, log_var = model.vib(received, noise_var)
        latent = sample_latent(mean, log_var) if model.training else mean
        kl = kl_to_standard_normal(mean, log_var)
        return latent, {"kl": kl, "penalty": self.codec.cfg.beta * kl}
