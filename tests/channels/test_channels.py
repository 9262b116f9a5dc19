"""Physics and statistics of the channel plugins (STYLE.md #10): noise, fading, ZF, SER."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy import integrate, special
from tocd_bench_plugins.channels.awgn import AwgnChannel, AwgnConfig
from tocd_bench_plugins.channels.ofdm import OfdmChannel, OfdmConfig

from tocd_bench.contract import registry

registry.discover()

M_SIDE = 8  # 64-QAM: 8 levels per axis
QAM_SCALE = math.sqrt(2 * (M_SIDE**2 - 1) / 3)  # sqrt(42): unit average power


def qam64(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``[n, 2]`` level indices and their ``[n]`` complex64 64-QAM symbols of unit power."""
    idx = rng.integers(0, M_SIDE, size=(n, 2))
    levels = 2 * idx - (M_SIDE - 1)
    return idx, ((levels[:, 0] + 1j * levels[:, 1]) / QAM_SCALE).astype(np.complex64)


def slice_errors(y: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``[n]`` bool symbol errors of a nearest-point slicer (SER needs no bit labels)."""
    parts = np.stack([y.real, y.imag], axis=1) * QAM_SCALE
    est = np.clip(np.rint((parts + (M_SIDE - 1)) / 2), 0, M_SIDE - 1)
    return (est != idx).any(axis=1)


def ser_awgn(esn0: np.ndarray | float) -> np.ndarray | float:
    """Exact SER of square 64-QAM over AWGN at linear Es/N0 ``esn0``."""
    q = 0.5 * special.erfc(np.sqrt(3 * esn0 / (M_SIDE**2 - 1)) / math.sqrt(2))
    p = 2 * (1 - 1 / M_SIDE) * q
    return 1 - (1 - p) ** 2


def ser_rayleigh(esn0: float) -> float:
    """SER of 64-QAM with ZF over Rayleigh fading: AWGN SER averaged over |h|^2 ~ Exp(1)."""
    val, _ = integrate.quad(lambda x: ser_awgn(esn0 * x) * math.exp(-x), 0, np.inf, limit=200)
    return val


def ofdm(**kw) -> OfdmChannel:
    ch = OfdmChannel(OfdmConfig(name="ofdm", **kw))
    ch.seed(np.random.default_rng(7))
    return ch


def gaussian(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ((rng.normal(size=n) + 1j * rng.normal(size=n)) / math.sqrt(2)).astype(np.complex64)


# ------------------------------------------------------------------------------ awgn


def test_awgn_noise_variance_at_large_batch() -> None:
    ch = AwgnChannel(AwgnConfig(name="awgn", snr_db=10.0))
    ch.seed(np.random.default_rng(0))
    z = gaussian(200_000)
    out = ch.transmit(z)
    noise = out.symbols - z
    assert out.symbols.dtype == np.complex64 and out.noise_var.dtype == np.float32
    assert np.all(out.csi == 1) and np.allclose(out.noise_var, 0.1)
    # 2e5 samples: relative standard error of the variance ~0.3 %.
    assert np.var(noise) == pytest.approx(0.1, rel=0.02)
    assert np.var(noise.real) == pytest.approx(0.05, rel=0.02)
    assert np.var(noise.imag) == pytest.approx(0.05, rel=0.02)
    assert abs(np.mean(noise)) < 0.005


@pytest.mark.parametrize("snr_db", [16.0, 20.0, 24.0])
def test_awgn_64qam_ser_matches_closed_form(snr_db: float) -> None:
    ch = AwgnChannel(AwgnConfig(name="awgn", snr_db=snr_db))
    ch.seed(np.random.default_rng(int(snr_db)))
    n = 200_000
    idx, z = qam64(np.random.default_rng(1), n)
    ser = slice_errors(ch.transmit(z).symbols, idx).mean()
    ref = ser_awgn(10 ** (snr_db / 10))
    assert abs(ser - ref) < 5 * math.sqrt(ref * (1 - ref) / n) + 1e-5, (ser, ref)


def test_seeding_reproduces_and_frames_differ() -> None:
    for name in ("awgn", "ofdm"):
        ch = registry.create("channel", name)
        z = gaussian(50)
        ch.seed(np.random.default_rng(3))
        a, b = ch.transmit(z), ch.transmit(z)
        ch.seed(np.random.default_rng(3))
        assert np.array_equal(ch.transmit(z).symbols, a.symbols)
        assert not np.array_equal(a.symbols, b.symbols)


# ------------------------------------------------------------------------------ ofdm


def frame_taps(ch: OfdmChannel, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """``[frames, n_sub]`` subcarrier gains (from csi) and the taps behind them (IDFT)."""
    n_sub = ch.cfg.n_sub
    h = np.stack([ch.transmit(np.zeros(n_sub, np.complex64)).csi for _ in range(frames)])
    return h, np.fft.ifft(h, axis=1)


def test_ofdm_tap_power_profile_is_normalised_exponential() -> None:
    ch = ofdm()
    expected = np.exp(-np.arange(8) / 4.0)
    expected /= expected.sum()
    assert np.allclose(ch.tap_power, expected)
    frames = 4000
    h, taps = frame_taps(ch, frames)
    # n_path = 8 <= n_sub = 12: the taps come back exactly, nothing beyond tap 7.
    assert np.abs(taps[:, 8:]).max() < 1e-5
    power = np.mean(np.abs(taps[:, :8]) ** 2, axis=0)
    # |h_i|^2 ~ Exp(sigma_i^2): relative standard error 1/sqrt(frames) ~ 1.6 %.
    assert np.allclose(power, expected, rtol=0.08)
    assert power.sum() == pytest.approx(1.0, rel=0.03)


def test_ofdm_subcarrier_gain_is_rayleigh() -> None:
    h, _ = frame_taps(ofdm(), 4000)
    g = np.abs(h.ravel()) ** 2
    assert g.mean() == pytest.approx(1.0, rel=0.03)
    for x in (0.1, 0.5, 1.0, 2.0):  # |h|^2 ~ Exp(1)
        assert np.mean(g < x) == pytest.approx(1 - math.exp(-x), abs=0.015)
    # same gain on a subcarrier for every OFDM symbol of a frame, symbol-major grid
    out = ofdm().transmit(gaussian(12 * 5 + 7))
    assert out.csi.shape == (67,)
    assert np.array_equal(out.csi.reshape(-1)[:60].reshape(5, 12), np.tile(out.csi[:12], (5, 1)))
    assert np.array_equal(out.csi[60:], out.csi[:7])


@pytest.mark.parametrize("model", ["frequency", "time"])
def test_ofdm_zf_noise_var(model: str) -> None:
    ch = ofdm(snr_db=10.0, model=model, cp=7)
    z = gaussian(1200)
    err, nv = [], []
    for _ in range(300):
        out = ch.transmit(z)
        assert np.allclose(out.noise_var, 0.1 / np.abs(out.csi) ** 2, rtol=1e-5)
        err.append(out.symbols - z)
        nv.append(out.noise_var)
    # ZF noise normalised by its reported variance is unit-variance complex Gaussian.
    white = np.concatenate(err) / np.sqrt(np.concatenate(nv))
    assert np.mean(np.abs(white) ** 2) == pytest.approx(1.0, rel=0.02)


@pytest.mark.parametrize(
    ("snr_db", "n_path", "cp", "n_sub"),
    [(200.0, 8, 7, 12), (200.0, 8, 10, 12), (25.0, 8, 7, 12), (25.0, 3, 2, 16), (25.0, 5, 6, 4)],
)
def test_ofdm_time_model_matches_frequency_model_with_enough_cp(
    snr_db: float, n_path: int, cp: int, n_sub: int
) -> None:
    z = gaussian(1000)
    a = ofdm(snr_db=snr_db, n_path=n_path, cp=cp, n_sub=n_sub, model="frequency")
    b = ofdm(snr_db=snr_db, n_path=n_path, cp=cp, n_sub=n_sub, model="time")
    for _ in range(20):
        fa, fb = a.transmit(z), b.transmit(z)
        assert np.array_equal(fa.csi, fb.csi) and np.array_equal(fa.noise_var, fb.noise_var)
        # compare before ZF: a deep fade would magnify float rounding after it
        assert np.abs((fa.symbols - fb.symbols) * fa.csi).max() < 1e-5
        if snr_db > 100:
            assert np.abs((fb.symbols - z) * fb.csi).max() < 1e-5


def test_ofdm_short_cp_gives_isi_in_the_time_model() -> None:
    with pytest.warns(RuntimeWarning, match="ISI"):
        short = ofdm(snr_db=200.0, model="time", cp=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ofdm(snr_db=200.0, model="time", cp=7)
        ofdm(snr_db=200.0, model="frequency", cp=3)
    n_sub, cp, n_sym = 12, 3, 100
    z = gaussian(n_sub * n_sym)
    frames = 400
    mse, reported = np.empty(frames), np.empty(frames)
    for i in range(frames):
        out = short.transmit(z)
        mse[i] = np.mean(np.abs((out.symbols - z) * out.csi) ** 2)  # pre-ZF error power
        reported[i] = np.mean(out.noise_var * np.abs(out.csi) ** 2)  # the receiver's P_I
    # Sample m of a symbol misses taps i > cp + m of its own cyclic extension and gets the
    # previous symbol's instead: 2 sigma_i^2 each (1 for the frame's first symbol).
    power = ofdm().tap_power
    missing = sum(power[cp + m + 1 :].sum() for m in range(n_sub)) / n_sub
    expected = missing * (2 * (n_sym - 1) + 1) / n_sym
    assert mse.mean() == pytest.approx(expected, rel=0.1)
    # the receiver counts it: its SINR matches the error it sees, frame by frame
    assert reported.mean() == pytest.approx(2 * missing, rel=0.1)
    assert np.corrcoef(reported, mse)[0, 1] > 0.5


@pytest.mark.parametrize("snr_db", [15.0, 25.0])
def test_ofdm_64qam_ser_matches_rayleigh_average(snr_db: float) -> None:
    ch = ofdm(snr_db=snr_db)
    frames, per_frame = 2000, 240
    rng = np.random.default_rng(11)
    sers = np.empty(frames)
    for i in range(frames):
        idx, z = qam64(rng, per_frame)
        sers[i] = slice_errors(ch.transmit(z).symbols, idx).mean()
    ref = ser_rayleigh(10 ** (snr_db / 10))
    # frames are independent; symbols within one share its fading, hence the per-frame s.e.
    assert abs(sers.mean() - ref) < 5 * sers.std() / math.sqrt(frames), (sers.mean(), ref)


# ------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    ("kind", "override", "key"),
    [
        ("awgn", {"snr_db": float("nan")}, "snr_db"),
        ("awgn", {"snr_db": float("inf")}, "snr_db"),
        ("ofdm", {"snr_db": float("-inf")}, "snr_db"),
        ("ofdm", {"snr_db": 1e6}, "snr_db"),
        ("ofdm", {"n_sub": 0}, "n_sub"),
        ("ofdm", {"n_path": 0}, "n_path"),
        ("ofdm", {"cp": -1}, "cp"),
        ("ofdm", {"gamma": 0.0}, "gamma"),
        ("ofdm", {"gamma": float("nan")}, "gamma"),
        ("ofdm", {"model": "tdl"}, "model"),
    ],
)
def test_bad_config_raises_one_line(kind: str, override: dict, key: str) -> None:
    cfg = OmegaConf.create({"name": kind, **override})  # as Hydra would hand it over
    with pytest.raises(ValueError, match=rf"^channel\.{key} must") as info:
        registry.create("channel", cfg)
    assert "\n" not in str(info.value)


def test_nan_from_the_command_line_is_rejected() -> None:
    # OmegaConf turns the string "nan" into a float for a float field: it passes Hydra.
    cfg = OmegaConf.merge(OmegaConf.structured(OfdmConfig), {"name": "ofdm", "snr_db": "nan"})
    with pytest.raises(ValueError, match="channel.snr_db must be a finite number"):
        registry.create("channel", cfg)


@pytest.mark.parametrize("name", ["awgn", "ofdm"])
def test_at_snr_is_the_same_channel_at_another_snr(name: str) -> None:
    """What a trainer over an SNR range draws (Channel.at_snr): every setting but the SNR
    kept, the noise of the new SNR."""
    from tocd_bench.contract import registry

    channel = registry.create("channel", name)
    other = channel.at_snr(3.0)
    assert type(other) is type(channel) and other is not channel
    assert other.cfg == type(channel.cfg)(**{**vars(channel.cfg), "snr_db": 3.0})
    assert other.no == pytest.approx(10 ** -0.3) and channel.no != other.no


def test_a_channel_without_an_snr_has_none_to_set() -> None:
    from tocd_bench.contract import registry

    assert registry.create("channel", "ideal").at_snr(3.0) is None
