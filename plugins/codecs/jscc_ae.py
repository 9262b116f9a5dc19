"""JSCC-AE: deep joint source-channel coding of images (Bourtsoulatze et al. 2019).

The encoder maps the frame to ``l_z`` complex symbols under the average power
constraint; the edge decodes an image from what the channel delivers and the image
agent (TGCP) drives from it. Trained for reconstruction (MSE) over the channel, with no
knowledge of the driving task. The machinery is shared with JSCC-VAE in :mod:`._jscc`.
"""

from __future__ import annotations

from dataclasses import dataclass

from tocd_bench.contract import register_codec

from ._jscc import JsccCodec, JsccConfig


@dataclass
class JsccAeConfig(JsccConfig):
    pass


@register_codec("jscc_ae", config=JsccAeConfig)
class JsccAeCodec(JsccCodec):
    """Deep JSCC autoencoder (MSE over the channel); l_z analog symbols per frame.

    Input
    -----
    image : [H, W, 3] uint8 RGB, the checkpoint's size (default 96x256).

    Output
    ------
    Payload.symbols ``[l_z]`` complex64 with (1/l_z) sum |z_i|^2 = 1; the edge decodes a
    ``[H, W, 3]`` uint8 reconstruction.
    """
