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


def keep_strongest(x: torch.Tensor, selected: int) -> torch.Tensor:
    """The paper's symbol selection: of each row's complex symbols ``[B, 2 l_z]`` keep the
    ``selected`` (the paper's l) of largest energy |z_i|^2 and zero the rest (the edge
    zero-fills what was not sent). Ties go to ``torch.topk``'s order."""
    l_z = x.shape[1] // 2
    if not 1 <= selected <= l_z:
        raise ValueError(f"the selected symbols must be in 1..{l_z} (l_z), got {selected}")
    if selected == l_z:
        return x
    pairs = x.view(x.shape[0], l_z, 2)
    energy = pairs.pow(2).sum(dim=2)
    kept = torch.zeros_like(energy, dtype=torch.bool)
    kept.scatter_(1, energy.topk(selected, dim=1).indices, True)
    return (pairs * kept[..., None]).view_as(x)


def index_bits(l_z: int, selected: int) -> int:
    """Bits that tell the edge which ``selected`` of ``l_z`` symbols were sent (the fewest
    any code needs: ceil(log2 C(l_z, l))); the paper does not charge them to the channel."""
    if not 0 < selected < l_z:
        return 0
    return math.ceil(math.log2(math.comb(l_z, selected)))
