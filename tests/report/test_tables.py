"""Ranked tables: grouping by varying keys, ranking, failed jobs, every output format, the CLI."""

from __future__ import annotations

import csv
import io
import json

import pytest

from tocd_bench.cli import main
from tocd_bench.report.results import make_record, mean_ci95, write_record
from tocd_bench.report.tables import build_rows, render_table, varying_keys


def record(codec: str, quality: int | None, scores: list[float], status: str = "ok", **cfg):
    codec_cfg = {"name": codec, **({"quality": quality} if quality is not None else {})}
    config = {
        "world": {"name": "pymunk_town", "camera": {"width": 256}},
        "codec": codec_cfg,
        "channel": {"name": "ideal"},
        "agent": {"name": "expert"},
        "eval": {"repetitions": 3, "seed": 0},
        "plugins": {"paths": [f"/tmp/{len(scores)}"]},
        "progress": bool(len(scores) % 2),
        **cfg,
    }
    episodes = [
        {
            "driving_score": ds,
            "route_completion": 100.0,
            "infraction_penalty": ds / 100.0,
            "infractions": {"collision_vehicle": int(ds < 100)},
        }
        for ds in scores
    ]
    choices = {"world": "pymunk_town", "codec": codec, "channel": "ideal", "agent": "expert"}
    rec = make_record(
        status=status,
        error="boom" if status == "failed" else None,
        config=config,
        choices=choices,
        episodes=episodes if status == "ok" else [],
        git="x",
    )
    return rec


@pytest.fixture
def records():
    return [
        record("jpeg", 30, [60.0, 70.0]),
        record("raw", None, [100.0, 100.0, 90.0]),
        record("jpeg", 90, [90.0, 80.0]),
        record("jpeg", 90, [85.0]),  # same configuration as the one above
        record("jpeg", 30, [], status="failed"),
        record("bpg", 20, [], status="failed"),
    ]


def test_varying_keys_ignore_paths_progress_and_plugin_names(records):
    assert varying_keys(records) == ["codec", "codec.quality"]


def test_a_key_set_to_an_empty_mapping_stays_a_column():
    runs = [
        record("raw", None, [s], eval={"seed": 0, "driver": d})
        for s, d in ((90.0, {}), (80.0, {"name": "tgcp"}))
    ]
    keys, rows = build_rows(runs)
    assert keys == ["eval.driver", "eval.driver.name"]
    assert [(r["eval.driver"], r["eval.driver.name"]) for r in rows] == [
        ("{}", None),
        (None, "tgcp"),
    ]


def test_rows_are_ranked_by_mean_driving_score(records):
    keys, rows = build_rows(records)
    assert keys == ["codec", "codec.quality"]
    assert [(r["codec"], r["codec.quality"]) for r in rows] == [
        ("raw", None),
        ("jpeg", 90),
        ("jpeg", 30),
        ("bpg", 20),
    ]
    assert [r["rank"] for r in rows] == [1, 2, 3, 4]
    raw, jpeg90, jpeg30, bpg = rows
    assert raw["driving_score_mean"] == pytest.approx(290.0 / 3)
    assert jpeg90["episodes"] == 3 and jpeg90["jobs"] == 2  # two records merged
    assert jpeg90["driving_score_mean"] == pytest.approx(85.0)
    assert jpeg90["infractions"]["collision_vehicle"] == 3
    assert jpeg30["failed"] == 1 and jpeg30["episodes"] == 2  # the failed job counted
    assert bpg["failed"] == 1 and bpg["episodes"] == 0 and bpg["driving_score_mean"] is None


def test_by_picks_the_grouping_and_sort_the_order(records):
    keys, rows = build_rows(records, by=["codec"])
    assert keys == ["codec"] and [r["codec"] for r in rows] == ["raw", "jpeg", "bpg"]
    jpeg = rows[1]
    assert jpeg["episodes"] == 5 and jpeg["failed"] == 1 and jpeg["jobs"] == 4
    _, by_quality = build_rows(records, sort="codec.quality")
    assert [r["codec.quality"] for r in by_quality] == [20, 30, 90, None]
    with pytest.raises(ValueError, match="unknown --by key 'codec.qualty'"):
        build_rows(records, by=["codec.qualty"])
    with pytest.raises(ValueError, match="unknown --sort key 'speed'"):
        build_rows(records, sort="speed")


def test_sort_takes_the_header_a_table_shows(records):
    """``--sort ds`` (the DS column) orders as the default and as ``driving_score``."""
    default = [r["codec"] for r in build_rows(records)[1]]
    assert [r["codec"] for r in build_rows(records, sort="ds")[1]] == default
    assert [r["codec"] for r in build_rows(records, sort="DS")[1]] == default
    assert [r["codec"] for r in build_rows(records, sort="driving_score")[1]] == default


def test_under_five_episodes_print_no_interval(records):
    """One episode has no spread, and a t-interval from 2..4 bounded scores is wider than
    the scale (55.8 ± 561.8): such rows print ``± n/a`` with a note saying why, and their
    intervals are null in machine formats."""
    few = [record("jpeg", 90, [85.0]), record("jpeg", 80, [0.0, 100.0, 67.4])]
    many = record("jpeg", 70, [60.0, 70.0, 65.0, 62.0, 68.0])
    text = render_table([*few, many], fmt="markdown")
    assert "85.0 ± n/a" in text and "55.8 ± n/a" in text
    _, half = mean_ci95([60.0, 70.0, 65.0, 62.0, 68.0])
    assert f"65.0 ± {half:.1f}" in text
    assert text.endswith("± n/a: under 5 episodes, too few for a 95 % interval")
    cis = {r["codec.quality"]: r["driving_score_ci95"]
           for r in json.loads(render_table([*few, many], fmt="json"))}
    assert cis[90] is None and cis[80] is None and cis[70] == pytest.approx(half)
    assert "under 5 episodes" not in render_table([many], fmt="markdown")
    assert "under 5 episodes" in render_table([*few, many], fmt="rich")


