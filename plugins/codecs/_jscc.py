"""Reconstruction-oriented deep JSCC codecs: what JSCC-AE and JSCC-VAE share.

The vehicle runs the encoder f_e of :mod:`._jscc_net` on the frame and sends ``l_z``
power-normalised complex symbols straight to the channel (no bits, no FEC). The edge
shrinks the ZF-equalised symbols by their known noise (:func:`lmmse_gain`), runs the
decoder f_d and hands the image agent the reconstruction. The variational encoder (VAE)
sends its mean at run time, so both codecs are deterministic given the channel.

Training (:class:`JsccTraining`, ``tocd-bench train codec=jscc_ae channel=ofdm``) puts
the configured channel plugin itself in the loop. A ZF-equalised perfect-CSI channel is
``y = z + n / h``, linear in ``z`` with gradient 1, so the trainer sends the detached
symbols through the plugin and adds the noise it added (exact for AWGN and the OFDM
frequency model). The SNR is drawn uniformly from ``train_snr_db`` for every batch, so
one model serves every test SNR.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from tocd_bench.contract import (
    Channel,
    ChannelOutput,
    Codec,
    Decoded,
    Payload,
    Plugin,
    PluginConfig,
    Trainable,
)

from ._jscc_config import JsccNetConfig
from ._symbols import lmmse_gain, to_complex, to_real

if TYPE_CHECKING:
    from tocd_bench.data.dataset import Dataset

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


@dataclass
class JsccConfig(PluginConfig):
    """Deep JSCC codec: checkpoint and l_z; sizes and SNR range for training."""

    checkpoint: str | None = None  # null: the shipped checkpoints/<codec name>.pt
    l_z: int = 1024  # complex channel symbols per frame (the paper's value)
    threads: int | None = 1  # torch intra-op threads at run time; null: torch's default
    # training (run time uses the checkpoint's sizes)
    image_height: int = 96  # [px]
    image_width: int = 256  # [px]
    channels: list[int] = field(default_factory=lambda: [32, 64, 96, 128])
    train_snr_db: list[float] = field(default_factory=lambda: [0.0, 20.0])  # [dB] per batch


class JsccCodec(Codec):
    """Deep JSCC over the channel: frame -> ``l_z`` symbols -> reconstructed frame."""

    payload = "symbols"
    delivers = "image"
    #: the encoder outputs a mean and a log-variance (JSCC-VAE)
    variational: ClassVar[bool] = False

    def __init__(self, cfg: JsccConfig) -> None:
        super().__init__(cfg)
        self.net_config().validate()
        check_snr_range(cfg.train_snr_db)
        self._encoder: Any = None
        self._decoder: Any = None

    def net_config(self) -> JsccNetConfig:
        cfg = self.cfg
        return JsccNetConfig(image_height=cfg.image_height, image_width=cfg.image_width,
                             l_z=cfg.l_z, channels=list(cfg.channels),
                             variational=self.variational)

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.cfg.checkpoint) if self.cfg.checkpoint else (
            CHECKPOINTS / f"{self.cfg.name}.pt")

    def train_hint(self) -> str:
        return (f"train one with `tocd-bench train codec={self.cfg.name} codec.l_z="
                f"{self.cfg.l_z} channel=ofdm train.data=DATASET`, then set "
                "codec.checkpoint=PATH")

    def version(self) -> str:
        """Plugin version and the checkpoint's hash: other weights, other results."""
        from tocd_bench.train import checkpoint

        return f"1+{checkpoint.digest(self.checkpoint_path)}"

    def _load(self) -> None:
        import torch

        from tocd_bench.train import checkpoint

        from ._jscc_net import JsccNet

        net = checkpoint.load_model(
            self.checkpoint_path, "codec", self.cfg.name,
            lambda meta: JsccNet(JsccNetConfig(**meta["net"])),
            meta={"l_z": self.cfg.l_z, "variational": self.variational}, hint=self.train_hint())
        if self.cfg.threads is not None:
            torch.set_num_threads(int(self.cfg.threads))
        self._encoder, self._decoder = net.encoder.eval(), net.decoder.eval()

    def _check_frame(self, image: np.ndarray) -> None:
        cfg = self._encoder.cfg
        if image.shape != (cfg.image_height, cfg.image_width, 3):
            raise ValueError(f"frame {'x'.join(map(str, image.shape))} but checkpoint "
                             f"{self.checkpoint_path} was trained on {cfg.image_height}x"
                             f"{cfg.image_width}x3: {self.train_hint()} on frames of this size")

    def encode(self, image: np.ndarray) -> Payload:
        """``[H, W, 3]`` uint8 frame -> ``[l_z]`` complex64 symbols, (1/l_z) sum |z|^2 = 1."""
        return Payload(symbols=self.encode_batch(image[None])[0])

    def encode_batch(self, images: np.ndarray) -> np.ndarray:
        """``[B, H, W, 3]`` uint8 -> ``[B, l_z]`` complex64 symbols."""
        import torch

        from ._jscc_net import power_normalise

        if self._encoder is None:
            self._load()
        self._check_frame(images[0])
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
            out = self._encoder(x)
            z = power_normalise(out[0] if self.variational else out)
        return to_complex(z.numpy())

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        """Received symbols (+ their noise variance) -> ``[H, W, 3]`` uint8 frame."""
        assert payload.symbols is not None, "a JSCC payload carries symbols"
        noise_var = (np.zeros(payload.symbols.shape, np.float32) if csi is None
                     else csi.noise_var)
        return Decoded(image=self.decode_batch(payload.symbols[None], noise_var[None])[0])

    def decode_batch(self, symbols: np.ndarray, noise_var: np.ndarray) -> np.ndarray:
        """``[B, l_z]`` equalised symbols and noise variances -> ``[B, H, W, 3]`` uint8."""
        import torch

        if self._decoder is None:
            self._load()
        if symbols.shape[1] != self.cfg.l_z:
            raise ValueError(f"received {symbols.shape[1]} symbols, codec.l_z is "
                             f"{self.cfg.l_z}")
        with torch.inference_mode():
            y = torch.from_numpy(to_real(symbols) * lmmse_gain(noise_var))
            image = self._decoder(y)
        return to_uint8(image)

    def trainable(self, peers: dict[str, Plugin]) -> JsccTraining:
        return JsccTraining(self, self.training_channel(peers))

    def training_channel(self, peers: dict[str, Plugin]) -> Channel:
        """The job's channel, which training draws SNRs of; one line if it has none."""
        channel = peers.get("channel")
        if not isinstance(channel, Channel) or channel.noiseless or channel.at_snr(
                self.cfg.train_snr_db[0]) is None:
            name = getattr(getattr(channel, "cfg", None), "name", channel)
            raise ValueError(f"codec {self.cfg.name} trains over a noisy channel with an "
                             f"snr_db, not {name!r}: add channel=ofdm or channel=awgn")
        return channel


