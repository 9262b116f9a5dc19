"""The built-in plugins are found from a plain wheel install and from the editable install.

The wheel is built offline (``--no-isolation``) from a copy of the sources, so no
stale ``build/`` folder of the checkout leaks into it, and installed by unpacking
it (a wheel is a zip) into a fresh virtual environment that sees this one's
dependencies through a ``.pth`` file. A few seconds in all.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
from fixtures.sandbox import REPO

PACKAGE_ROOTS = {"tocd_bench": REPO / "tocd_bench", "tocd_bench_plugins": REPO / "plugins"}

# Prints what the installed package lists and scaffolds a codec from its shipped templates.
PROBE = """
import io, json, sys
from contextlib import redirect_stdout
from tocd_bench.contract import registry
from tocd_bench.cli import main
import tocd_bench, tocd_bench_plugins
listing = io.StringIO()
with redirect_stdout(listing):
    code = main(["plugins", "--format", "json"])
with redirect_stdout(io.StringIO()):
    new_code = main(["new", "codec", "wheel_codec", "--dir", sys.argv[1]])
registry.discover([sys.argv[1]])
codec = registry.create("codec", "wheel_codec")
print(json.dumps({"code": code, "new_code": new_code, "rows": json.loads(listing.getvalue()),
                  "tocd_bench": tocd_bench.__file__, "plugins": tocd_bench_plugins.__file__,
                  "scaffold": type(codec).__name__}))
"""


def _clean_env() -> dict[str, str]:
    drop = {"PYTHONPATH", "PYTHONHOME", "TOCD_PLUGIN_PATH", "PYTEST_ADDOPTS"}
    return {k: v for k, v in os.environ.items() if k not in drop}


def _source_packages() -> set[str]:
    """Dotted names of every package in the checkout (folders with ``__init__.py``)."""
    found = set()
    for top, root in PACKAGE_ROOTS.items():
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root)
            if "__pycache__" not in rel.parts:
                found.add(".".join((top, *rel.parts)))
    return found


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("build")
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for folder in ("tocd_bench", "plugins"):
        shutil.copytree(REPO / folder, src / folder, ignore=ignore)
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--skip-dependency-check",
         "--outdir", str(out), str(src)],
        capture_output=True, text=True, env=_clean_env(), timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (out / "build.log").write_text(proc.stdout + proc.stderr)
    (built,) = out.glob("tocd_bench-*.whl")
    return built


def test_wheel_holds_every_package_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {n.rsplit("/", 1)[0].replace("/", ".") for n in names if n.endswith("__init__.py")}
    missing = sorted(_source_packages() - packages)
    assert not missing, f"packages missing from the wheel (list them in pyproject.toml): {missing}"
    templates = {p.name for p in (REPO / "tocd_bench" / "templates").glob("*.tmpl")}
    assert templates and {f"tocd_bench/templates/{t}" for t in templates} <= names
    assert "tocd_bench/config/run.yaml" in names
    shipped = [f"tocd_bench/config/experiment/{p.name}"
               for p in (REPO / "tocd_bench" / "config" / "experiment").glob("*.yaml")]
    shipped += [f"tocd_bench_plugins/{p.relative_to(REPO / 'plugins').as_posix()}"
                for p in (REPO / "plugins").rglob("checkpoints/*") if p.suffix in (".pt", ".json")]
    assert len(shipped) >= 7 and set(shipped) <= names, sorted(set(shipped) - names)


def test_every_shipped_folder_is_a_listed_package(wheel):
    """setuptools warns of (and will stop shipping) data folders missing from `packages`."""
    log = (wheel.parent / "build.log").read_text()
    assert "is absent from the `packages` configuration" not in log, log[-3000:]


def test_plain_wheel_install_finds_builtin_plugins(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=60)
    python = venv / "bin" / "python"
    site = Path(subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True, env=_clean_env(),
    ).stdout.strip())
    zipfile.ZipFile(wheel).extractall(site)
    # Dependencies come from this environment, after the wheel's own files.
    (site / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    proc = subprocess.run(
        [python, "-c", PROBE, str(tmp_path / "scaffold")],
        cwd=tmp_path, capture_output=True, text=True, env=_clean_env(), timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    probe = json.loads(proc.stdout.strip().splitlines()[-1])
    assert probe["code"] == 0 and probe["new_code"] == 0
    assert Path(probe["tocd_bench"]).is_relative_to(site)
    assert Path(probe["plugins"]).is_relative_to(site)
    rows = {(r["kind"], r["name"]): r for r in probe["rows"]}
    for key in (("codec", "raw"), ("channel", "ideal")):
        assert rows[key]["status"] == "ok" and rows[key]["source"] == "built-in"
        assert Path(rows[key]["file"]).is_relative_to(site)
    assert all(r["status"] == "ok" for r in probe["rows"]), [
        (r["name"], r["error"]) for r in probe["rows"] if r["status"] != "ok"
    ]
    assert probe["scaffold"] == "WheelCodecCodec"


def _editable() -> bool:
    # every match: the checkout's own tocd_bench.egg-info (no direct_url.json) may
    # come first on sys.path
    for dist in metadata.distributions(name="tocd-bench"):
        direct = json.loads(dist.read_text("direct_url.json") or "{}")
        if direct.get("dir_info", {}).get("editable"):
            return True
    return False


@pytest.mark.skipif(not _editable(), reason="tocd-bench is not installed in editable mode")
def test_editable_install_lists_plugins_from_the_checkout(tmp_path):
    script = Path(sys.executable).with_name("tocd-bench")
    proc = subprocess.run(
        [script, "plugins", "--format", "json"],
        cwd=tmp_path, capture_output=True, text=True, env=_clean_env(), timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {(r["kind"], r["name"]): r for r in json.loads(proc.stdout)}
    raw = rows[("codec", "raw")]
    assert raw["source"] == "built-in"
    assert Path(raw["file"]) == REPO / "plugins" / "codecs" / "raw.py"
