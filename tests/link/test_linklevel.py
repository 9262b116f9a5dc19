"""`tocd-bench link`: image metrics, the link-level job, its records, sweeps and figure."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error
from fixtures.sandbox import FIXTURES

from tocd_bench.cli import main
from tocd_bench.jobs.linklevel import PSNR_CAP, psnr, ssim

# two weathers x two frames of one town: about a second of driving, cached per process
SMALL = ["frames.towns=[test_town05]", "frames.weathers=[ClearNoon,HardRainNight]",
         "frames.per_weather=2", "frames.every=5", "progress=false"]
SLOT = f"plugins.paths=[{FIXTURES / 'slot_plugins'}]"


def records(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.rglob("record.json"))]


def naive_ssim(x: np.ndarray, y: np.ndarray) -> float:
    """Wang et al. (2004) written out: Gaussian-weighted statistics at every valid window."""
    g = np.exp(-((np.arange(11) - 5) ** 2) / (2 * 1.5**2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    scores = []
    for ch in range(x.shape[2]):
        a, b = x[..., ch].astype(np.float64), y[..., ch].astype(np.float64)
        for i in range(a.shape[0] - 10):
            for j in range(a.shape[1] - 10):
                pa, pb = a[i:i + 11, j:j + 11], b[i:i + 11, j:j + 11]
                ma, mb = (w * pa).sum(), (w * pb).sum()
                va, vb = (w * (pa - ma) ** 2).sum(), (w * (pb - mb) ** 2).sum()
                cab = (w * (pa - ma) * (pb - mb)).sum()
                scores.append(((2 * ma * mb + c1) * (2 * cab + c2))
                              / ((ma**2 + mb**2 + c1) * (va + vb + c2)))
    return float(np.mean(scores))


def test_psnr_and_ssim_follow_their_definitions() -> None:
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (20, 26, 3), dtype=np.uint8)
    y = np.clip(x.astype(int) + rng.integers(-30, 31, x.shape), 0, 255).astype(np.uint8)
    assert psnr(x, x) == PSNR_CAP and ssim(x, x) == pytest.approx(1.0)
    mse = np.mean((x.astype(float) - y) ** 2)
    assert psnr(x, y) == pytest.approx(10 * math.log10(255**2 / mse))
    assert ssim(x, y) == pytest.approx(naive_ssim(x, y), abs=1e-9)
    assert ssim(x, y) == pytest.approx(ssim(y, x))
    worse = np.clip(x.astype(int) + rng.integers(-90, 91, x.shape), 0, 255).astype(np.uint8)
    assert ssim(x, worse) < ssim(x, y) < 1


def test_ideal_channel_jpeg_job_measures_quality_and_the_codec_ratio(tmp_path) -> None:
    from omegaconf import OmegaConf

    from tocd_bench.config.schema import FramesConfig
    from tocd_bench.contract import registry
    from tocd_bench.jobs.linklevel import render_frames
    from tocd_bench.link import DigitalLink, LinkConfig

    assert main(["link", *SMALL, "codec=jpeg", "codec.quality=60", "channel=ideal",
                 f"hydra.run.dir={tmp_path}"]) == 0
    (rec,) = records(tmp_path)
    assert rec["kind"] == "link" and rec["status"] == "ok"
    assert [e["weather"] for e in rec["episodes"]] == ["ClearNoon", "HardRainNight"]
    for e in rec["episodes"]:
        assert e["frames"] == 2
        assert 20 < e["psnr"] < PSNR_CAP and 0.5 < e["ssim"] < 1
        assert e["frame_failure_rate"] == 0 and e["block_error_rate"] == 0
    # the recorded ratio is what the codec reports for the same frames on the same link
    registry.discover()
    world = registry.create("world", OmegaConf.create({"name": "pymunk_town"}))
    agent = registry.create("agent", OmegaConf.create({"name": "expert"}))
    codec = registry.create("codec", OmegaConf.create({"name": "jpeg", "quality": 60}))
    codec.bind_link(DigitalLink(LinkConfig(mode="error_free")).symbols_for)
    fc = FramesConfig(towns=["test_town05"], weathers=["ClearNoon", "HardRainNight"],
                      per_weather=2, every=5)
    segments = render_frames(world, agent, {"world": "w", "agent": "a"}, fc)
    meta = [codec.encode(img).meta["ratio"] for s in segments for img in s.images]
    series = np.load(tmp_path / rec["frames_file"])
    assert np.concatenate([series["0/ratio"], series["1/ratio"]]) == pytest.approx(meta)
    assert rec["summary"]["ratio_mean"] == pytest.approx(np.mean(meta))


def test_low_snr_awgn_with_the_abstraction_loses_frames(tmp_path) -> None:
    assert main(["link", *SMALL, "channel=awgn", "channel.snr_db=2", "link.mode=abstraction",
                 "loop.failure_policy=grey", f"hydra.run.dir={tmp_path}"]) == 0
    (rec,) = records(tmp_path)
    s = rec["summary"]
    assert s["frame_failure_rate_mean"] > 0 and s["block_error_rate_mean"] > 0.5
    assert s["counts"]["lost_frames"] > 0
    assert s["psnr_mean"] < 20  # lost frames count as the grey frame


def test_records_of_both_kinds_tabulate_side_by_side(tmp_path, capsys) -> None:
    assert main(["link", *SMALL, "channel=ideal", f"hydra.run.dir={tmp_path / 'link'}"]) == 0
    assert main(["run", SLOT, "world=slot_line", "agent=slot_echo", "progress=false",
                 f"hydra.run.dir={tmp_path / 'drive'}"]) == 0
    capsys.readouterr()
    assert main(["table", str(tmp_path), "--format", "markdown"]) == 0
    out = capsys.readouterr().out
    assert "PSNR [dB]" in out and "SSIM" in out and "DS" in out
    assert main(["table", str(tmp_path / "link"), "--format", "json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["kind"] == "link" and row["psnr_mean"] > 20 and row["counts"]["frames"] == 4


def test_snr_sweep_ranks_and_writes_the_figure(tmp_path, capsys) -> None:
    code = main(["link", "-m", *SMALL, "channel=awgn", "channel.snr_db=4,12",
                 "--format", "json", f"hydra.sweep.dir={tmp_path}"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["channel.snr_db"] for r in rows] == [12, 4]  # ranked by PSNR
    assert rows[0]["psnr_mean"] > rows[1]["psnr_mean"]
    png = tmp_path / "link.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(tmp_path), "--out", str(tmp_path / "again.png")]) == 0
    assert (tmp_path / "again.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["frames.per_weathr=2"], "per_weathr"),
        (["channel=awgn", "channel.snr_db=abc"], "channel.snr_db"),
        (["frames.towns=[nowhere]"], "unknown town 'nowhere'; choose from"),
        (["loop.failure_policy=bogus"], "unknown loop.failure_policy 'bogus'"),
        (["frames.per_weather=0"], "frames.per_weather"),
        (["codec=jpg"], "unknown codec 'jpg'"),
    ],
)
def test_bad_input_gives_one_line_error(tmp_path, capsys, overrides, message) -> None:
    err = one_line_error(capsys, ["link", *SMALL, *overrides, f"hydra.run.dir={tmp_path}"])
    assert message in err