def check_snr_range(snr_db: list[float]) -> None:
    if len(snr_db) != 2 or not snr_db[0] <= snr_db[1]:
        raise ValueError(f"codec.train_snr_db must be [low, high] dB with low <= high, got "
                         f"{list(snr_db)}")


def to_uint8(image: Any) -> np.ndarray:
    """``[B, 3, H, W]`` float tensor in [0, 1] -> ``[B, H, W, 3]`` uint8."""
    return (image.clamp(0.0, 1.0) * 255.0).round().byte().permute(0, 2, 3, 1).numpy()


UNSENT_NOISE_VAR = 1e3  # what the edge is told of a symbol not sent: -30 dB


def through_channel(channel: Channel, z: Any, snr_db: float, seed: int, sent: Any = None
                    ) -> tuple[Any, Any]:
    """Reals ``[B, 2 l_z]`` over ``channel`` at ``snr_db`` (its draws seeded by ``seed``) ->
    the LMMSE-scaled received reals and every symbol's noise variance ``[B, l_z]``, with
    the gradient of ``z`` passed straight through (a ZF-equalised perfect-CSI channel is
    ``y = z + n / h``: the noise it adds is added to the differentiable symbols). With
    ``sent`` (``[B, l_z]`` bool), only those symbols travel; the others arrive as zeros
    with noise variance :data:`UNSENT_NOISE_VAR`.

    Raises ``FloatingPointError`` (one line) when the channel returns NaN or Inf.
    """
    import torch

    at = channel.at_snr(snr_db)
    at.seed(np.random.default_rng(seed))
    symbols = to_complex(z.detach().numpy())
    mask = np.ones(symbols.shape, bool) if sent is None else sent.numpy()
    received = np.zeros_like(symbols)
    noise_var = np.full(symbols.shape, UNSENT_NOISE_VAR, np.float32)
    for row in range(len(symbols)):
        out = at.transmit(symbols[row][mask[row]])
        if not (np.isfinite(out.symbols).all() and np.isfinite(out.noise_var).all()):
            raise FloatingPointError(f"channel {channel.cfg.name!r} returned NaN or Inf "
                                     f"symbols at {snr_db:.1f} dB: check the channel plugin")
        received[row][mask[row]] = out.symbols
        noise_var[row][mask[row]] = out.noise_var
    added = torch.from_numpy(to_real(received) - to_real(symbols))
    return (z + added) * torch.from_numpy(lmmse_gain(noise_var)), torch.from_numpy(noise_var)


