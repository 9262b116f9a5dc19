"""``tocd-bench new KIND NAME``: scaffold a working plugin and its contract test."""

from __future__ import annotations

import importlib.util
import keyword
import re
import shlex
import sys
from importlib import resources
from pathlib import Path
from string import Template
from typing import Annotated

import typer

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def _class_stem(name: str) -> str:
    return "".join(part[:1].upper() + part[1:] for part in name.split("_") if part)


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path.resolve())


def _module_file(module: str) -> Path | None:
    mod = sys.modules.get(module)
    file = getattr(mod, "__file__", None) if mod is not None else None
    return Path(file).resolve() if file else None


def _check_name(kind: str, name: str, plugin_file: Path, force: bool) -> None:
    from tocd_bench.contract import registry

    if not (_NAME.match(name) and name.isidentifier()) or keyword.iskeyword(name):
        raise registry.PluginError(
            f"invalid plugin name {name!r}: use a lower-case Python identifier such as my_{kind}"
        )
    if name.startswith("test_"):
        raise registry.PluginError(
            f"invalid plugin name {name!r}: files named test_* are tests, not plugins"
        )
    if name in registry.names(kind):
        info = registry.get(kind, name)
        if not (force and _module_file(info.module) == plugin_file):
            raise registry.PluginError(
                f"a {kind} plugin named {name!r} already exists ({info.source}, "
                f"module {info.module}); choose another name"
            )
    # Drop-in plugins import as top-level modules, so the name must not shadow one.
    if name in sys.stdlib_module_names:
        raise registry.PluginError(
            f"plugin name {name!r} clashes with the standard-library module {name}; "
            "choose another name"
        )
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        spec = None
    origin = Path(spec.origin).resolve() if spec is not None and spec.origin else None
    if spec is not None and origin != plugin_file:
        raise registry.PluginError(
            f"plugin name {name!r} clashes with the importable module {name} "
            f"({spec.origin or 'namespace package'}); choose another name"
        )


def _auto_discovered(directory: Path) -> bool:
    from tocd_bench.contract import registry

    target = directory.resolve()
    for folder in registry.plugin_folders():
        root = folder.expanduser().resolve()
        if target == root or (target.parent == root and target.name in
                              {f"{k}s" for k in registry.KINDS}):
            return True
    return False


def scaffold(kind: str, name: str, directory: Path | None = None,
             force: bool = False) -> tuple[Path, Path]:
    """Write ``NAME.py`` and ``test_NAME.py`` for a new plugin of ``kind``.

    Parameters
    ----------
    kind : str
        ``world``, ``codec``, ``channel`` or ``agent``.
    name : str
        Registered plugin name and module name (lower-case identifier).
    directory : pathlib.Path | None
        Target folder; default ``./tocd_plugins/<kind>s/``, which the registry scans.
    force : bool
        Overwrite existing files.

    Output
    ------
    tuple[pathlib.Path, pathlib.Path]
        The plugin file and its test file.
    """
    from tocd_bench.contract import registry

    if kind not in registry.KINDS:
        raise registry.PluginError(
            f"unknown plugin kind {kind!r}; choose from {', '.join(registry.KINDS)}"
        )
    directory = Path(directory) if directory is not None else Path(registry.DROPIN_DEFAULT) / (
        f"{kind}s"
    )
    plugin_file = (directory / f"{name}.py").resolve()
    test_file = (directory / f"test_{name}.py").resolve()
    existing = [p for p in (plugin_file, test_file) if p.exists()]
    if existing and not force:
        raise registry.PluginError(
            f"{_display(existing[0])} already exists; pass --force to overwrite it"
        )
    registry.discover([directory] if directory.is_dir() else [])
    _check_name(kind, name, plugin_file, force)

    values = {"name": name, "Class": _class_stem(name)}
    templates = resources.files("tocd_bench") / "templates"
    directory.mkdir(parents=True, exist_ok=True)
    for target, template in ((plugin_file, f"{kind}.py.tmpl"), (test_file, f"{kind}_test.py.tmpl")):
        text = Template((templates / template).read_text(encoding="utf-8")).substitute(values)
        target.write_text(text, encoding="utf-8")
    return plugin_file, test_file


def _next_commands(kind: str, name: str, directory: Path, test_file: Path) -> list[str]:
    extra = "" if _auto_discovered(directory) else (
        " " + shlex.quote(f"plugins.paths=[{directory.resolve()}]")
    )
    listing = "tocd-bench plugins " + kind + (
        "" if not extra else f" --path {shlex.quote(str(directory.resolve()))}"
    )
    run = {
        "codec": f"tocd-bench run codec={name}",
        "channel": f"tocd-bench run channel={name}",
        "agent": f"tocd-bench run agent={name}",
        # The default expert reads pymunk_town's privileged state; pair the new world
        # with an image agent instead.
        "world": f"tocd-bench new agent {name}_driver --dir {shlex.quote(_display(directory))}"
        f" && tocd-bench run world={name} agent={name}_driver eval.repetitions=1",
    }[kind]
    return [f"pytest {shlex.quote(_display(test_file))}", listing, run + extra]


def register(app: typer.Typer) -> None:
    @app.command("new")
    def new(
        kind: Annotated[str, typer.Argument(help="world, codec, channel or agent.")],
        name: Annotated[str, typer.Argument(help="Plugin name, a lower-case identifier.")],
        directory: Annotated[
            Path | None,
            typer.Option(
                "--dir", show_default=False,
                help="Target folder (default: ./tocd_plugins/<kind>s, scanned automatically).",
            ),
        ] = None,
        force: Annotated[bool, typer.Option("--force", help="Overwrite existing files.")] = False,
    ) -> None:
        """Scaffold a working plugin NAME of KIND plus its contract test."""
        plugin_file, test_file = scaffold(kind, name, directory, force)
        directory = plugin_file.parent
        print(f"created {_display(plugin_file)}")
        print(f"created {_display(test_file)}")
        print("next:")
        for command in _next_commands(kind, name, directory, test_file):
            print(f"  {command}")
