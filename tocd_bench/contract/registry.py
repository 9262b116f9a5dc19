"""Plugin registry: ``@register_codec("jpeg", config=JpegConfig)``, ``create``, ``list_plugins``.

Plugins come from four places, all first-class:

* the built-in package ``tocd_bench_plugins`` (the repo's ``plugins/`` folder);
* drop-in folders: ``plugins.paths`` in the config, ``TOCD_PLUGIN_PATH``
  (``os.pathsep``-separated) and ``./tocd_plugins`` when it exists;
* installed distributions exposing the entry-point groups ``tocd_bench.worlds``,
  ``tocd_bench.codecs``, ``tocd_bench.channels``, ``tocd_bench.agents``.

Registering a plugin also stores its config dataclass in Hydra's ConfigStore
under the group named after its kind, so ``codec=jpeg codec.quality=30`` works
with no YAML: at once where Hydra is loaded, else at :func:`store_configs` (a job calls it
before composing), so that listing plugins does not import Hydra. A module that fails to
import is listed as broken with its error; it never stops the other plugins from loading.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import pkgutil
import sys
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from tocd_bench.contract.base import Agent, Channel, Codec, Plugin, PluginConfig, World
from tocd_bench.errors import did_you_mean

KINDS: dict[str, type[Plugin]] = {
    "world": World,
    "codec": Codec,
    "channel": Channel,
    "agent": Agent,
}
BUILTIN_PACKAGE = "tocd_bench_plugins"
DROPIN_DEFAULT = "tocd_plugins"
PATH_ENV = "TOCD_PLUGIN_PATH"


class PluginError(Exception):
    """A plugin problem the user can fix; its message is one line that says how."""


@dataclass
class PluginInfo:
    """One registry entry (a broken module has ``status='broken'`` and no class)."""

    kind: str
    name: str
    source: str
    module: str
    cls: type[Plugin] | None = None
    config: type[PluginConfig] | None = None
    status: str = "ok"
    error: str = ""
    where: str = ""  # a broken module's file:line (or a missing folder), for messages

    @property
    def summary(self) -> str:
        if self.cls is None:
            return self.error.splitlines()[-1] if self.error else ""
        doc = (self.cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else ""

    def fields(self) -> list[dict[str, str]]:
        """Config fields (without ``name``) with type and default, for listings."""
        if self.config is None:
            return []
        rows = []
        for f in dataclasses.fields(self.config):
            if f.name == "name":
                continue
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = "???"
            typ = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
            rows.append({"name": f.name, "type": str(typ), "default": repr(default)})
        return rows


@dataclass
class _State:
    plugins: dict[tuple[str, str], PluginInfo] = field(default_factory=dict)
    broken: list[PluginInfo] = field(default_factory=list)
    clashes: dict[tuple[str, str], list[str]] = field(default_factory=dict)  # name: modules
    empty_modules: list[str] = field(default_factory=list)
    loaded_sources: set[str] = field(default_factory=set)
    source: str = "code"


_state = _State()


def register(kind: str, name: str, config: type[PluginConfig]) -> Callable[[type], type]:
    """Class decorator registering a plugin of ``kind`` under ``name``.

    Parameters
    ----------
    kind : str
        ``world``, ``codec``, ``channel`` or ``agent``.
    name : str
        The name used in configs (``codec=<name>``); snake_case.
    config : type[PluginConfig]
        The plugin's dataclass config, a subclass of :class:`PluginConfig`.
    """
    if kind not in KINDS:
        raise PluginError(f"unknown plugin kind {kind!r}; choose from {sorted(KINDS)}")

    def decorator(cls: type) -> type:
        base = KINDS[kind]
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise PluginError(f"{kind} plugin {name!r} must subclass tocd_bench.{base.__name__}")
        if not (dataclasses.is_dataclass(config) and issubclass(config, PluginConfig)):
            raise PluginError(
                f"{kind} plugin {name!r}: config must be a dataclass subclassing PluginConfig"
            )
        key = (kind, name)
        previous = _state.plugins.get(key)
        if previous is not None:
            same = previous.cls is not None and (
                previous.cls.__module__,
                previous.cls.__qualname__,
            ) == (cls.__module__, cls.__qualname__)
            if not same:  # neither is used: which one a job got would depend on load order
                _state.clashes.setdefault(key, [f"{previous.module} ({previous.source})"])
                _state.clashes[key].append(f"{cls.__module__} ({_state.source})")
                return cls
        # a built-in imported directly (before discovery) is still a built-in
        builtin = cls.__module__.startswith(BUILTIN_PACKAGE + ".")
        _state.plugins[key] = PluginInfo(
            kind=kind, name=name, source="built-in" if builtin else _state.source,
            module=cls.__module__,
            cls=cls, config=config,
        )
        _store_config(kind, name, config)
        return cls

    return decorator


def register_world(name: str, config: type[PluginConfig]) -> Callable[[type], type]:
    return register("world", name, config)


def register_codec(name: str, config: type[PluginConfig]) -> Callable[[type], type]:
    return register("codec", name, config)


def register_channel(name: str, config: type[PluginConfig]) -> Callable[[type], type]:
    return register("channel", name, config)


def register_agent(name: str, config: type[PluginConfig]) -> Callable[[type], type]:
    return register("agent", name, config)


_unstored: list[tuple[str, str, type[PluginConfig]]] = []  # registered before Hydra loaded


def _store_config(kind: str, name: str, config: type[PluginConfig]) -> None:
    _unstored.append((kind, name, config))
    if "hydra.core.config_store" in sys.modules:
        store_configs()


def store_configs() -> None:
    """Put every registered plugin's config into Hydra's ConfigStore (group = kind)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    while _unstored:
        kind, name, config = _unstored.pop(0)
        store.store(group=kind, name=name, node=config(name=name))


