"""JSCC-AE / JSCC-VAE codecs: power constraint, shapes, training over the channel,
valid reconstructions, determinism and one-line errors.

Small networks on 32 x 64 frames collected here (module fixture), single-threaded.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import one_line_error

torch = pytest.importorskip("torch")

from tocd_bench_plugins.channels.awgn import AwgnChannel, AwgnConfig  # noqa: E402
from tocd_bench_plugins.channels.ofdm import OfdmChannel, OfdmConfig  # noqa: E402
from tocd_bench_plugins.codecs._jscc_config import JsccNetConfig  # noqa: E402
from tocd_bench_plugins.codecs._jscc_net import (  # noqa: E402
    JsccDecoder,
    JsccEncoder,
    JsccNet,
    power_normalise,
)
from tocd_bench_plugins.codecs._symbols import lmmse_gain, to_complex, to_real  # noqa: E402
from tocd_bench_plugins.codecs.jscc_ae import JsccAeCodec, JsccAeConfig  # noqa: E402
from tocd_bench_plugins.codecs.jscc_vae import JsccVaeCodec, JsccVaeConfig  # noqa: E402

from tocd_bench.cli import main  # noqa: E402
from tocd_bench.contract import Channel, ChannelOutput, Payload  # noqa: E402
from tocd_bench.train import checkpoint  # noqa: E402
from tocd_bench.train import trainer as training  # noqa: E402

H, W = 32, 64  # [px]
SMALL = {"image_height": H, "image_width": W, "channels": [4, 8, 8, 8]}
CODECS = {"jscc_ae": (JsccAeCodec, JsccAeConfig), "jscc_vae": (JsccVaeCodec, JsccVaeConfig)}


def make_codec(name: str, path: Path | None = None, l_z: int = 48, **kw) -> JsccAeCodec:
    cls, config = CODECS[name]
    return cls(config(name=name, checkpoint=None if path is None else str(path), l_z=l_z,
                      **{**SMALL, **kw}))


def save_untrained(tmp_path: Path, name: str, l_z: int = 48, seed: int = 0) -> Path:
    """A checkpoint of a freshly initialised network, as `train` would write it."""
    codec = make_codec(name, l_z=l_z)
    torch.manual_seed(seed)
    net = JsccNet(codec.net_config())
    trainable = codec.trainable({"channel": AwgnChannel(AwgnConfig(name="awgn"))})
    path = tmp_path / f"{name}-{l_z}.pt"
    checkpoint.save(path, "codec", name, trainable.meta(), net.state_dict(), {})
    return path


def frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, H, W, 3), dtype=np.uint8)


# ------------------------------------------------------------------ network


@pytest.mark.parametrize("variational", [False, True])
@pytest.mark.parametrize("l_z", [1, 7, 64, 1024, 3000])
def test_shapes_for_several_l_z(l_z, variational) -> None:
    cfg = JsccNetConfig(**SMALL, l_z=l_z, variational=variational)
    x = torch.from_numpy(frames(2)).permute(0, 3, 1, 2)
    with torch.no_grad():
        out = JsccEncoder(cfg)(x)
        mean = out[0] if variational else out
        image = JsccDecoder(cfg)(power_normalise(mean))
    assert mean.shape == (2, 2 * l_z)
    if variational:
        assert out[1].shape == (2, 2 * l_z)
    assert image.shape == (2, 3, H, W)
    assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0


def test_bad_net_sizes_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="multiple of 16"):
        JsccNetConfig(image_height=40).validate()
    with pytest.raises(ValueError, match="codec.l_z"):
        JsccNetConfig(l_z=0).validate()


@pytest.mark.parametrize("name", sorted(CODECS))
def test_power_constraint_holds_per_frame(tmp_path, name) -> None:
    codec = make_codec(name, save_untrained(tmp_path, name, l_z=100), l_z=100)
    batch = frames(5)
    batch[0] = 0  # a black frame too
    z = codec.encode_batch(batch)
    assert z.shape == (5, 100) and z.dtype == np.complex64
    power = (np.abs(z) ** 2).mean(axis=1)
    np.testing.assert_allclose(power, 1.0, rtol=1e-5)
    one = codec.encode(batch[2]).symbols
    np.testing.assert_allclose(one, z[2], rtol=1e-5, atol=1e-6)


def test_complex_pairs_round_trip() -> None:
    x = np.arange(8, dtype=np.float32).reshape(2, 4)
    z = to_complex(x)
    assert z.shape == (2, 2) and z[0, 1] == 2 + 3j
    np.testing.assert_array_equal(to_real(z), x)


def test_lmmse_gain_shrinks_faded_symbols() -> None:
    gain = lmmse_gain(np.array([0.0, 1.0, 1e6], np.float32))
    np.testing.assert_allclose(gain, [1.0, 1.0, 0.5, 0.5, 1e-6, 1e-6], rtol=1e-5)


# ------------------------------------------------------------------ codec


@pytest.mark.parametrize("name", sorted(CODECS))
def test_decoder_output_is_a_valid_image(tmp_path, name) -> None:
    codec = make_codec(name, save_untrained(tmp_path, name))
    huge = (1e6 * np.random.default_rng(3).standard_normal(96)).astype(np.float32)
    for symbols in (np.zeros(48, np.complex64), huge.view(np.complex64),
                    codec.encode(frames(1)[0]).symbols):
        csi = ChannelOutput(symbols=symbols, csi=np.ones(48, np.complex64),
                            noise_var=np.full(48, 0.1, np.float32))
        for received in (None, csi):
            d = codec.decode(Payload(symbols=symbols), received)
            assert d.ok and d.image.shape == (H, W, 3) and d.image.dtype == np.uint8


@pytest.mark.parametrize("name", sorted(CODECS))
def test_same_seed_gives_the_same_symbols(tmp_path, name) -> None:
    path = save_untrained(tmp_path, name)
    image = frames(1, seed=5)[0]
    a, b = make_codec(name, path), make_codec(name, path)
    za, zb = a.encode(image).symbols, b.encode(image).symbols
    np.testing.assert_array_equal(za, zb)
    received = []
    for _ in range(2):
        channel = OfdmChannel(OfdmConfig(name="ofdm", snr_db=5.0))
        channel.seed(np.random.default_rng(11))
        received.append(a.decode(Payload(symbols=za), channel.transmit(za)).image)
    np.testing.assert_array_equal(*received)


def test_wrong_checkpoint_l_z_and_frame_size_are_one_line_errors(tmp_path) -> None:
    vae = save_untrained(tmp_path, "jscc_vae")
    with pytest.raises(checkpoint.CheckpointError, match="is for codec 'jscc_vae', not codec "
                       "'jscc_ae'") as err:
        make_codec("jscc_ae", vae).encode(frames(1)[0])
    assert len(str(err.value).splitlines()) == 1
    ae = save_untrained(tmp_path, "jscc_ae", l_z=48)
    with pytest.raises(checkpoint.CheckpointError, match="l_z=48, this config needs 64"):
        make_codec("jscc_ae", ae, l_z=64).encode(frames(1)[0])
    with pytest.raises(ValueError, match="trained on 32x64x3"):
        make_codec("jscc_ae", ae).encode(np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        make_codec("jscc_ae", tmp_path / "junk.pt").encode(frames(1)[0])


# ------------------------------------------------------------------ training


class NanChannel(Channel):
    def at_snr(self, snr_db: float) -> NanChannel:
        return NanChannel(self.cfg)

    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        n = len(symbols)
        return ChannelOutput(np.full(n, np.nan, np.complex64), np.ones(n, np.complex64),
                             np.ones(n, np.float32))


@dataclasses.dataclass
class NanConfig(AwgnConfig):
    pass


def test_training_passes_the_channel_noise_and_the_gradient_through() -> None:
    codec = make_codec("jscc_ae", l_z=48)
    channel = OfdmChannel(OfdmConfig(name="ofdm"))
    t = codec.trainable({"channel": channel})
    z = power_normalise(torch.randn(3, 96)).requires_grad_(True)
    y = t.through_channel(z, snr_db=3.0, seed=7)
    # the same draw through the plugin itself, then the receiver's gain
    ref = OfdmChannel(OfdmConfig(name="ofdm", snr_db=3.0))
    ref.seed(np.random.default_rng(7))
    outs = [ref.transmit(row) for row in to_complex(z.detach().numpy())]
    expect = np.stack([to_real(o.symbols) * lmmse_gain(o.noise_var) for o in outs])
    np.testing.assert_allclose(y.detach().numpy(), expect, rtol=1e-5, atol=1e-5)
    y.sum().backward()
    gain = np.stack([lmmse_gain(o.noise_var) for o in outs])
    np.testing.assert_allclose(z.grad.numpy(), gain, rtol=1e-5)

    nan = NanChannel(NanConfig(name="nan"))
    with pytest.raises(FloatingPointError, match="channel 'nan' returned NaN or Inf"):
        codec.trainable({"channel": nan}).through_channel(z, 3.0, 0)


def test_training_needs_a_noisy_channel(tmp_path, capsys, data) -> None:
    err = one_line_error(capsys, ["train", "codec=jscc_ae", "channel=ideal",
                                  f"train.data={data.train}", f"hydra.run.dir={tmp_path}",
                                  "progress=false"])
    assert "trains over a noisy channel" in err and "channel=ofdm" in err


def test_train_target_follows_the_command_line() -> None:
    resolve = training.resolve_target
    built = {"codec": make_codec("jscc_ae"),
             "channel": AwgnChannel(AwgnConfig(name="awgn"))}
    assert resolve(None, built, {"codec", "channel"}) == "codec"
    assert resolve(None, built, {"channel"}) == "agent"
    assert resolve("codec", built, set()) == "codec"
    with pytest.raises(ValueError, match="not a plugin kind"):
        resolve("codek", built, set())
    from tocd_bench_plugins.agents.tgcp import TgcpAgent, TgcpConfig

    built["agent"] = TgcpAgent(TgcpConfig(name="tgcp"))
    with pytest.raises(ValueError, match="both agent and codec can be trained: set "
                       "train.target=agent"):
        resolve(None, built, {"codec", "agent"})


CAMERA = [f"world.camera.height={H}", f"world.camera.width={W}"]
NET = [f"codec.image_height={H}", f"codec.image_width={W}", "codec.channels=[4,8,8,8]",
       "codec.l_z=48"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("frames")
    common = ["collect.max_slots=40", "collect.future_slots=25", *CAMERA, "progress=false"]
    assert main(["collect", *common, "collect.episodes=2", f"collect.out={root / 'train'}",
                 f"hydra.run.dir={root / 'job-train'}"]) == 0
    assert main(["collect", *common, "collect.episodes=1", "collect.seed=1",
                 f"collect.out={root / 'val'}", f"hydra.run.dir={root / 'job-val'}"]) == 0
    return SimpleNamespace(train=root / "train", val=root / "val")


@pytest.mark.parametrize("name", sorted(CODECS))
def test_short_training_lowers_the_loss_and_ships_a_codec(tmp_path, data, name) -> None:
    out, job = tmp_path / "out", tmp_path / "job"
    assert main(["train", f"codec={name}", "channel=awgn", *NET, "codec.train_snr_db=[5,15]",
                 f"train.data={data.train}", f"train.val_data={data.val}",
                 "train.batch_size=8", "train.epochs=8", "train.lr=3e-3",
                 "train.warmup_steps=2", "train.log_every=5", "train.val_every=20",
                 "train.threads=1", f"train.out={out}", f"hydra.run.dir={job}",
                 "progress=false"]) == 0
    with open(out / training.CURVES_CSV, newline="") as f:
        rows = list(csv.DictReader(f))
    train_rows = [r for r in rows if r["split"] == "train"]
    val_rows = [r for r in rows if r["split"] == "val"]
    mse = [float(r["mse"]) for r in train_rows]
    assert np.mean(mse[-2:]) < 0.8 * np.mean(mse[:2]), mse
    assert {"psnr_5dB", "psnr_10dB", "psnr_15dB"} <= set(val_rows[-1])
    assert float(val_rows[-1]["psnr_15dB"]) > float(val_rows[0]["psnr_15dB"])
    if name == "jscc_vae":
        assert all(np.isfinite(float(r["kl"])) for r in train_rows)
    record = json.loads((job / "record.json").read_text())
    assert record["status"] == "ok" and record["training"]["target"] == "codec"

    codec = make_codec(name, out / training.MODEL, l_z=48)
    image = frames(1)[0]
    decoded = codec.decode(codec.encode(image), None)
    assert decoded.image.shape == image.shape and decoded.image.dtype == np.uint8
