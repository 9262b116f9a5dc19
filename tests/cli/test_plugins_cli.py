"""``tocd-bench plugins``: listings of every source, broken plugins, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

from fixtures.sandbox import DROPIN, EP_DIST, registry_sandbox

from tocd_bench.cli import main
from tocd_bench.contract import registry

KEYS = {"kind", "name", "source", "status", "summary", "fields", "error", "module", "file"}


def plugins_json(capsys, *args: str) -> tuple[list[dict], str]:
    capsys.readouterr()
    assert main(["plugins", *args, "--format", "json"]) == 0
    out = capsys.readouterr()
    return json.loads(out.out), out.err


def by_name(rows: list[dict]) -> dict[str, dict]:
    return {r["name"]: r for r in rows}


def test_json_lists_builtins_with_fields(sandbox, capsys):
    rows, _ = plugins_json(capsys)
    assert all(set(r) >= KEYS for r in rows)
    raw = by_name(rows)["raw"]
    assert (raw["kind"], raw["source"], raw["status"], raw["error"]) == (
        "codec", "built-in", "ok", "",
    )
    assert raw["summary"] and raw["file"].endswith("raw.py")
    assert {r["kind"] for r in rows} >= {"codec", "channel"}


def test_kind_filter(sandbox, capsys):
    rows, _ = plugins_json(capsys, "channel")
    assert rows and {r["kind"] for r in rows} == {"channel"}
    assert "ideal" in by_name(rows)


def test_broken_dropin_is_listed_and_others_stay_ok(sandbox, capsys):
    rows, err = plugins_json(capsys, "--path", str(DROPIN))
    named = by_name(rows)
    broken = named["tocd_fixture_broken"]
    assert broken["status"] == "broken"
    assert broken["error"].startswith("ModuleNotFoundError")
    assert "tocd_fixture_no_such_dependency" in broken["error"]
    ok = named["tocd_fixture_ok"]
    assert (ok["status"], ok["source"]) == ("ok", f"folder {DROPIN}")
    assert ok["fields"] == [{"name": "gain", "type": "int", "default": "3"}]
    assert all(r["status"] == "ok" for r in rows if r["name"] != "tocd_fixture_broken")
    assert "warning: module tocd_fixture_empty defines no plugin" in err


def test_rich_table_shows_broken_plugins(sandbox, capsys):
    assert main(["plugins", "codec", "--path", str(DROPIN)]) == 0
    out = capsys.readouterr().out
    assert "codec plugins" in out
    for text in ("raw", "tocd_fixture_ok", "tocd_fixture_broken", "broken", "gain"):
        assert text in out


def test_environment_path_is_searched(sandbox, capsys, monkeypatch):
    monkeypatch.setenv(registry.PATH_ENV, str(DROPIN))
    rows, _ = plugins_json(capsys, "codec")
    assert by_name(rows)["tocd_fixture_ok"]["status"] == "ok"


def test_entry_point_plugin_is_listed(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    with registry_sandbox(rescan_entry_points=True):
        monkeypatch.syspath_prepend(str(EP_DIST))
        rows, _ = plugins_json(capsys, "codec")
    row = by_name(rows)["tocd_ep_codec"]
    assert (row["source"], row["status"]) == ("entry point tocd-ep-fixture", "ok")
    assert row["fields"] == [{"name": "level", "type": "float", "default": "0.5"}]


def test_a_name_in_a_folder_and_an_entry_point_is_refused_by_plugins_and_run(
        capsys, monkeypatch, tmp_path):
    """Which of the two a job got would depend on load order: neither is used, and both
    commands name the two definitions."""
    folder = tmp_path / "mine"
    folder.mkdir()
    source = (EP_DIST / "tocd_ep_fixture" / "codec.py").read_text()
    (folder / "tocd_my_ep_twin.py").write_text(source.replace("EpCodec", "TwinCodec"))
    monkeypatch.chdir(tmp_path)
    with registry_sandbox(rescan_entry_points=True):
        monkeypatch.syspath_prepend(str(EP_DIST))
        monkeypatch.setenv(registry.PATH_ENV, str(folder))
        rows, _ = plugins_json(capsys, "codec")
        row = by_name(rows)["tocd_ep_codec"]
        twice = ("codec plugin 'tocd_ep_codec' is defined twice: in tocd_ep_fixture.codec "
                 "(entry point tocd-ep-fixture) and in tocd_my_ep_twin (folder ")
        assert row["status"] == "broken" and twice in row["error"]
        assert main(["run", "codec=tocd_ep_codec", f"hydra.run.dir={tmp_path / 'job'}"]) == 2
        assert twice in capsys.readouterr().err
        assert not (tmp_path / "job").exists()


def test_unknown_kind_is_one_line_error(sandbox, capsys):
    assert main(["plugins", "codecs"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: unknown plugin kind 'codecs'; choose from world, codec, channel, agent"


def test_unknown_format_is_refused(sandbox, capsys):
    assert main(["plugins", "--format", "yaml"]) != 0
    assert "yaml" in capsys.readouterr().err


def test_listing_plugins_imports_no_torch_no_sionna_no_hydra() -> None:
    """`tocd-bench plugins` loads every built-in plugin's module: none may import torch or
    Sionna at module level (a listing would take seconds, bench/bench_cli.py), and
    registering them stores no config in Hydra's ConfigStore until a job composes one."""
    code = ("import sys; from tocd_bench.cli import main; main(['plugins', '--format', 'json']);"
            "print(sorted(m for m in ('torch', 'sionna', 'hydra') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()
    listed = json.loads("\n".join(out[:-1]))
    assert {(p["kind"], p["name"]) for p in listed} >= {("agent", "tgcp"), ("codec", "jscc_ae")}
    assert out[-1] == "[]"
