"""Every job of a command line checked against its own config before any job runs.

Hydra composes a sweep's first config with the default plugins, so a setting of a
plugin chosen only by the sweep (``-m codec=jpeg,bpg codec.target_ratio=0.25``) fails
there against the default codec; and ``+key=value`` opens any config to keys its schema
does not have (``+codec.qualty=50`` would run at the default quality). Here each job's
plugin choices are composed on their own and each setting is applied to that config: a
key the schema lacks is refused with or without ``+``, with the closest key and the list
of settings; a value of the wrong type is refused with the key, the value and the type.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from tocd_bench.contract import registry
from tocd_bench.errors import did_you_mean

PLUGIN_KINDS = tuple(registry.KINDS)
CONFIG_MODULE = "tocd_bench.config"


class OverrideError(ValueError):
    """A command-line override that no job of the run can use; one line."""


def job_overrides(parsed: Sequence[Any]) -> list[list[str]]:
    """The overrides of each job a sweep makes (Hydra's own expansion, in launch order)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    return BasicSweeper.split_arguments(list(parsed), None)[0]


def check(overrides: Sequence[str], config_name: str, multirun: bool) -> None:
    """Raise :class:`OverrideError` for the first override some job cannot use.

    Hydra's own overrides (``hydra.*``, ``hydra/launcher=...``) are left to Hydra.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    task = [o for o in parser.parse_overrides(list(overrides)) if not o.is_hydra_override()]
    jobs = job_overrides(task) if multirun else [[o.input_line for o in task]]
    GlobalHydra.instance().clear()
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        groups = set(GlobalHydra.instance().config_loader().list_groups(""))
        bases: dict[tuple[str, ...], Any] = {}
        for job in jobs:
            parsed = parser.parse_overrides(job)
            choices = tuple(o.input_line for o in parsed if _is_group(o, groups))
            if choices not in bases:
                bases[choices] = compose(config_name, list(choices))
            cfg = bases[choices].copy()
            for ov in parsed:
                if not _is_group(ov, groups):
                    _apply(cfg, ov, choices if multirun else ())


def for_hydra(overrides: Sequence[str], multirun: bool) -> list[str]:
    """``overrides`` as Hydra should get them: in a sweep, each plugin setting becomes a
    one-value sweep (``codec.target_ratio=choice(0.25)``), which Hydra leaves out of the
    first config (composed with the default plugins) and hands to each job as written."""
    if not multirun:
        return list(overrides)
    from hydra.core.override_parser.overrides_parser import OverridesParser

    out = []
    for ov in OverridesParser.create().parse_overrides(list(overrides)):
        plain = not (ov.is_sweep_override() or ov.is_delete() or ov.is_hydra_override())
        if plain and ov.key_or_group.split(".")[0] in PLUGIN_KINDS and "." in ov.key_or_group:
            out.append(f"{ov.get_key_element()}=choice({ov.get_value_element_as_str()})")
        else:
            out.append(ov.input_line)
    return out


def _is_group(ov: Any, groups: set[str]) -> bool:
    key = ov.key_or_group
    return "/" in key or key in groups or ov.package is not None


def _apply(cfg: Any, ov: Any, job: tuple[str, ...]) -> None:
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if ov.is_delete():
        return  # Hydra's own message names the key
    key, adding = ov.key_or_group, ov.is_add() or ov.is_force_add()
    in_job = f" (in the job {' '.join(job)})" if job else ""
    parts = key.split(".")
    node = cfg
    for depth, part in enumerate(parts):
        if not isinstance(node, DictConfig):
            raise OverrideError(f"{ov.input_line}: {'.'.join(parts[:depth])} is a value, "
                                f"not a group of settings{in_job}")
        if part not in node:
            if adding and not _has_schema(node):
                return  # a free-form mapping: `+` adds what it likes
            raise OverrideError(_unknown(ov.input_line, cfg, parts[:depth], part) + in_job)
        if depth < len(parts) - 1:
            node = node[part]
    if ov.is_add() and OmegaConf.select(cfg, key) is not None and not isinstance(
            ov.value(), dict | list):
        raise OverrideError(f"{ov.input_line}: {key} is already a setting; drop the +{in_job}")
    try:
        OmegaConf.update(cfg, key, ov.value(), merge=True, force_add=adding)
    except OmegaConfBaseException as exc:
        raise OverrideError(f"{ov.input_line}: {_value_error(exc, key, ov)}{in_job}") from None


def _has_schema(node: Any) -> bool:
    from omegaconf import OmegaConf

    return OmegaConf.get_type(node) not in (dict, None)


def _unknown(line: str, cfg: Any, parents: list[str], key: str) -> str:
    node = cfg
    for part in parents:
        node = node[part]
    known = [str(k) for k in node]
    if not parents:
        where = "the config"
    elif len(parents) == 1 and parents[0] in PLUGIN_KINDS and "name" in node:
        where = f"{parents[0]} {node.name!r}"
    else:
        where = ".".join(parents)
    shown = ", ".join(k for k in known if k != "name")
    return (f"{line}: {where} has no setting {key!r}{did_you_mean(key, known)}; "
            + (f"its settings: {shown}" if shown else "it has no settings"))


def _value_error(exc: BaseException, key: str, ov: Any) -> str:
    """OmegaConf's first line (it names the value and the type), never its unfilled
    ``$VALUE`` template."""
    text = str(getattr(exc, "msg", "") or exc).strip().splitlines()
    first = text[0] if text else ""
    if not first or "$" in first:
        value = ov.value()
        first = f"{key} cannot take {value!r} of type {type(value).__name__}"
    return first