# --------------------------------------------------------------------------- discovery


def _import(module: str, source: str, kind_hint: str) -> None:
    before = len(_state.plugins)
    previous, _state.source = _state.source, source
    try:
        importlib.import_module(module)
    except Exception as exc:  # a broken plugin must not take the others down
        _state.broken.append(
            PluginInfo(
                kind=kind_hint, name=module.rsplit(".", 1)[-1], source=source, module=module,
                status="broken", error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                where=_where(exc),
            )
        )
    else:
        if len(_state.plugins) == before and module not in _state.empty_modules:
            already = any(
                p.module == module or p.module.startswith(module + ".")
                for p in _state.plugins.values()
            )
            if not already:
                _state.empty_modules.append(module)
    finally:
        _state.source = previous


def _where(exc: BaseException) -> str:
    """``file:line`` of what failed in an import: the syntax error's, else the innermost
    frame's."""
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{exc.filename}:{exc.lineno}"
    frames = traceback.extract_tb(exc.__traceback__)
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""


def _kind_of_folder(folder: str) -> str:
    stem = folder.rstrip("s")
    return stem if stem in KINDS else "unknown"


def _load_builtins() -> None:
    try:
        package = importlib.import_module(BUILTIN_PACKAGE)
    except ImportError:
        return
    for sub in pkgutil.iter_modules(package.__path__):
        if not sub.ispkg:
            continue
        kind_pkg = importlib.import_module(f"{BUILTIN_PACKAGE}.{sub.name}")
        for mod in sorted(pkgutil.iter_modules(kind_pkg.__path__), key=lambda m: m.name):
            if mod.name.startswith(("_", "test_")):
                continue
            _import(f"{kind_pkg.__name__}.{mod.name}", "built-in", _kind_of_folder(sub.name))


def _builtin_dirs() -> list[Path]:
    package = sys.modules.get(BUILTIN_PACKAGE)
    return [Path(p).resolve() for p in getattr(package, "__path__", [])]


