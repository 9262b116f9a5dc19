"""``tocd-bench new KIND NAME``: scaffolds that work as generated, and refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fixtures.sandbox import registry_sandbox

from tocd_bench.cli import main
from tocd_bench.contract import Action, Delay, EdgeObservation, registry

KINDS = ("codec", "channel", "agent", "world")
NAMES = {kind: f"tocd_scaffold_{kind}" for kind in KINDS}


@pytest.fixture(scope="module")
def scaffolds(tmp_path_factory) -> Path:
    """One folder with a scaffold of every kind, made through the CLI."""
    folder = tmp_path_factory.mktemp("scaffolds")
    with registry_sandbox():
        for kind in KINDS:
            assert main(["new", kind, NAMES[kind], "--dir", str(folder)]) == 0
    return folder


def test_new_prints_created_files_and_next_commands(sandbox, capsys, tmp_path):
    assert main(["new", "codec", "tocd_printed", "--dir", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "created p/tocd_printed.py" in out and "created p/test_tocd_printed.py" in out
    assert "pytest p/test_tocd_printed.py" in out
    assert "tocd-bench run codec=tocd_printed 'plugins.paths=[" in out


def test_default_folder_is_scanned_automatically(sandbox, capsys, tmp_path):
    assert main(["new", "channel", "tocd_default_dir"]) == 0
    target = tmp_path / "tocd_plugins" / "channels" / "tocd_default_dir.py"
    assert target.is_file() and target.with_name("test_tocd_default_dir.py").is_file()
    out = capsys.readouterr().out
    assert "tocd-bench run channel=tocd_default_dir\n" in out  # no plugins.paths needed
    assert main(["plugins", "channel", "--format", "json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    row = rows["tocd_default_dir"]
    assert (row["status"], row["source"]) == ("ok", f"folder {tmp_path / 'tocd_plugins'}")
    assert row["fields"] == [{"name": "snr_db", "type": "float", "default": "20.0"}]


def test_generated_tests_pass(scaffolds):
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(scaffolds)],
        cwd=scaffolds, env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "failed" not in proc.stdout and " passed" in proc.stdout


def test_registry_creates_every_scaffold(sandbox, scaffolds):
    registry.discover([scaffolds])
    built = {kind: registry.create(kind, NAMES[kind]) for kind in KINDS}
    for kind, plugin in built.items():
        info = registry.get(kind, NAMES[kind])
        assert type(plugin) is info.cls and info.source == f"folder {scaffolds}"
        assert info.status == "ok" and info.summary

    world = built["world"]
    town = world.towns("test")[0]
    obs, info = world.reset(seed=0, options={"town": town, "route": 0, "weather": "ClearNoon"})
    payload = built["codec"].encode(obs.image)
    assert isinstance(payload.data, bytes) and len(payload.data) < obs.image.nbytes
    decoded = built["codec"].decode(payload, None)
    assert decoded.ok and decoded.image.shape == obs.image.shape

    symbols = np.ones(64, dtype=np.complex64)
    out = built["channel"].transmit(symbols)
    assert out.symbols.shape == (64,)
    # the template is a fading channel, equalised: the gains vary, the noise left is N0/|h|^2
    assert np.ptp(np.abs(out.csi)) > 0.1
    np.testing.assert_allclose(out.noise_var, 10 ** (-2.0) / np.abs(out.csi) ** 2, rtol=1e-5)
    assert type(built["channel"].at_snr(5.0)) is type(built["channel"])

    agent = built["agent"]
    agent.reset(info["route"])
    action = agent.act(
        EdgeObservation(now=0, measurements=obs.measurements, delay=Delay(), image=decoded.image)
    )
    assert isinstance(action, Action) and action.throttle > 0
    _, _, terminated, truncated, step_info = world.step(action)
    assert not (terminated or truncated) and step_info["step"].speed > 0


def test_scaffolds_drive_a_job(sandbox, scaffolds, tmp_path, capsys):
    overrides = [f"{kind}={NAMES[kind]}" for kind in KINDS]
    code = main([
        "run", *overrides, f"plugins.paths=[{scaffolds}]", "eval.repetitions=1",
        "progress=false", f"hydra.run.dir={tmp_path / 'job'}",
    ])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err


def test_scaffold_codec_drives_with_the_default_world_and_agent(sandbox, scaffolds, tmp_path,
                                                                 capsys):
    registry.discover()
    world = registry.create("world", "pymunk_town")
    town = world.towns("test")[0]
    code = main([
        "run", f"codec={NAMES['codec']}", f"plugins.paths=[{scaffolds}]",
        f"eval.towns=[{town}]", f"eval.routes=[{world.routes(town)[0]}]",
        f"eval.weathers=[{world.weathers()[0]}]", "eval.repetitions=1", "progress=false",
        # A short episode (route timeout after 3 s) with no traffic keeps the test fast;
        # it still takes the codec's bytes through the loop every slot.
        "score.timeout_initial_s=3.0", "score.timeout_s_per_m=0.0",
        "world.n_vehicles=0", "world.n_pedestrians=0", "world.n_parked=0",
        f"hydra.run.dir={tmp_path / 'job'}",
    ])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err


@pytest.mark.parametrize(
    ("kind", "name", "reason"),
    [
        ("codec", "My-codec", "invalid plugin name"),
        ("codec", "MyCodec", "invalid plugin name"),
        ("codec", "1codec", "invalid plugin name"),
        ("codec", "_hidden", "invalid plugin name"),
        ("agent", "class", "invalid plugin name"),
        ("codec", "test_codec", "files named test_* are tests"),
        ("codec", "raw", "a codec plugin named 'raw' already exists"),
        ("channel", "json", "clashes with the standard-library module json"),
        ("world", "numpy", "clashes with the importable module numpy"),
        ("codecs", "fine_name", "unknown plugin kind 'codecs'"),
    ],
)
def test_refuses_bad_names(sandbox, capsys, tmp_path, kind, name, reason):
    assert main(["new", kind, name, "--dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and reason in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_refuses_to_overwrite_without_force(sandbox, capsys, tmp_path):
    args = ["new", "codec", "tocd_twice", "--dir", str(tmp_path)]
    assert main(args) == 0
    plugin = tmp_path / "tocd_twice.py"
    plugin.write_text("# edited\n")
    assert main(args) == 2
    assert "tocd_twice.py already exists; pass --force" in capsys.readouterr().err
    assert plugin.read_text() == "# edited\n"
    assert main([*args, "--force"]) == 0
    assert "register_codec" in plugin.read_text()
