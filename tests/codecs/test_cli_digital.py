"""Digital baselines through `tocd-bench run`: the issue's command line and its bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import one_line_error

from tocd_bench.cli import main

SHORT = ["eval.towns=[test_town05]", "eval.routes=[0]", "eval.weathers=[ClearNoon]",
         "eval.repetitions=1", "progress=false", "loop.max_slots=600"]


def test_jpeg_over_ofdm_records_ratio_failures_and_timing(tmp_path) -> None:
    code = main(["run", *SHORT, "codec=jpeg", "codec.target_ratio=0.232", "channel=ofdm",
                 "channel.snr_db=10", f"hydra.run.dir={tmp_path}"])
    assert code == 0
    rec = json.loads((tmp_path / "record.json").read_text())
    (ep,) = rec["episodes"]
    link = ep["link"]
    assert 0.1 < link["bandwidth_ratio"] <= link["bandwidth_ratio_max"] + 1e-12
    assert link["bandwidth_ratio_max"] <= 0.232
    assert link["blocks"] > 0 and 0 < link["block_errors"] < link["blocks"]
    assert 0 < link["failed_frames"] < link["frames"]
    assert link["mean_staleness_slots"] > 0  # failed frames are held, so the edge lags
    assert ep["timing_ms_per_slot"]["encode"] > 0 and ep["timing_ms_per_slot"]["link"] > 0
    frames = np.load(tmp_path / rec["frames_file"])
    assert frames["0/bandwidth_ratio"].shape == (ep["slots"],)
    assert frames["0/quality"].min() >= 1 and frames["0/quality"].max() <= 100


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["codec=jpeg", "codec.quality=0"], "codec.quality must be in 1..100"),
        (["codec=bpg", "codec.qp=60"], "codec.qp"),
        (["codec=bpg", "codec.backend=nope"], "codec.backend"),
        (["codec=bpg", "codec.backend=bpg", "codec.bpgenc=/nonexistent/bpgenc"], "bpgenc"),
        (["codec=jpeg", "codec.target_ratio=0.001"], "below what jpeg can reach"),
        (["channel=awgn", "channel.snr_db=loud"], "channel.snr_db"),
        (["link.code_k=9000"], "link.code_k"),
        (["link.mode=perfect"], "link.mode"),
    ],
)
def test_bad_digital_input_gives_one_line_error(tmp_path, capsys, overrides, message) -> None:
    err = one_line_error(capsys, ["run", *SHORT, *overrides, f"hydra.run.dir={tmp_path}"])
    assert message in err


@pytest.mark.parametrize("command", ["run", "link"])
def test_an_infinite_target_ratio_exits_with_one_line_instead_of_hanging(command,
                                                                         tmp_path) -> None:
    """Rate control searched for the largest stream under an infinite budget for ever;
    both commands refuse it before any frame (a subprocess, so a hang fails the test)."""
    import subprocess
    import sys

    argv = [command, "codec=jpeg", "codec.target_ratio=inf", "progress=false",
            f"hydra.run.dir={tmp_path}"]
    proc = subprocess.run([sys.executable, "-c", "import sys; from tocd_bench.cli import main; "
                           f"sys.exit(main({argv!r}))"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "codec.target_ratio must be a finite number > 0" in err[0], err
