"""JSCC-VAE: variational deep JSCC, robust to channel variation (Saidutta et al. 2021).

The same network as JSCC-AE, but the encoder outputs a mean and a log-variance per real
symbol dimension; training samples by reparameterisation and adds beta * KL(N(mu,
sigma^2) || N(0, I)) to the reconstruction MSE. At run time the vehicle sends the
power-normalised mean (deterministic). Shared machinery: :mod:`._jscc`.
"""

from __future__ import annotations

from dataclasses import dataclass

from tocd_bench.contract import register_codec

from ._jscc import JsccCodec, JsccConfig


@dataclass
class JsccVaeConfig(JsccConfig):
    beta: float = 1e-4  # weight of the KL term [per nat and real symbol dimension]


@register_codec("jscc_vae", config=JsccVaeConfig)
class JsccVaeCodec(JsccCodec):
    """Variational deep JSCC (MSE + beta KL over the channel); l_z analog symbols per frame.

    Input
    -----
    image : [H, W, 3] uint8 RGB, the checkpoint's size (default 96x256).

    Output
    ------
    Payload.symbols ``[l_z]`` complex64 (the normalised mean) with (1/l_z) sum |z_i|^2 = 1;
    the edge decodes a ``[H, W, 3]`` uint8 reconstruction.
    """

    variational = True

    def __init__(self, cfg: JsccVaeConfig) -> None:
        if not cfg.beta >= 0:
            raise ValueError(f"codec.beta must be >= 0, got {cfg.beta}")
        super().__init__(cfg)
