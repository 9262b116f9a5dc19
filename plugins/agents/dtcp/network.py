"""The DTCP network: TGCP's two branches (:class:`~.._tcp.network.TgcpNet`) reading the
JSCC-VIB latent map instead of the camera frame.

The latent arrives on the grid the JSCC encoder wrote it on (``[latent_channels, h, w]``,
16x downsampled: 6 x 16 cells at 96 x 256), which is the grid of TGCP's feature map, so
a small convolutional front end lifts it to TGCP's feature channels and everything after
(measurement embedding, trajectory GRU, trajectory-guided control GRU, Beta, speed and
value heads) is TGCP's, and can start from TGCP's weights.

Its horizons are TGCP's: 4 waypoints every 10 slots (to 40 slots ahead) and control
steps every 5 slots to 20 slots ahead, the longest delay the paper evaluates.
"""

from __future__ import annotations

import torch
from torch import nn

from .._tcp.config import TgcpNetConfig
from .._tcp.network import TgcpNet


class LatentEncoder(nn.Module):
    """Latent map -> feature map and its spatial mean, as TGCP's image encoder returns them.

    Input
    -----
    latent : [B, latent_channels, h, w], float32

    Output
    ------
    fmap : [B, C, h, w], float32 with ``C = cfg.channels[-1]``
    pooled : [B, C], float32
    """

    def __init__(self, latent_channels: int, cfg: TgcpNetConfig) -> None:
        super().__init__()
        c = cfg.channels[-1]
        self.net = nn.Sequential(nn.Conv2d(latent_channels, c, 3, padding=1),
                                 nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1),
                                 nn.ReLU(inplace=True))

    def forward(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fmap = self.net(latent)
        return fmap, fmap.mean(dim=(2, 3))


class DtcpNet(TgcpNet):
    """TgcpNet on a latent map: inputs and outputs as :class:`TgcpNet`, except that the
    first input is the latent ``[B, latent_channels, h, w]`` float32 whose grid ``(h, w)``
    is ``cfg.feature_size()``.

    Raises ``ValueError`` (one line) when the two grids differ.
    """

    def __init__(self, cfg: TgcpNetConfig, latent_channels: int,
                 latent_grid: tuple[int, int]) -> None:
        super().__init__(cfg)
        if tuple(latent_grid) != cfg.feature_size():
            raise ValueError(f"the codec's latent grid {tuple(latent_grid)} is not TGCP's "
                             f"feature grid {cfg.feature_size()} for {cfg.image_height}x"
                             f"{cfg.image_width} frames: use the frame size of the codec")
        self.latent_channels = latent_channels
        self.encoder = LatentEncoder(latent_channels, cfg)

    def _frame_features(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        expected = (self.latent_channels, *self.cfg.feature_size())
        if latent.dim() != 4 or tuple(latent.shape[1:]) != expected:
            raise ValueError(f"latent shape {tuple(latent.shape)} != [B, "
                             f"{', '.join(map(str, expected))}]")
        return self.encoder(latent.float())

