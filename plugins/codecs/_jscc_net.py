"""Deep JSCC network shared by the JSCC codecs (and, later, the task-oriented JSCC-VIB).

One architecture for every JSCC method, as the paper compares them ("the same network
structure for fair comparison"): a convolutional encoder f_e (Bourtsoulatze et al. 2019:
stride-2 convolutions with PReLU) whose last layer's channel count sets l_z, the per-frame
power normalisation of the paper's constraint, and a mirrored decoder f_d. Agent-side
models import :class:`JsccEncoder` from here (``tocd_bench_plugins.codecs._jscc_net``);
the core knows none of it.

Symbols are carried as reals: ``[B, 2 l_z]`` with complex symbol i = ``(x[2i], x[2i+1])``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ._jscc_config import JsccNetConfig


def _stage(c_in: int, c_out: int, kernel: int) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, kernel, stride=2, padding=kernel // 2), nn.PReLU(c_out)]


class JsccEncoder(nn.Module):
    """f_e: image ``[B, 3, H, W]`` uint8 -> ``[B, 2 l_z]`` reals (before normalisation).

    With ``variational`` the output is ``(mean, log_var)``, each ``[B, 2 l_z]``.
    """

    def __init__(self, cfg: JsccNetConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c = list(cfg.channels)
        layers: list[nn.Module] = [*_stage(3, c[0], 5)]
        for c_in, c_out in zip(c[:-1], c[1:], strict=True):
            layers += _stage(c_in, c_out, 3)
        self.net = nn.Sequential(*layers)
        heads = 2 if cfg.variational else 1
        self.head = nn.Conv2d(c[-1], heads * cfg.latent_channels(), 3, padding=1)

    def forward(self, image: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        y = self.head(self.net(image.float() / 255.0))
        n = 2 * self.cfg.l_z
        if self.cfg.variational:
            mean, log_var = y.chunk(2, dim=1)
            return mean.flatten(1)[:, :n], log_var.flatten(1)[:, :n].clamp(-12.0, 6.0)
        return y.flatten(1)[:, :n]


class JsccDecoder(nn.Module):
    """f_d: received reals ``[B, 2 l_z]`` -> image ``[B, 3, H, W]`` float in [0, 1]."""

    def __init__(self, cfg: JsccNetConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c = list(cfg.channels)[::-1]
        layers: list[nn.Module] = [nn.Conv2d(cfg.latent_channels(), c[0], 3, padding=1),
                                   nn.PReLU(c[0])]
        for c_in, c_out in zip(c[:-1], c[1:], strict=True):
            layers += [nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1), nn.PReLU(c_out)]
        layers += [nn.ConvTranspose2d(c[-1], 3, 4, stride=2, padding=1), nn.Sigmoid()]
        self.net = nn.Sequential(*layers)

    def forward(self, received: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        h, w = cfg.grid()
        cells = cfg.latent_channels() * h * w
        padded = nn.functional.pad(received, (0, cells - received.shape[1]))
        return self.net(padded.view(-1, cfg.latent_channels(), h, w))


class JsccNet(nn.Module):
    """f_e and f_d in one module: one state dict per checkpoint."""

    def __init__(self, cfg: JsccNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = JsccEncoder(cfg)
        self.decoder = JsccDecoder(cfg)


def power_normalise(x: torch.Tensor, power: float = 1.0) -> torch.Tensor:
    r"""Scale each row of ``x`` ``[B, 2 l_z]`` so that :math:`\frac{1}{l_z}\sum_i |z_i|^2 = P`.

    The paper's average power constraint, met with equality (the strongest signal).
    """
    l_z = x.shape[1] / 2
    norm = x.pow(2).sum(dim=1, keepdim=True).clamp_min(1e-12).sqrt()
    return x * (math.sqrt(l_z * power) / norm)


def sample_latent(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """Reparameterised draw ``mean + exp(log_var / 2) * eps`` (torch's RNG)."""
    return mean + torch.exp(0.5 * log_var) * torch.randn_like(mean)


def kl_to_standard_normal(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, var) || N(0, 1)) per real dimension [nats], averaged: a scalar."""
    return 0.5 * (mean.pow(2) + log_var.exp() - 1.0 - log_var).mean()


def strongest(x: torch.Tensor, selected: int) -> torch.Tensor:
    """The paper's symbol selection D_t: of each row's complex symbols ``[B, 2 l_z]`` the
    indices ``[B, selected]`` (ascending) of the ``selected`` (the paper's l) of largest
    energy |z_i|^2. Ties go to ``torch.topk``'s order."""
    l_z = x.shape[1] // 2
    if not 1 <= selected <= l_z:
        raise ValueError(f"the selected symbols must be in 1..{l_z} (l_z), got {selected}")
    energy = x.view(x.shape[0], l_z, 2).pow(2).sum(dim=2)
    return energy.topk(selected, dim=1).indices.sort(dim=1).values


def keep_strongest(x: torch.Tensor, selected: int) -> torch.Tensor:
    """``x`` ``[B, 2 l_z]`` with all but its :func:`strongest` symbols zeroed (what the edge
    holds once it zero-fills what was not sent)."""
    l_z = x.shape[1] // 2
    if selected == l_z:
        return x
    kept = torch.zeros(x.shape[0], l_z, dtype=torch.bool)
    kept.scatter_(1, strongest(x, selected), True)
    return (x.view(x.shape[0], l_z, 2) * kept[..., None]).view_as(x)


def index_bits(l_z: int, selected: int) -> int:
    """Bits that tell the edge which ``selected`` of ``l_z`` symbols were sent (the fewest
    any code needs: ceil(log2 C(l_z, l))); the paper does not charge them to the channel."""
    if not 0 < selected < l_z:
        return 0
    return math.ceil(math.log2(math.comb(l_z, selected)))


def to_grid(x: torch.Tensor, cfg: JsccNetConfig) -> torch.Tensor:
    """Reals ``[B, 2 l_z]`` -> the latent map ``[B, latent_channels, h, w]`` (zero-padded),
    the layout the encoder's head wrote them in."""
    h, w = cfg.grid()
    cells = cfg.latent_channels() * h * w
    return nn.functional.pad(x, (0, cells - x.shape[1])).view(-1, cfg.latent_channels(), h, w)


class EdgeVib(nn.Module):
    """The edge side of JSCC-VIB: received symbols and their CSI -> the Gaussian
    p(z_hat | x) = N(f_mu, f_sigma^2 I) that the agent reads (paper Sec. IV).

    Input
    -----
    received : [B, 2 l_z], float32
        LMMSE-scaled received reals, zero where a symbol was not sent.
    noise_var : [B, l_z], float32
        Post-equalisation noise variance of each symbol (large where not sent).

    Output
    ------
    mean, log_var : [B, latent_channels, h, w], float32 each (the latent map's layout).
    """

    def __init__(self, cfg: JsccNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.latent_channels()
        self.net = nn.Sequential(nn.Conv2d(2 * c, 2 * c, 3, padding=1), nn.PReLU(2 * c),
                                 nn.Conv2d(2 * c, 2 * c, 1))

    def forward(self, received: torch.Tensor, noise_var: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        csi = torch.log1p(noise_var).repeat_interleave(2, dim=1)
        y = self.net(torch.cat([to_grid(received, self.cfg), to_grid(csi, self.cfg)], 1))
        mean, log_var = y.chunk(2, dim=1)
        return mean, log_var.clamp(-12.0, 6.0)


class JsccVibNet(nn.Module):
    """JSCC-VIB's two halves in one module: f_e on the vehicle, the VIB at the edge."""

    def __init__(self, cfg: JsccNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = JsccEncoder(cfg)
        self.vib = EdgeVib(cfg)


def send_strongest(z: torch.Tensor, selected: int) -> torch.Tensor:
    """Normalised symbols ``[B, 2 l_z]`` -> :func:`keep_strongest`, scaled back to unit
    average power over the symbols sent (the transmitter spends its power on those)."""
    kept = keep_strongest(z, selected)
    return kept * (selected / kept.pow(2).sum(dim=1, keepdim=True).clamp_min(1e-12)).sqrt()