def _load_folder(folder: Path) -> None:
    """Import every ``*.py`` of ``folder`` and of its kind sub-folders as top-level modules.

    Putting the folder itself on ``sys.path`` (rather than loading files under a
    synthetic name) is what lets joblib workers unpickle the plugin classes; adding it
    to ``PYTHONPATH`` too does the same for launchers that start fresh interpreters
    (submitit, SLURM).
    """
    folder = folder.expanduser().resolve()
    source = f"folder {folder}"
    if any(folder == d or d in folder.parents for d in _builtin_dirs()):
        return  # already loaded as built-ins; importing it again would register twice
    if not folder.is_dir():
        _state.broken.append(
            PluginInfo(
                kind="unknown", name=folder.name, source=source, module="", status="broken",
                error=f"NotADirectoryError: plugin folder {folder} does not exist",
                where=str(folder),
            )
        )
        return
    roots = [folder] + [folder / f"{k}s" for k in KINDS if (folder / f"{k}s").is_dir()]
    for root in roots:
        if str(root) not in sys.path:
            sys.path.insert(0, str(root))
        env_path = os.environ.get("PYTHONPATH", "").split(os.pathsep)
        if str(root) not in env_path:
            os.environ["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, env_path)])
        kind_hint = _kind_of_folder(root.name) if root != folder else "unknown"
        for file in sorted(root.glob("*.py")):
            if file.name.startswith(("_", "test_")):
                continue
            clash = sys.modules.get(file.stem)
            if clash is not None and Path(getattr(clash, "__file__", "") or "") != file:
                _state.broken.append(
                    PluginInfo(
                        kind=kind_hint, name=file.stem, source=source, module=file.stem,
                        status="broken",
                        error=f"ImportError: {file} has the same module name as "
                        f"{getattr(clash, '__file__', clash)}; rename the file",
                    )
                )
                continue
            _import(file.stem, source, kind_hint)


def _load_entry_points() -> None:
    every = metadata.entry_points()  # one scan of the installed distributions for all kinds
    for kind in KINDS:
        for ep in every.select(group=f"tocd_bench.{kind}s"):
            source = f"entry point {ep.dist.name if ep.dist else ep.value}"
            before = len(_state.plugins)
            previous, _state.source = _state.source, source
            try:
                ep.load()
            except Exception as exc:
                _state.broken.append(
                    PluginInfo(
                        kind=kind, name=ep.name, source=source, module=ep.value, status="broken",
                        error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                    )
                )
            else:
                if len(_state.plugins) == before:
                    _state.empty_modules.append(ep.value)
            finally:
                _state.source = previous


def plugin_folders(extra: Iterable[str | os.PathLike] = ()) -> list[Path]:
    """Drop-in folders in search order: config paths, ``TOCD_PLUGIN_PATH``, ``./tocd_plugins``."""
    folders = [Path(p) for p in extra]
    env = os.environ.get(PATH_ENV, "")
    folders += [Path(p) for p in env.split(os.pathsep) if p]
    if Path(DROPIN_DEFAULT).is_dir():
        folders.append(Path(DROPIN_DEFAULT))
    return folders


def discover(extra_paths: Iterable[str | os.PathLike] = ()) -> None:
    """Load every plugin source once; calling again only loads new folders."""
    if "builtins" not in _state.loaded_sources:
        _state.loaded_sources.add("builtins")
        _load_builtins()
        _load_entry_points()
    for folder in plugin_folders(extra_paths):
        key = str(folder.expanduser().resolve())
        if key not in _state.loaded_sources:
            _state.loaded_sources.add(key)
            _load_folder(folder)


# --------------------------------------------------------------------------- lookup


def list_plugins(kind: str | None = None, include_broken: bool = True) -> list[PluginInfo]:
    """Registered plugins (and broken modules), sorted by kind then name."""
    if kind is not None and kind not in KINDS:
        raise PluginError(f"unknown plugin kind {kind!r}; choose from {', '.join(KINDS)}")
    rows = [p if (p.kind, p.name) not in _state.clashes else dataclasses.replace(
                p, cls=None, status="broken", error=_clash((p.kind, p.name)))
            for p in _state.plugins.values() if kind in (None, p.kind)]
    if include_broken:
        rows += [p for p in _state.broken if kind in (None, p.kind, "unknown")]
    order = list(KINDS) + ["unknown"]
    return sorted(rows, key=lambda p: (order.index(p.kind), p.name))


def modules_without_plugins() -> list[str]:
    """Modules found in plugin sources that registered nothing."""
    return list(_state.empty_modules)


def names(kind: str) -> list[str]:
    return sorted(n for (k, n) in _state.plugins if k == kind)


def _clash(key: tuple[str, str]) -> str:
    return (f"{key[0]} plugin {key[1]!r} is defined twice: in "
            f"{' and in '.join(_state.clashes[key])}; rename one")


def get(kind: str, name: str) -> PluginInfo:
    """The entry for ``(kind, name)``; raises :class:`PluginError` listing the choices, or
    naming both definitions of a name defined twice (neither is used)."""
    if (kind, name) in _state.clashes:
        raise PluginError(_clash((kind, name)))
    info = _state.plugins.get((kind, name))
    if info is not None:
        return info
    broken = [b for b in _state.broken if b.name == name and b.kind in (kind, "unknown")]
    if broken:
        last = broken[0].error.split("\n", 1)[0]
        raise PluginError(
            f"{kind} plugin {name!r} failed to import ({last}); fix {broken[0].module}"
        )
    available = names(kind)
    hint = did_you_mean(name, available)
    # it may be in a module that failed to import, or in a folder that is not there
    others = [f"{b.where or b.module} ({b.error.split(chr(10), 1)[0]})" for b in _state.broken
              if b.kind in (kind, "unknown")]
    unloaded = f"; not loaded: {'; '.join(others)}" if others else ""
    raise PluginError(
        f"unknown {kind} {name!r}{hint}; available: {', '.join(available) or 'none'}{unloaded}"
    )


def check_settings(kind: str, info: PluginInfo, keys: Iterable[Any]) -> None:
    """Refuse a key that ``info``'s config does not have (a misspelt setting is never
    silently left at its default)."""
    assert info.config is not None
    known = [f.name for f in dataclasses.fields(info.config)]
    shown = ", ".join(k for k in known if k != "name")
    for key in keys:
        if key not in known:
            raise PluginError(
                f"{kind} {info.name!r} has no setting {key!r}{did_you_mean(str(key), known)}; "
                + (f"its settings: {shown}" if shown else "it has no settings")
            )


def create(kind: str, cfg: Any, **kwargs: Any) -> Plugin:
    """Build the plugin that ``cfg`` names.

    Parameters
    ----------
    kind : str
        Plugin kind.
    cfg : PluginConfig | omegaconf.DictConfig | str
        A config with a ``name`` field, or just the plugin name (default config).
    """
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, str):
        info = get(kind, cfg)
        assert info.config is not None
        cfg = info.config(name=cfg)
    elif isinstance(cfg, DictConfig):
        info = get(kind, cfg.name)
        assert info.config is not None
        check_settings(kind, info, list(cfg.keys()))
        merged = OmegaConf.merge(OmegaConf.structured(info.config), cfg)
        cfg = OmegaConf.to_object(merged)
    else:
        info = get(kind, cfg.name)
    assert info.cls is not None
    return info.cls(cfg, **kwargs)
