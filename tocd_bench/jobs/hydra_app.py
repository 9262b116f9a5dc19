"""Driving Hydra from a Typer command: one job (``run``) or a sweep (``multirun``).

We call Hydra's ``Hydra`` object directly instead of ``@hydra.main`` so that
configuration errors reach us as exceptions (turned into one-line messages)
instead of being printed and ``sys.exit``-ed inside Hydra. Hydra is pinned to
1.3.*, whose private API this relies on.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from tocd_bench.contract import registry

CONFIG_MODULE = "pkg://tocd_bench.config"
PLUGIN_KINDS = tuple(registry.KINDS)


def parse_overrides(overrides: Sequence[str]) -> list[Any]:
    """Hydra's own parse of the overrides; a syntax error raises with the bad override named."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_overrides(list(overrides))


def _values(override: Any) -> list[Any]:
    if override.is_sweep_override():
        return list(override.sweep_iterator())
    return [override.value()]


def plugin_paths(overrides: Sequence[str]) -> list[str]:
    """The drop-in plugin folders ``plugins.paths=[...]`` names (every value of a sweep)."""
    extra: list[str] = []
    for ov in parse_overrides(overrides):
        if ov.key_or_group == "plugins.paths":
            for value in _values(ov):
                extra += [str(v) for v in (value if isinstance(value, list) else [value])]
    return extra


def prepare(overrides: Sequence[str], config_name: str = "run", multirun: bool = False) -> None:
    """Load plugins (including ``plugins.paths=[...]`` folders), check plugin choices,
    then every job's settings (:mod:`tocd_bench.jobs.overrides`).

    Runs before Hydra composes anything, so that drop-in plugins' configs are in
    the ConfigStore and an unknown plugin name fails with the list of choices.
    """
    from tocd_bench.config import schema
    from tocd_bench.jobs import overrides as job_overrides

    schema.store()
    parsed = parse_overrides(overrides)
    registry.discover(plugin_paths(overrides))
    for ov in parsed:
        if ov.key_or_group in PLUGIN_KINDS and not ov.is_delete():
            for name in _values(ov):
                registry.get(ov.key_or_group, str(name))
    job_overrides.check(overrides, config_name, multirun)


def launch(
    task: Callable[[Any], Any],
    overrides: Sequence[str],
    multirun: bool,
    config_name: str = "run",
) -> list[Any]:
    """Run ``task`` as one Hydra job or as a sweep; returns the jobs' return values.

    Exceptions raised by a single job propagate; in a sweep the task is expected
    to catch its own failures (record them) so that the other points still run.
    """
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_automatic_config_search_path
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.utils import JobReturn, JobStatus

    from tocd_bench.jobs import overrides as job_overrides
    from tocd_bench.jobs.runner import SWEEP_PID_ENV, FolderBusy

    def guarded(cfg: Any) -> Any:
        # returned, not raised: Hydra would print its own line first
        try:
            return task(cfg)
        except FolderBusy as exc:
            return exc

    prepare(overrides, config_name, multirun)
    os.environ[SWEEP_PID_ENV] = str(os.getpid())
    hydra_overrides = job_overrides.for_hydra(overrides, multirun)
    GlobalHydra.instance().clear()
    search_path = create_automatic_config_search_path(None, None, CONFIG_MODULE)
    hydra = Hydra.create_main_hydra2(task_name="tocd-bench", config_search_path=search_path)
    try:
        if multirun:
            batches = hydra.multirun(
                config_name=config_name, task_function=guarded,
                overrides=[*hydra_overrides, "hydra.mode=MULTIRUN"],
            )
            returns: list[JobReturn] = [r for batch in batches for r in batch]
        else:
            returns = [
                hydra.run(
                    config_name=config_name, task_function=guarded,
                    overrides=[*hydra_overrides, "hydra.mode=RUN"],
                )
            ]
        for r in returns:
            if r.status == JobStatus.FAILED:  # re-raise quietly (JobReturn would print first)
                raise r._return_value
        busy = [r._return_value for r in returns if isinstance(r._return_value, FolderBusy)]
        if busy:
            raise busy[0]
        return [r._return_value for r in returns]
    finally:
        GlobalHydra.instance().clear()


def compose(overrides: Sequence[str], config_name: str = "run") -> Any:
    """The job config ``overrides`` make (a DictConfig), checked as a job's would be."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    prepare(overrides, config_name)
    with initialize_config_module("tocd_bench.config", version_base="1.3"):
        return hydra_compose(config_name, list(overrides))


def show_config(overrides: Sequence[str], config_name: str = "run") -> str:
    """The composed job config as YAML (``tocd-bench run --cfg``)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(compose(overrides, config_name))
