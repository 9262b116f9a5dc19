"""``tocd-bench protocol``: the names eval.towns / eval.routes / eval.weathers take."""

from __future__ import annotations

import json

from tocd_bench.cli import main


def test_protocol_lists_the_worlds_towns_routes_weathers_and_the_default(capsys) -> None:
    assert main(["protocol", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["world"] == "pymunk_town" and info["tau"] == 0.05
    assert info["towns"]["test"] == {f"test_town0{i}": [0, 1, 2, 3] for i in (5, 6, 7, 8)}
    assert set(info["towns"]["train"]) == {f"train_town0{i}" for i in (1, 2, 3, 4)}
    assert info["weathers"] == ["ClearNoon", "CloudySunset", "SoftRainDawn", "HardRainNight"]
    assert info["default"] == {"towns": list(info["towns"]["test"]),
                               "weathers": info["weathers"], "repetitions": 3, "episodes": 192}
    assert main(["protocol"]) == 0
    text = capsys.readouterr().out
    assert "test_town05: routes 0, 1, 2, 3" in text and "= 192 episodes" in text
    paper = info["paper"]  # the eval=paper sections, 4 weathers x 3 repetitions each
    assert paper["episodes"] == paper["sections"] * 12 and paper["totals"]["length_m"] >= 600
    assert f"eval=paper (tocd-bench select-sections): {paper['sections']} sections" in text


def test_an_unknown_world_is_a_one_line_error(capsys) -> None:
    assert main(["protocol", "nowhere"]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown world 'nowhere'" in err
