"""Overrides checked against each job's own config: plugin settings in sweeps, `+` keys,
"did you mean", type errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import one_line_error

from tocd_bench.cli import main
from tocd_bench.contract import registry

# the real world, cut to 4 slots of one route: two byte codecs at one bandwidth
SHORT = ["eval.repetitions=1", "eval.towns=[test_town05]", "eval.routes=[0]",
         "eval.weathers=[ClearNoon]", "loop.max_slots=4", "progress=false"]


def records(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.rglob("record.json"))]


def test_a_setting_of_the_swept_codecs_runs_and_a_rerun_drives_nothing(sandbox, capsys,
                                                                      tmp_path) -> None:
    """`codec.target_ratio` is a setting of jpeg and jpeg2000, not of the default codec
    (raw): each job takes it, and the record keeps the override as written."""
    sweep = ["run", "-m", "codec=jpeg,jpeg2000", "codec.target_ratio=0.1", *SHORT,
             f"hydra.sweep.dir={tmp_path}"]
    assert main(sweep) == 0
    first = capsys.readouterr().out
    recs = records(tmp_path)
    assert [r["config"]["codec"]["name"] for r in recs] == ["jpeg", "jpeg2000"]
    assert all(r["status"] == "ok" and r["config"]["codec"]["target_ratio"] == 0.1
               for r in recs)
    assert all("codec.target_ratio=0.1" in r["overrides"] for r in recs)
    stamps = [p.stat().st_mtime_ns for p in sorted(tmp_path.rglob("record.json"))]
    assert main(sweep) == 0
    assert capsys.readouterr().out == first
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.rglob("record.json"))] == stamps


@pytest.mark.parametrize("plus", ["", "+", "++"])
def test_a_misspelt_plugin_setting_is_refused_with_or_without_plus(sandbox, capsys, tmp_path,
                                                                    plus) -> None:
    err = one_line_error(capsys, ["run", "codec=jpeg", f"{plus}codec.qualty=50", *SHORT,
                                  f"hydra.run.dir={tmp_path}"])
    assert (f"{plus}codec.qualty=50: codec 'jpeg' has no setting 'qualty' "
            "(did you mean 'quality'?); its settings: quality, target_ratio") in err
    assert not list(tmp_path.rglob("record.json"))


def test_a_misspelt_core_key_with_plus_is_refused(sandbox, capsys, tmp_path) -> None:
    err = one_line_error(capsys, ["run", "+eval.repetiton=2", *SHORT,
                                  f"hydra.run.dir={tmp_path}"])
    assert "eval has no setting 'repetiton' (did you mean 'repetitions'?)" in err


def test_a_setting_one_swept_plugin_lacks_names_that_job_before_anything_runs(
        sandbox, capsys, tmp_path) -> None:
    err = one_line_error(capsys, ["run", "-m", "codec=jpeg,raw", "codec.target_ratio=0.1",
                                  *SHORT, f"hydra.sweep.dir={tmp_path}"])
    assert "codec 'raw' has no setting 'target_ratio'" in err
    assert "(in the job codec=raw)" in err
    assert not list(tmp_path.rglob("record.json"))  # not even the jpeg job ran


@pytest.mark.parametrize(("override", "shown"), [
    ("codec.quality=abc", "Value 'abc' of type 'str' could not be converted to Integer"),
    ("codec.target_ratio=[1]", "Value '[1]' of type 'list' could not be converted to Float"),
    ("delay.uplink=1.5", "Value '1.5' of type 'float' could not be converted to Integer"),
])
def test_a_wrong_type_names_the_key_the_value_and_the_type(sandbox, capsys, tmp_path,
                                                           override, shown) -> None:
    for mode in (["run"], ["run", "-m", "codec=jpeg,jpeg2000"]):
        args = [*mode, *([] if "-m" in mode else ["codec=jpeg"]), override, *SHORT,
                f"hydra.run.dir={tmp_path}", f"hydra.sweep.dir={tmp_path}"]
        err = one_line_error(capsys, args)
        assert err.startswith(f"error: {override}: {shown}")
        assert "$VALUE" not in err


def test_plus_on_a_setting_that_exists_says_to_drop_it(sandbox, capsys, tmp_path) -> None:
    err = one_line_error(capsys, ["run", "codec=jpeg", "+codec.quality=3", *SHORT,
                                  f"hydra.run.dir={tmp_path}"])
    assert "+codec.quality=3: codec.quality is already a setting; drop the +" in err


def test_create_refuses_a_key_the_plugin_config_lacks(sandbox) -> None:
    from omegaconf import OmegaConf

    registry.discover()
    with pytest.raises(registry.PluginError, match=r"codec 'jpeg' has no setting 'qualty' "
                                                   r"\(did you mean 'quality'\?\)"):
        registry.create("codec", OmegaConf.create({"name": "jpeg", "qualty": 50}))
