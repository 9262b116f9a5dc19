"""Sizes of the deep JSCC network (torch-free: listing plugins imports no torch)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DOWNSAMPLE = 16  # four stride-2 stages


@dataclass
class JsccNetConfig:
    """Sizes of the JSCC network; every layer size is derived from these fields.

    Parameters
    ----------
    image_height, image_width : int
        Frame size [px]; both multiples of 16. The network accepts only this size.
    l_z : int
        Complex channel symbols per frame (the paper: 1024).
    channels : list[int]
        Output channels of the four stride-2 encoder stages (the decoder mirrors them).
    variational : bool
        The encoder outputs a mean and a log-variance per real symbol dimension
        (JSCC-VAE, JSCC-VIB) instead of the symbols themselves (JSCC-AE).
    """

    image_height: int = 96
    image_width: int = 256
    l_z: int = 1024
    channels: list[int] = field(default_factory=lambda: [32, 64, 96, 128])
    variational: bool = False

    def grid(self) -> tuple[int, int]:
        """Height and width of the latent map [cells]."""
        return self.image_height // DOWNSAMPLE, self.image_width // DOWNSAMPLE

    def latent_channels(self) -> int:
        """Channels of the latent map: enough cells for the ``2 l_z`` reals."""
        h, w = self.grid()
        return math.ceil(2 * self.l_z / (h * w))

    def validate(self) -> None:
        """Raise a one-line ``ValueError`` naming the first inconsistent field."""
        for key in ("image_height", "image_width"):
            value = getattr(self, key)
            if value < DOWNSAMPLE or value % DOWNSAMPLE:
                raise ValueError(f"codec.net.{key} must be a positive multiple of "
                                 f"{DOWNSAMPLE}, got {value}")
        if self.l_z < 1:
            raise ValueError(f"codec.l_z must be >= 1, got {self.l_z}")
        if len(self.channels) != 4 or min(self.channels) < 1:
            raise ValueError(f"codec.net.channels must be 4 positive widths, got "
                             f"{list(self.channels)}")
