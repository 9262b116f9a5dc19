"""The paper's protocol: sections cut from the test routes, the rule that keeps them, the
committed protocol file, and section episodes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import one_line_error

from tocd_bench.cli import main
from tocd_bench.cli.select_sections import default_out
from tocd_bench.contract import Route, registry
from tocd_bench.experiments.sections import (
    ENOUGH,
    PERFECT,
    Section,
    candidates,
    cut,
    enough,
    judged,
    totals,
)
from tocd_bench.loop.closed_loop import episode_seed


def test_a_route_is_cut_at_the_middles_of_the_lanes_between_its_junctions() -> None:
    x = np.arange(300.0)
    commands = np.full(300, 4, np.int8)
    commands[50:71], commands[150:171], commands[250:261] = 1, 2, 3
    route = Route(np.stack([x, np.zeros_like(x)], 1), commands, np.array([45.0, 148.0]))
    assert cut("t", 7, route) == [
        Section("t", 7, 0.0, 110.0, "left", 1),
        Section("t", 7, 110.0, 210.0, "right", 1),
        Section("t", 7, 210.0, 299.0, "straight", 0),
    ]
    assert totals(cut("t", 7, route)) == {"length_m": 299.0, "turns": 2, "lights": 2}


def test_a_section_is_kept_only_when_every_episode_is_perfect() -> None:
    a, b, c = (Section("t", 0, s, s + 50.0, "left", 1) for s in (0.0, 50.0, 100.0))
    scores = {("t", 0, 0.0, 50.0): [100.0] * 12, ("t", 0, 50.0, 100.0): [100.0] * 11 + [99.9],
              ("t", 0, 100.0, 150.0): [100.0] * 11}
    rows = judged([a, b, c], scores, episodes_each=12)
    assert [r["kept"] for r in rows] == [True, False, False]  # c misses an episode
    assert rows[1]["min_ds"] == 99.9 and rows[2]["episodes"] == 11


def test_the_paper_protocol_holds_what_the_rule_kept() -> None:
    """Every section of eval=paper was judged perfect on all its episodes by the recorded
    selection run, every perfect candidate of the towns it drove is in, its geometry is
    the world's, and it stopped at the first test towns that were enough."""
    preset = yaml.safe_load(default_out().read_text())
    sel = preset["selection"]
    each = len(preset["weathers"]) * preset["repetitions"]
    registry.discover()
    world = registry.create("world", sel["reference"]["world"]["name"])
    assert sel["reference"]["world"]["version"] == world.version()
    ref = {kind: sel["reference"][kind]["name"] for kind in ("codec", "channel", "agent")}
    assert ref == {"codec": "raw", "channel": "ideal", "agent": "tgcp"}
    # chosen with the shipped checkpoint: a retrained one must choose again
    assert sel["reference"]["agent"]["version"] == registry.create("agent", "tgcp").version()
    assert set(sel["delay"].values()) == {0}
    test_towns = world.towns("test")
    assert sel["towns"] == test_towns[:len(sel["towns"])]
    geometry = [{**s.config(), "turn": s.turn, "lights": s.lights}
                for town in sel["towns"] for s in candidates(world, town)]
    rows = sel["candidates"]
    assert [{k: r[k] for k in ("town", "route", "start", "end", "turn", "lights")}
            for r in rows] == geometry
    for r in rows:
        assert r["kept"] == (r["episodes"] == each and r["min_ds"] >= PERFECT), r
    kept = [r for r in rows if r["kept"]]
    assert preset["sections"] == [{k: r[k] for k in ("town", "route", "start", "end")}
                                  for r in kept]
    as_sections = [Section(r["town"], r["route"], r["start"], r["end"], r["turn"], r["lights"])
                   for r in kept]
    assert sel["met"] == enough(as_sections) and sel["totals"] == totals(as_sections)
    assert sel["met"], f"the sections do not reach {ENOUGH}: {sel['totals']}"
    before = [s for s in as_sections if s.town in sel["towns"][:-1]]
    assert not enough(before), "the selection drove a town it did not need"


def test_eval_paper_is_a_preset_of_run(sandbox) -> None:
    from tocd_bench.jobs import hydra_app

    cfg = hydra_app.compose(["eval=paper"])
    assert len(cfg.eval.sections) == len(yaml.safe_load(default_out().read_text())["sections"])
    assert cfg.eval.towns is None and cfg.eval.repetitions == 3


SECTION = ["eval.sections=[{town:test_town05,route:0,start:100.0,end:160.0}]",
           "eval.weathers=[ClearNoon]", "eval.repetitions=1", "progress=false"]


def test_a_section_is_driven_as_a_route_of_its_own(sandbox, tmp_path) -> None:
    assert main(["run", *SECTION, f"hydra.run.dir={tmp_path}"]) == 0
    (episode,) = json.loads((tmp_path / "record.json").read_text())["episodes"]
    assert episode["span"] == [100.0, 160.0] and episode["route_completion"] == 100.0
    assert episode["seed"] == episode_seed(0, "test_town05", 0, "ClearNoon", 0, [100.0, 160.0])
    assert episode["seed"] != episode_seed(0, "test_town05", 0, "ClearNoon", 0)
    world = registry.create("world", "pymunk_town")
    obs, info = world.reset(0, {"town": "test_town05", "route": 0, "weather": "ClearNoon",
                                "span": (100.0, 160.0)})
    whole = world.route("test_town05", 0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(whole.points, axis=0), axis=1))])
    start = whole.points[np.searchsorted(s, 100.0)]
    assert np.hypot(*(np.array(info["step"].position) - start)) < 1.5
    assert info["route"].length == pytest.approx(60.0, abs=1.0)


@pytest.mark.parametrize(("extra", "message"), [
    (["eval.sections=[{town:test_town05,route:0,start:100.0,end:9000.0}]"],
     "section [100.0, 9000.0] of route 0 in test_town05 must be [start, end] m with"),
    ([*SECTION[:1], "eval.towns=[test_town05]"],
     "eval.sections replaces eval.towns and eval.routes; set one"),
])
def test_a_bad_section_is_one_line(sandbox, capsys, tmp_path, extra, message) -> None:
    err = one_line_error(capsys, ["run", *extra, "progress=false", f"hydra.run.dir={tmp_path}"])
    assert message in err


def test_a_world_without_sections_refuses_one(sandbox, capsys, tmp_path) -> None:
    from fixtures.sandbox import FIXTURES

    err = one_line_error(capsys, [
        "run", f"plugins.paths=[{FIXTURES / 'slot_plugins'}]", "world=slot_line",
        "agent=slot_echo", "eval.sections=[{town:line,route:0,start:0.0,end:10.0}]",
        "progress=false", f"hydra.run.dir={tmp_path}"])
    assert "world 'slot_line' drives whole routes only, not the section [0.0, 10.0]" in err