def test_json_rows_carry_the_required_keys(records):
    rows = json.loads(render_table(records, fmt="json"))
    assert len(rows) == 4
    for row in rows:
        for key in (
            "rank",
            "driving_score_mean",
            "driving_score_ci95",
            "route_completion_mean",
            "infraction_penalty_mean",
            "episodes",
            "failed",
            "codec",
            "codec.quality",
        ):
            assert key in row
    assert rows[0]["driving_score_ci95"] is None  # 3 episodes: too few for an interval
    (many,) = json.loads(render_table([record("raw", None, [100.0, 90.0, 95.0, 80.0, 99.0])],
                                      fmt="json"))
    assert many["driving_score_ci95"] > 0


def test_csv_parses_with_one_row_per_configuration(records):
    rows = list(csv.DictReader(io.StringIO(render_table(records, fmt="csv"))))
    assert [r["rank"] for r in rows] == ["1", "2", "3", "4"]
    assert float(rows[1]["driving_score_mean"]) == pytest.approx(85.0)
    assert rows[3]["driving_score_mean"] == "" and rows[3]["failed"] == "1"
    assert rows[0]["collision_vehicle"] == "1" and rows[0]["red_light"] == "0"


def test_markdown_has_a_header(records):
    lines = render_table(records, fmt="markdown").splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:4] == ["#", "codec", "codec.quality", "DS"]
    assert "failed" in header and "veh" in header and "red" not in header  # all-zero column
    assert set(lines[1]) <= set("|-: ")
    assert len(lines) == 2 + 4 + 2  # and the note on the rows of under 5 episodes
    assert "96.7 ± n/a" in lines[2]


def test_latex_escapes_and_rich_renders(records):
    latex = render_table(records, fmt="latex")
    assert latex.startswith(r"\begin{tabular}") and latex.endswith(r"\end{tabular}")
    assert r"codec.quality" in latex and r"$\pm$" in latex
    text = render_table(records, fmt="rich", width=200)
    assert "DS" in text and "raw" in text and "ranked by DS" in text


def test_unknown_format_is_refused(records):
    with pytest.raises(ValueError, match="unknown table format 'html'"):
        render_table(records, fmt="html")


def test_cli_table_reads_folders(tmp_path, records, capsys, monkeypatch):
    for i, rec in enumerate(records):
        write_record(tmp_path / "multirun" / str(i), rec)
    assert main(["table", str(tmp_path / "multirun"), "--format", "json", "--by", "codec"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["codec"] for r in rows] == ["raw", "jpeg", "bpg"]
    monkeypatch.chdir(tmp_path)  # default PATHS: ./outputs and ./multirun where they exist
    assert main(["table", "--format", "csv"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 1 + 4


def test_cli_table_names_the_jobs_that_did_not_finish(tmp_path, records, capsys):
    """A sweep cannot look complete when it is not: failed and interrupted records, and a
    stopped job's episode journal with no record, are counted under the table and listed,
    with their reason, by --show-failed."""
    root = tmp_path / "multirun"
    for i, rec in enumerate(records):  # two of them failed ("boom")
        write_record(root / str(i), rec)
    stopped = record("raw", None, [], status="interrupted")
    write_record(root / "stopped", {**stopped, "error": "interrupted (Ctrl-C)"})
    killed = root / "killed" / "partial"
    killed.mkdir(parents=True)
    for name in ("job.json", "00000.json", "00001.json"):
        (killed / name).write_text("{}")
    assert main(["table", str(root), "--format", "csv"]) == 0
    assert capsys.readouterr().err.strip() == ("4 job(s) did not finish (tocd-bench table "
                                               "--show-failed lists them)")
    assert main(["table", str(root), "--format", "csv", "--show-failed"]) == 0
    listed = capsys.readouterr().err.strip().splitlines()
    assert sorted(line.split(":")[0] for line in listed) == ["failed", "failed", "interrupted",
                                                              "partial"]
    assert f"partial: {root / 'killed'}: 2 episodes kept, no record" in "\n".join(listed)
    assert any(line.startswith(f"failed: {root / '4'}: boom") for line in listed)


def test_cli_table_errors_are_one_line(tmp_path, capsys, monkeypatch):
    assert main(["table", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: results path not found: {tmp_path / 'missing'}"
    monkeypatch.chdir(tmp_path)
    assert main(["table"]) == 2
    assert capsys.readouterr().err.strip().startswith("error: no results folder here")
    (tmp_path / "outputs").mkdir()
    assert main(["table"]) == 2
    assert "no result records under outputs" in capsys.readouterr().err
    (tmp_path / "outputs" / "record.json").write_text("{")
    assert main(["table"]) == 2
    err = capsys.readouterr().err
    assert "warning: skipped corrupt result record outputs/record.json" in err
    assert main(["table", "outputs", "--format", "html"]) == 2
