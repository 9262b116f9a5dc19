"""The paper's experiments as sweeps: their points, what is not available yet, and a
reproduction that writes its figures, tables and report and resumes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tocd_bench.cli import main
from tocd_bench.contract import registry
from tocd_bench.experiments.paper import available, delay_split, experiments
from tocd_bench.experiments.reproduce import sweep_dir


def test_the_paper_scale_has_every_point_of_the_four_figures() -> None:
    by_name = {e.name: e for e in experiments("paper")}
    assert list(by_name) == ["bandwidth", "snr", "selection", "delay"]
    snr = {s.label: s.values for s in by_name["snr"].series}
    assert snr["BPG"] == (0.0, 5.0, 10.0, 15.0, 20.0) and "DTCP-1" in snr
    assert "codec.target_ratio=0.183" in next(s for s in by_name["snr"].series
                                              if s.label == "BPG").fixed
    sel = by_name["selection"].series[0]
    assert sel.values == (168, 336, 504, 672, 840, 1008, 1024)
    delay = {s.label: s for s in by_name["delay"].series}
    assert sorted(delay) == ["BPG", "DTCP-1", "DTCP-1, delta_T=4", "DTCP-1, delta_T=6",
                             "DTCP-2", "DTCP-3", "DTCP-4", "DTCP-5"]
    assert "agent.delta_t=6" in delay["DTCP-1, delta_T=6"].fixed
    assert [sum(v.values()) for v in delay["BPG"].values] == list(range(0, 21, 2))
    ratios = {s.label: s.values for s in by_name["bandwidth"].series}
    assert max(ratios["JPEG"]) >= 0.4 and min(ratios["JPEG2000"]) < 0.05


def test_a_delay_is_split_over_the_two_ways_of_the_link() -> None:
    assert [delay_split(d) for d in (0, 1, 2, 7)] == [
        {"uplink": 0, "downlink": 0}, {"uplink": 1, "downlink": 0},
        {"uplink": 1, "downlink": 1}, {"uplink": 4, "downlink": 3}]


def test_series_of_missing_plugins_are_not_available() -> None:
    registry.discover()
    for e in experiments("quick"):
        for s in e.series:
            expected = all(n in registry.names(k) for k, n in s.needs)
            assert available(s, registry.names) == expected
    with pytest.raises(ValueError, match="unknown scale 'huge'; choose from quick, paper"):
        experiments("huge")


def test_reproduce_writes_figures_tables_and_a_report_and_resumes(sandbox, capsys,
                                                                 tmp_path) -> None:
    """The delay experiment at quick scale, cut to 3 slots an episode, where DTCP is not
    registered: the BPG curve runs as a sweep, the DTCP curves are listed as not available;
    run again, it drives nothing and writes the same report."""
    sandbox.plugins.pop(("agent", "dtcp"))
    out = tmp_path / "rep"
    argv = ["reproduce", "--scale", "quick", "--only", "delay", "--out", str(out),
            "loop.max_slots=3", "progress=false"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "delay / DTCP-1: not available (codec jscc_vib, agent dtcp not registered)" \
        in captured.err
    assert "[0/1 points, 0/8 episodes] delay / BPG: 1 points" in captured.err  # 8 sections
    assert "[1/1 points, 8/8 episodes] done in" in captured.err
    delay = next(e for e in experiments("quick") if e.name == "delay")
    bpg = next(s for s in delay.series if s.label == "BPG")
    records = sorted(sweep_dir(out, delay, bpg).rglob("record.json"))
    assert len(records) == len(bpg.values) == 1
    for name in ("figures/delay.png", "figures/delay.pdf", "tables/delay.md",
                 "tables/delay.csv", "REPORT.md"):
        assert (out / name).is_file(), name
    report = (out / "REPORT.md").read_text()
    assert "| DTCP-1 | | not available | |" in report
    assert "(δ = 7: `delay.uplink=4`, `delay.downlink=3`" in report
    assert [line.split("|")[2].strip() for line in report.splitlines()
            if line.startswith("| BPG |")] == ["20"]
    stamps = [p.stat().st_mtime_ns for p in records]
    assert main(argv) == 0
    assert [p.stat().st_mtime_ns for p in records] == stamps
    assert (out / "REPORT.md").read_text() == report


def test_an_experiment_with_nothing_available_has_no_figure(sandbox, tmp_path) -> None:
    sandbox.plugins.pop(("agent", "dtcp"))
    out = tmp_path / "rep"
    assert main(["reproduce", "--only", "selection", "--out", str(out)]) == 0
    report = (out / "REPORT.md").read_text()
    assert "(no figure: nothing measured)" in report and "figures/selection" not in report
    assert not (out / "figures").exists()


def test_the_dtcp_curves_run_through_their_presets(sandbox, tmp_path) -> None:
    out = tmp_path / "rep"
    assert main(["reproduce", "--only", "selection", "--out", str(out), "loop.max_slots=3",
                 "progress=false"]) == 0
    selection = next(e for e in experiments("quick") if e.name == "selection")
    records = sorted(sweep_dir(out, selection, selection.series[0]).rglob("record.json"))
    assert len(records) == 1
    first = json.loads(records[0].read_text())
    assert first["choices"]["agent"] == "dtcp" and first["choices"]["codec"] == "jscc_vib"
    assert "+preset=dtcp1" in first["overrides"]
    assert first["config"]["codec"]["selected"] == 504
    assert (out / "figures" / "selection.png").is_file()


def test_an_unknown_experiment_is_one_line(sandbox, capsys, tmp_path) -> None:
    assert main(["reproduce", "--only", "latency", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("error: unknown experiment 'latency'; choose from bandwidth, snr, "
                   "selection, delay")
    assert not Path(tmp_path / "runs").exists()


def test_a_record_belongs_to_a_curve_only_at_one_of_its_values() -> None:
    """Points are folders named by value: a grid that changes adds folders, and the curve
    reads only its current values."""
    by_name = {e.name: e for e in experiments("quick")}
    jpeg = next(s for s in by_name["bandwidth"].series if s.label == "JPEG")
    assert jpeg.sweep()[-1] == "hydra.sweep.subdir='codec.target_ratio=${codec.target_ratio}'"
    assert jpeg.measures({"codec": {"target_ratio": 0.1}})
    assert not jpeg.measures({"codec": {"target_ratio": 0.075}})
    bpg = next(s for s in by_name["delay"].series if s.label == "BPG")
    assert bpg.sweep()[-1] == ("hydra.sweep.subdir='uplink=${delay.uplink}_downlink="
                               "${delay.downlink}'")
    assert bpg.measures({"delay": {"uplink": 10, "downlink": 10, "encode": 0}})
    assert not bpg.measures({"delay": {"uplink": 10, "downlink": 9}})


def test_a_failed_point_is_in_the_report_and_the_exit_code(sandbox, capsys, tmp_path) -> None:
    sandbox.plugins.pop(("agent", "dtcp"))  # its curves take no codec.target_ratio
    out = tmp_path / "rep"
    argv = ["reproduce", "--only", "delay", "--out", str(out), "codec.target_ratio=0.001",
            "loop.max_slots=3", "eval.weathers=[ClearNoon]", "progress=false"]
    assert main(argv) == 1
    assert "1 point(s) failed" in capsys.readouterr().err
    report = (out / "REPORT.md").read_text()
    assert report.count("| BPG | | failed: codec plugin 'bpg' raised ValueError: "
                        "codec.target_ratio=0.001 is below what bpg can reach") == 1
