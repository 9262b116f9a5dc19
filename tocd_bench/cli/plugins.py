"""``tocd-bench plugins [KIND]``: what the registry found, where from, and whether it loads."""

from __future__ import annotations

import enum
import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer


class Format(enum.StrEnum):
    rich = "rich"
    json = "json"


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


def _file_of(module: str) -> str:
    mod = sys.modules.get(module)
    return str(getattr(mod, "__file__", "") or "") if mod is not None else ""


def rows(kind: str | None = None, paths: list[Path] | None = None) -> list[dict[str, Any]]:
    """One dict per plugin (and broken module), as ``plugins --format json`` prints them.

    Parameters
    ----------
    kind : str | None
        Restrict to one kind; ``None`` lists all.
    paths : list[pathlib.Path] | None
        Extra drop-in folders, searched before ``TOCD_PLUGIN_PATH`` and ``./tocd_plugins``.

    Output
    ------
    list[dict]
        Keys ``kind``, ``name``, ``status`` (``ok`` | ``broken``), ``summary``, ``source``,
        ``module``, ``file``, ``fields`` (``name``, ``type``, ``default`` each) and
        ``error`` (last line of the import error, empty when ok).
    """
    from tocd_bench.contract import registry

    if kind is not None and kind not in registry.KINDS:
        raise registry.PluginError(
            f"unknown plugin kind {kind!r}; choose from {', '.join(registry.KINDS)}"
        )
    registry.discover(paths or [])
    out = []
    for info in registry.list_plugins(kind):
        out.append(
            {
                "kind": info.kind,
                "name": info.name,
                "status": info.status,
                "summary": info.summary,
                "source": info.source,
                "module": info.module,
                "file": _file_of(info.module),
                "fields": info.fields(),
                "error": _last_line(info.error),
            }
        )
    return out


def _fields_text(fields: list[dict[str, str]]) -> str:
    return ", ".join(f"{f['name']}: {f['type']} = {f['default']}" for f in fields)


def _print_rich(table_rows: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    if not table_rows:
        console.print("no plugins found")
        return
    kinds = list(dict.fromkeys(r["kind"] for r in table_rows))
    for kind in kinds:
        table = Table(title=f"{kind} plugins", title_justify="left", expand=True)
        table.add_column("name", style="bold", no_wrap=True)
        table.add_column("status", no_wrap=True)
        table.add_column("summary / error", ratio=3, overflow="fold")
        table.add_column("config (field: type = default)", ratio=3)
        table.add_column("source", ratio=2, overflow="fold")
        for r in (r for r in table_rows if r["kind"] == kind):
            if r["status"] == "ok":
                status, text = "[green]ok[/green]", escape(r["summary"])
            else:
                status, text = "[red]broken[/red]", f"[red]{escape(r['error'])}[/red]"
            table.add_row(
                escape(r["name"]), status, text, escape(_fields_text(r["fields"])),
                escape(r["source"]),
            )
        console.print(table)


def presets() -> list[dict[str, str]]:
    """The presets ``+preset=NAME`` takes (``tocd_bench/config/preset``): ``name`` and
    ``summary``, the file's comment up to its usage line."""
    from importlib import resources

    out = []
    for entry in sorted(resources.files("tocd_bench.config.preset").iterdir(),
                        key=lambda e: e.name):
        if not entry.name.endswith(".yaml"):
            continue
        comment = []
        for line in entry.read_text().splitlines():
            if not line.startswith("#") or "+preset=" in line:
                break
            if not line.startswith("# @package"):
                comment.append(line.lstrip("# ").strip())
        out.append({"name": entry.name[:-len(".yaml")], "summary": " ".join(comment)})
    return out


def _print_presets() -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="presets (+preset=NAME: plugins and settings in one override)",
                  title_justify="left", expand=True)
    table.add_column("name", style="bold", no_wrap=True)
    table.add_column("what it sets", ratio=1, overflow="fold")
    for p in presets():
        table.add_row(escape(p["name"]), escape(p["summary"]))
    Console().print(table)


def _warn_empty_modules() -> None:
    from tocd_bench.contract import registry

    for module in registry.modules_without_plugins():
        print(
            f"warning: module {module} defines no plugin (no @register_* decorator ran)",
            file=sys.stderr,
        )


def register(app: typer.Typer) -> None:
    @app.command("plugins")
    def plugins(
        kind: Annotated[
            str | None, typer.Argument(help="world, codec, channel or agent; all when omitted.")
        ] = None,
        fmt: Annotated[Format, typer.Option("--format", help="Output format.")] = Format.rich,
        path: Annotated[
            list[Path] | None,
            typer.Option(
                "--path",
                help="Extra drop-in plugin folder (repeatable); TOCD_PLUGIN_PATH and "
                "./tocd_plugins are searched too.",
            ),
        ] = None,
    ) -> None:
        """List the plugins: kind, name, summary, config fields, source and load status.

        A plugin that fails to import is listed as broken with the last line of its
        error; it never hides the others.
        """
        table_rows = rows(kind, path)
        if fmt is Format.json:
            print(json.dumps(table_rows, indent=2))
        else:
            _print_rich(table_rows)
            if kind is None:
                _print_presets()
        _warn_empty_modules()
