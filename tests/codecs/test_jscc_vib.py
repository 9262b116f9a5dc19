"""JSCC-VIB: the strongest symbols sent at unit power, their indices as side information,
and a latent (the VIB's mean) at the edge; a wrong l is one line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from tocd_bench_plugins.channels.awgn import AwgnChannel, AwgnConfig
from tocd_bench_plugins.codecs._jscc_net import JsccVibNet, index_bits
from tocd_bench_plugins.codecs.jscc_vib import JsccVibCodec, JsccVibConfig

from tocd_bench.train import checkpoint

H, W = 32, 64
SMALL = {"image_height": H, "image_width": W, "channels": [4, 8, 8, 8], "l_z": 64}


def codec_with_weights(tmp_path: Path, **kw) -> JsccVibCodec:
    codec = JsccVibCodec(JsccVibConfig(name="jscc_vib", **{**SMALL, **kw}))
    torch.manual_seed(0)
    net = JsccVibNet(codec.net_config())
    path = tmp_path / "jscc_vib.pt"
    checkpoint.save(path, "codec", "jscc_vib", {"net": dataclasses.asdict(net.cfg),
                                                "l_z": net.cfg.l_z}, net.state_dict(), {})
    return JsccVibCodec(JsccVibConfig(name="jscc_vib", checkpoint=str(path),
                                      **{**SMALL, **kw}))


def frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def test_it_sends_the_strongest_symbols_at_unit_power_with_their_indices(tmp_path) -> None:
    codec = codec_with_weights(tmp_path, selected=24)
    payload = codec.encode(frame())
    index = payload.meta["index"]
    assert payload.symbols.shape == (24,) and index.shape == (24,)
    assert np.all(np.diff(index) > 0) and index.max() < 64
    assert np.mean(np.abs(payload.symbols) ** 2) == pytest.approx(1.0, rel=1e-5)
    assert payload.meta["side_bits"] == index_bits(64, 24) > 0
    full = codec_with_weights(tmp_path, selected=64).encode(frame())
    assert full.meta["index"].tolist() == list(range(64)) and full.meta["side_bits"] == 0
    energy = np.abs(full.symbols) ** 2  # the 24 sent are the 24 strongest of the 64
    assert energy[index].min() >= np.delete(energy, index).max()


def test_the_edge_delivers_the_vibs_mean_as_a_latent_map(tmp_path) -> None:
    codec = codec_with_weights(tmp_path, selected=24)
    assert codec.delivers == "latent"
    channel = AwgnChannel(AwgnConfig(name="awgn", snr_db=10.0))
    channel.seed(np.random.default_rng(0))
    payload = codec.encode(frame())
    out = channel.transmit(payload.symbols)
    payload.symbols = out.symbols
    decoded = codec.decode(payload, out)
    c = codec.net_config().latent_channels()
    assert decoded.image is None and decoded.latent.shape == (c, H // 16, W // 16)
    assert decoded.latent.dtype == np.float32 and np.isfinite(decoded.latent).all()
    again = codec.decode(dataclasses.replace(payload), out)
    assert np.array_equal(again.latent, decoded.latent)  # the mean: no sampling at test


@pytest.mark.parametrize(("key", "value", "message"), [
    ("selected", 0, r"codec.selected must be in 1..64 \(codec.l_z\), got 0"),
    ("selected", 65, r"codec.selected must be in 1..64 \(codec.l_z\), got 65"),
    ("train_selected", [8, 100], r"codec.train_selected must be in 1..64 \(codec.l_z\)"),
    ("train_selected", [40, 20], r"codec.train_selected must be \[low, high\]"),
])
def test_a_wrong_selection_is_one_line(key, value, message) -> None:
    with pytest.raises(ValueError, match=message):
        JsccVibCodec(JsccVibConfig(name="jscc_vib", **{**SMALL, key: value}))
