"""Image codecs: round trips, quality knobs, rate control to a bandwidth ratio, bad config."""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from tocd_bench_plugins.codecs.bpg import BpgCodec, BpgConfig, heif_to_stream, stream_to_heif
from tocd_bench_plugins.codecs.jpeg import JpegCodec, JpegConfig
from tocd_bench_plugins.codecs.jpeg2000 import Jpeg2000Codec, Jpeg2000Config

from tocd_bench.contract import Action, registry


def STUB_LINK(n_bytes: int) -> int:  # noqa: N802 - a constant-like stand-in for the link
    """The paper's link: 2048-bit blocks, rate 1/3, 64-QAM -> 1024 symbols per block."""
    return -(-8 * n_bytes // 2048) * 1024

PAPER_RATIO = {"jpeg": 0.232, "jpeg2000": 0.251, "bpg": 0.183}
NO_BPG = {"bpgenc": "/nonexistent/bpgenc", "bpgdec": "/nonexistent/bpgdec"}


def make(name: str, **kw):
    if name == "bpg":
        kw = {**NO_BPG, "backend": "pillow_heif", **kw}
    cls, cfg = {"jpeg": (JpegCodec, JpegConfig), "jpeg2000": (Jpeg2000Codec, Jpeg2000Config),
                "bpg": (BpgCodec, BpgConfig)}[name]
    return cls(cfg(name=name, **kw))


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    """Two consecutive-ish camera frames at the default 96x256."""
    registry.discover()
    world = registry.create("world", "pymunk_town")
    town = world.towns("test")[0]
    obs, _ = world.reset(1, {"town": town, "route": world.routes(town)[0],
                             "weather": world.weathers()[0]})
    out = []
    for _ in range(2):
        for _ in range(5):
            obs, *_ = world.step(Action(throttle=0.7))
        out.append(obs.image)
    return out


@pytest.mark.parametrize("name", ["jpeg", "jpeg2000", "bpg"])
def test_round_trip(name: str, frames) -> None:
    codec = make(name)
    payload = codec.encode(frames[0])
    assert isinstance(payload.data, bytes) and payload.meta["shape"] == frames[0].shape
    out = codec.decode(payload, None)
    assert out.ok and out.image.shape == frames[0].shape and out.image.dtype == np.uint8
    assert cv2.PSNR(out.image, frames[0]) > 27.0  # default qualities: visibly faithful


@pytest.mark.parametrize(("name", "low", "high"), [
    ("jpeg", {"quality": 20}, {"quality": 90}),
    ("jpeg2000", {"compression_ratio": 40.0}, {"compression_ratio": 10.0}),
    ("bpg", {"qp": 40}, {"qp": 25}),
])
def test_quality_knob_orders_rate_and_fidelity(name: str, low: dict, high: dict, frames) -> None:
    lo, hi = make(name, **low), make(name, **high)
    p_lo, p_hi = lo.encode(frames[0]), hi.encode(frames[0])
    assert len(p_lo.data) < len(p_hi.data)
    psnr = [cv2.PSNR(c.decode(p, None).image, frames[0]) for c, p in ((lo, p_lo), (hi, p_hi))]
    assert psnr[0] < psnr[1]


@pytest.mark.parametrize("name", ["jpeg", "jpeg2000", "bpg"])
def test_target_ratio_fits_with_the_best_quality(name: str, frames) -> None:
    codec = make(name, target_ratio=PAPER_RATIO[name])
    codec.bind_link(STUB_LINK)
    calls = []
    encode_k = codec.encode_at
    codec.encode_at = lambda img, k: calls.append(k) or encode_k(img, k)
    for frame in frames:
        calls.clear()
        payload = codec.encode(frame)
        n_x = frame.size
        assert payload.meta["ratio"] == STUB_LINK(len(payload.data)) / n_x
        assert payload.meta["ratio"] <= PAPER_RATIO[name]
        k = codec._last_k
        assert payload.meta["quality"] == codec.quality_of(k)
        if k < codec.k_max:  # one step better no longer fits
            assert STUB_LINK(len(encode_k(frame, k + 1))) / n_x > PAPER_RATIO[name]
        assert codec.decode(payload, None).ok
    assert len(calls) <= 4  # the second frame starts from the first one's choice


@pytest.mark.parametrize(("name", "floor_at"), [
    ("jpeg", "at quality 1"), ("jpeg2000", "at compression_ratio 1000"), ("bpg", "at qp 51"),
])
def test_unreachable_target_names_the_minimum(name: str, floor_at: str, frames) -> None:
    codec = make(name, target_ratio=0.001)
    codec.bind_link(STUB_LINK)
    with pytest.raises(ValueError, match=rf"codec.target_ratio=0.001 is below what {name} can "
                                         rf"reach for this image \(minimum ~0\.\d+ {floor_at}\)"):
        codec.encode(frames[0])


@pytest.mark.parametrize(("name", "kw", "message"), [
    ("jpeg", {"quality": 0}, "codec.quality must be in 1..100, got 0"),
    ("jpeg", {"quality": 101}, "codec.quality must be in 1..100, got 101"),
    ("jpeg", {"target_ratio": 0.0}, "codec.target_ratio must be a finite number > 0"),
    ("jpeg", {"target_ratio": float("inf")}, "codec.target_ratio must be a finite number > 0"),
    ("bpg", {"target_ratio": float("nan")}, "codec.target_ratio must be a finite number > 0"),
    ("jpeg2000", {"compression_ratio": 0.5}, "codec.compression_ratio must be in 1..1000"),
    ("jpeg2000", {"target_ratio": -1.0}, "codec.target_ratio must be a finite number > 0"),
    ("bpg", {"qp": 52}, "codec.qp must be in 0..51, got 52"),
    ("bpg", {"qp": -1}, "codec.qp must be in 0..51, got -1"),
    ("bpg", {"backend": "ffmpeg"}, "unknown codec.backend 'ffmpeg'; choose from auto, bpg"),
    ("bpg", {"preset": "quick"}, "unknown codec.preset 'quick'"),
    ("bpg", {"timeout_s": 0.0}, "codec.timeout_s must be > 0"),
])
def test_bad_config_is_one_line(name: str, kw: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message) as err:
        make(name, **kw)
    assert "\n" not in str(err.value)


def test_bpg_auto_falls_back_to_pillow_heif_and_says_so(frames) -> None:
    with pytest.warns(RuntimeWarning, match="bpgenc not found on PATH.*pillow-heif"):
        codec = BpgCodec(BpgConfig(name="bpg", **NO_BPG))
    assert codec.backend == "pillow_heif"
    assert codec.encode(frames[0]).meta["backend"] == "pillow_heif"


def test_bpg_backend_without_libbpg_is_one_line_error() -> None:
    with pytest.raises(ValueError, match="^/nonexistent/bpgenc not found on PATH; install libbpg "
                                         "or set codec.backend=pillow_heif$"):
        BpgCodec(BpgConfig(name="bpg", backend="bpg", **NO_BPG))
    with pytest.raises(ValueError, match="heif-enc-missing not found on PATH"):
        BpgCodec(BpgConfig(name="bpg", backend="heif_cli", heif_enc="heif-enc-missing"))


def _script(path: Path, body: str) -> str:
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(0o755)
    return str(path)


def test_bpg_binaries_are_bounded_by_the_timeout(tmp_path: Path, frames, monkeypatch) -> None:
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    # `sleep &` keeps a child holding the pipes: the kill must take the whole group
    hang = _script(tmp_path / "bpgenc", "sleep 10 & sleep 10")
    codec = BpgCodec(BpgConfig(name="bpg", backend="bpg", bpgenc=hang, bpgdec=hang,
                               timeout_s=0.3))
    started = time.perf_counter()
    with pytest.raises(RuntimeError, match=r"bpgenc timed out after 0.3 s \(codec.timeout_s\)"):
        codec.encode(frames[0])
    payload = make("jpeg").encode(frames[0])
    assert not codec.decode(payload, None).ok  # a stuck decoder loses the frame
    assert time.perf_counter() - started < 3.0
    assert not list(scratch.iterdir())  # temporary files removed, even after a timeout


def test_bpg_binary_failure_is_reported(tmp_path: Path, frames) -> None:
    broken = _script(tmp_path / "bpgenc", "echo 'bpgenc: unsupported option' >&2; exit 1")
    codec = BpgCodec(BpgConfig(name="bpg", backend="bpg", bpgenc=broken, bpgdec=broken))
    with pytest.raises(RuntimeError, match="bpgenc failed: bpgenc: unsupported option"):
        codec.encode(frames[0])


def test_heif_container_is_stripped_and_rebuilt_bit_exact(frames) -> None:
    import io

    import pillow_heif

    image = frames[0]
    for qp in (10, 45):
        out = io.BytesIO()
        pillow_heif.encode("RGB", (image.shape[1], image.shape[0]), image.tobytes(), out,
                           enc_params={"x265:qp": str(qp), "chroma": "420"})
        heif = out.getvalue()
        stream = heif_to_stream(heif)
        assert len(heif) - len(stream) > 250  # the container the link no longer carries
        assert stream_to_heif(stream, image.shape) == heif


def test_decoders_reject_wrong_shape_and_empty(frames) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in ("jpeg", "jpeg2000", "bpg"):
            codec = make(name)
            payload = codec.encode(frames[0])
            payload.meta["shape"] = (48, 256, 3)
            assert not codec.decode(payload, None).ok
            payload.data = b""
            assert not codec.decode(payload, None).ok


def test_a_damaged_jpeg_decodes_marked_damaged_and_libjpeg_says_nothing(frames, capfd) -> None:
    """libjpeg writes "Corrupt JPEG data: ..." to file descriptor 2 for a damaged stream it
    still decodes: that goes to no terminal, and the frame says it is damaged."""
    codec = make("jpeg")
    clean = codec.encode(frames[0])
    assert not codec.decode(clean, None).damaged
    rng = np.random.default_rng(0)
    outcomes = []
    for _ in range(50):
        data = bytearray(clean.data)
        for at in rng.integers(200, len(data), 3):
            data[at] ^= int(rng.integers(1, 256))
        decoded = codec.decode(type(clean)(data=bytes(data), meta=clean.meta), None)
        outcomes.append((decoded.ok, decoded.damaged))
    assert (True, True) in outcomes  # decoded, from a stream libjpeg found corrupt
    assert (False, True) not in outcomes  # a failed frame is failed, not damaged
    assert capfd.readouterr().err == ""
