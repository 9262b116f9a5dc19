"""Result records: atomic writes, bulk reads with clear errors, and the summary statistics."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from fixtures.sandbox import REPO

from tocd_bench.report.results import (
    RECORD_NAME,
    SCHEMA,
    RecordError,
    ResultsNotFoundError,
    collect_versions,
    git_commit,
    make_record,
    mean_ci95,
    read_records,
    summarise,
    t975,
    write_record,
)


def episode(ds: float, rc: float = 100.0, **infractions: int) -> dict:
    return {
        "town": "TestTown01",
        "route": 0,
        "weather": "ClearNoon",
        "repetition": 0,
        "driving_score": ds,
        "route_completion": rc,
        "infraction_penalty": ds / rc,
        "infractions": infractions,
    }


def test_write_record_round_trips_and_leaves_no_temporary_file(tmp_path):
    record = make_record(config={"a": {"b": 1}}, episodes=[episode(80.0)], git="abc")
    record["extra"] = {"array": np.arange(3), "scalar": np.float32(0.5)}
    path = write_record(tmp_path / "job", record)
    assert path == tmp_path / "job" / RECORD_NAME
    assert [p.name for p in path.parent.iterdir()] == [RECORD_NAME]
    back = json.loads(path.read_text())
    assert back["schema"] == 1 and back["git_commit"] == "abc"
    assert back["extra"] == {"array": [0, 1, 2], "scalar": 0.5}
    assert back["summary"]["driving_score_mean"] == 80.0


def test_a_failed_write_keeps_the_old_record_and_no_temporary_file(tmp_path):
    write_record(tmp_path, {"schema": 1, "n": 1})
    with pytest.raises(TypeError):
        write_record(tmp_path, {"schema": 1, "n": object()})
    assert [p.name for p in tmp_path.iterdir()] == [RECORD_NAME]
    assert json.loads((tmp_path / RECORD_NAME).read_text()) == {"schema": 1, "n": 1}


def test_a_reader_never_sees_a_partial_record(tmp_path):
    big = {"schema": 1, "episodes": [episode(float(i)) for i in range(500)]}
    write_record(tmp_path, big)
    stop = threading.Event()

    def writer() -> None:
        i = 0
        while not stop.is_set():
            big["n"] = i
            write_record(tmp_path, big)
            i += 1

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        for _ in range(100):
            json.loads((tmp_path / RECORD_NAME).read_text())  # raises on a partial file
    finally:
        stop.set()
        thread.join()
    assert not [p for p in tmp_path.iterdir() if p.name != RECORD_NAME]


def test_read_records_finds_records_recursively(tmp_path):
    for sub in ("multirun/0", "multirun/1", "outputs/x/y"):
        write_record(tmp_path / sub, make_record(git="x"))
    (tmp_path / "multirun" / "notes.json").write_text("{}")
    records = read_records([tmp_path / "multirun", tmp_path / "outputs"])
    assert len(records) == 3
    assert all(r["_path"].endswith(RECORD_NAME) for r in records)
    # A record file named directly, or reached twice, is read once.
    assert len(read_records([tmp_path, tmp_path / "outputs/x/y" / RECORD_NAME])) == 3


def test_a_missing_path_is_one_clear_line(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(ResultsNotFoundError) as info:
        read_records([missing])
    assert isinstance(info.value, FileNotFoundError)
    assert str(info.value) == f"results path not found: {missing}"


def test_a_corrupt_record_names_its_file(tmp_path):
    write_record(tmp_path / "good", make_record(git="x"))
    bad = tmp_path / "bad" / RECORD_NAME
    bad.parent.mkdir()
    bad.write_text('{"schema": 1, "episodes": [')
    with pytest.raises(RecordError, match=f"corrupt result record {bad}") as info:
        read_records([tmp_path])
    assert "\n" not in str(info.value)
    skipped = []
    assert len(read_records([tmp_path], on_error=skipped.append)) == 1
    assert len(skipped) == 1 and str(bad) in str(skipped[0])


def test_a_record_from_a_newer_schema_is_refused(tmp_path):
    write_record(tmp_path, {"schema": 99})
    with pytest.raises(RecordError, match="schema 99"):
        read_records([tmp_path])


def test_ci95_matches_a_hand_computation():
    values = [80.0, 90.0, 100.0, 70.0]
    mean, ci = mean_ci95(values)
    # mean 85; sample sd sqrt(500 / 3); t(0.975, 3) = 3.182446
    assert mean == 85.0
    assert ci == pytest.approx(3.182446 * math.sqrt(500.0 / 3.0) / 2.0, rel=1e-6)
    assert mean_ci95([42.0]) == (42.0, 0.0)
    assert mean_ci95([]) == (None, None)


def test_t_quantiles():
    assert t975(1) == pytest.approx(12.7062, abs=1e-4)
    assert t975(10) == pytest.approx(2.2281, abs=1e-4)
    assert t975(31) == pytest.approx(2.0395, abs=1e-4)
    assert t975(120) == pytest.approx(1.9799, abs=1e-4)
    assert 1.96 < t975(10_000) < t975(1000) < t975(100)


def test_summarise_means_ci_and_summed_infractions():
    rows = [episode(50.0, collision_vehicle=1), episode(100.0, red_light=2, collision_vehicle=1)]
    s = summarise(rows)
    assert s["episodes"] == 2
    assert s["driving_score_mean"] == 75.0
    # sample sd 50 / sqrt(2), standard error 25, t(0.975, 1) = 12.7062047
    assert s["driving_score_ci95"] == pytest.approx(12.7062047 * 25.0)
    assert s["route_completion_mean"] == 100.0
    assert s["infraction_penalty_mean"] == 0.75
    assert s["infractions"]["collision_vehicle"] == 2 and s["infractions"]["red_light"] == 2
    assert s["infractions"]["collision_pedestrian"] == 0
    empty = summarise([])
    assert empty["episodes"] == 0 and empty["driving_score_mean"] is None


def test_versions_and_git(tmp_path):
    versions = collect_versions()
    assert versions["python"].count(".") == 2
    assert versions["numpy"] == np.__version__
    assert git_commit(tmp_path) is None  # not a repository


def test_non_finite_values_are_recorded_as_strings(tmp_path):
    path = write_record(tmp_path, {"config": {"snr_db": float("nan")},
                                   "x": [np.float32("inf"), 1.0]})
    assert json.loads(path.read_text()) == {"config": {"snr_db": "nan"}, "x": ["inf", 1.0]}


def test_paired_ds_pairs_episodes_by_their_identity(tmp_path):
    """scripts/paired_ds.py: B - A per shared episode, in any order; one-run episodes left
    out and counted; a missing record is a one-line error."""
    def run(name: str, scores: dict[int, float]) -> Path:
        episodes = [{"town": "t", "route": r, "weather": "w", "repetition": 0,
                     "driving_score": ds, "slots": 100,
                     "infractions": {"red_light": int(ds < 100)}} for r, ds in scores.items()]
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"schema": SCHEMA, "kind": "drive", "episodes": episodes}))
        return path

    a = run("a", {0: 100.0, 1: 70.0, 2: 50.0, 3: 80.0})
    b = run("b", {2: 60.0, 1: 70.0, 0: 90.0, 4: 10.0})  # route 3 only in A, 4 only in B
    script = REPO / "scripts" / "tools" / "paired_ds.py"
    out = subprocess.run([sys.executable, script, a, b], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    _, ci = mean_ci95([-10.0, 0.0, 10.0])
    assert out[:3] == ["A: DS 73.3 ± " + f"{mean_ci95([100.0, 70.0, 50.0])[1]:.1f}",
                       "B: DS 73.3 ± " + f"{mean_ci95([90.0, 70.0, 60.0])[1]:.1f}",
                       f"B - A: +0.0 ± {ci:.1f} over 3 episodes (1 with the same slots and "
                       "score; 2 in one run only)"]
    assert out[3:] == ["  red_light: 2 -> 3"]
    bad = subprocess.run([sys.executable, script, a, tmp_path / "none.json"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1
    assert "none.json" in bad.stderr


def test_trace_infractions_needs_a_driving_record(tmp_path):
    """scripts/trace_infractions.py reads the record as the other analysis scripts do: a
    record of another kind is a one-line error before anything is replayed."""
    record = tmp_path / "record.json"
    record.write_text(json.dumps({"schema": SCHEMA, "kind": "train"}))
    script = REPO / "scripts" / "tools" / "trace_infractions.py"
    bad = subprocess.run([sys.executable, script, record, "--kind", "blocked"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        f"error: {record} holds no driving episodes: give the record.json of a `tocd-bench "
        "run`"]
    lags = subprocess.run([sys.executable, script, record, "--lags", "30,ten"],
                          capture_output=True, text=True)
    assert lags.returncode == 2 and "'30,ten': give slots as integers" in lags.stderr