class JsccTraining(Trainable):
    """End-to-end training of :class:`JsccNet` over the ``channel`` plugin.

    Loss: per-frame MSE on [0, 1] pixels, plus ``beta`` times the KL of the encoder's
    Gaussian to N(0, I) per real symbol dimension [nats] for the variational encoder.
    Logged: ``mse``, ``psnr`` [dB] (and ``kl``). Validation runs at the low, middle and
    high SNR of ``train_snr_db`` with fixed channel draws (``psnr_<snr>dB`` terms), the
    encoder's mean instead of a sample, so its curve is comparable across steps.
    """

    def __init__(self, codec: JsccCodec, channel: Channel) -> None:
        self.codec, self.channel = codec, channel
        lo, hi = codec.cfg.train_snr_db
        self.snr_range = (float(lo), float(hi))
        self.val_snrs = sorted({float(lo), (lo + hi) / 2.0, float(hi)})
        self.beta = float(getattr(codec.cfg, "beta", 0.0))

    def model(self) -> Any:
        from ._jscc_net import JsccNet

        return JsccNet(self.codec.net_config())

    def meta(self) -> dict[str, Any]:
        net = self.codec.net_config()
        return {"net": dataclasses.asdict(net), "l_z": net.l_z, "variational": net.variational}

    def check(self, dataset: Dataset) -> None:
        net = self.codec.net_config()
        want = (net.image_height, net.image_width, 3)
        if tuple(dataset.image_shape) != want:
            raise ValueError(f"dataset {dataset.folder} has {dataset.image_shape[0]}x"
                             f"{dataset.image_shape[1]} frames, the codec expects "
                             f"{want[0]}x{want[1]}: set codec.image_height/image_width")

    def through_channel(self, z: Any, snr_db: float, seed: int) -> Any:
        """Normalised symbols ``[B, 2 l_z]`` -> what the decoder gets, with the gradient of
        ``z`` passed straight through the (linear, ZF-equalised) channel."""
        return through_channel(self.channel, z, snr_db, seed)[0]

    def loss(self, model: Any, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        import torch

        from ._jscc_net import kl_to_standard_normal, power_normalise, sample_latent

        x = torch.from_numpy(batch["image"]).permute(0, 3, 1, 2)
        target = x.float() / 255.0
        out = model.encoder(x)
        terms: dict[str, Any] = {}
        latent = out
        if self.codec.variational:
            mean, log_var = out
            latent = sample_latent(mean, log_var) if model.training else mean
            terms["kl"] = kl_to_standard_normal(mean, log_var)
        z = power_normalise(latent)

        def reconstruct(snr_db: float, seed: int) -> tuple[Any, Any]:
            recon = model.decoder(self.through_channel(z, snr_db, seed))
            mse = (recon - target).pow(2).mean(dim=(1, 2, 3))
            return mse.mean(), (10.0 * torch.log10(1.0 / mse.clamp_min(1e-10))).mean()

        if model.training:
            lo, hi = self.snr_range
            # torch's RNG (restored on resume) draws the SNR and seeds the channel
            snr = lo + (hi - lo) * float(torch.rand(()))
            terms["mse"], terms["psnr"] = reconstruct(snr, int(torch.randint(2**31 - 1, ())))
        else:
            mses = []
            for k, snr in enumerate(self.val_snrs):
                mse, terms[f"psnr_{snr:g}dB"] = reconstruct(snr, k)
                mses.append(mse)
            terms["mse"] = torch.stack(mses).mean()
        terms["total"] = terms["mse"] + self.beta * terms.get("kl", 0.0)
        return terms
