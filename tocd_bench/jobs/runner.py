"""One driving job: build the plugins a config names, run its protocol, write its record."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tocd_bench.contract import Delay, World, registry
from tocd_bench.errors import Interrupted, one_line, sigterm_interrupts
from tocd_bench.jobs.journal import EpisodeJournal, job_identity
from tocd_bench.link import DigitalLink, LinkConfig
from tocd_bench.loop.closed_loop import ClosedLoop
from tocd_bench.loop.score import ScoreConfig
from tocd_bench.report.results import git_commit, make_record, write_npz, write_record

LOCK = ".job.lock"  # in a job's output folder while a run writes it


class FolderBusy(RuntimeError):
    """Another run is writing this job's output folder, or finished another job there:
    the job stops before it writes anything."""


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold ``folder``'s job lock (an exclusive ``flock`` on :data:`LOCK`, released when the
    process ends, however it ends) or raise :class:`FolderBusy` at once, before anything in
    the folder is written: a second run never mixes its records with the first's."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK, "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "?"
            raise FolderBusy(f"{folder} is being written by another run (pid {holder}): wait "
                             "for it, or give this one another hydra.run.dir") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def to_dataclass(cls: type, node: Any) -> Any:
    """A typed dataclass instance from a config node (checked against ``cls``)."""
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), node))


def episodes_of(cfg: DictConfig, world: World) -> list[dict[str, Any]]:
    """The protocol's episodes, each validated by the world before any runs."""
    ev = cfg.eval
    towns = list(ev.towns) if ev.towns is not None else world.towns("test")
    weathers = list(ev.weathers) if ev.weathers is not None else world.weathers()
    if ev.repetitions < 1:
        raise ValueError(f"eval.repetitions must be >= 1, got {ev.repetitions}")
    plan = []
    if ev.sections is not None:
        if ev.towns is not None or ev.routes is not None:
            raise ValueError("eval.sections replaces eval.towns and eval.routes; set one")
        for sec in ev.sections:
            span = [float(sec.start), float(sec.end)]
            for weather in weathers:
                world.validate({"town": sec.town, "route": int(sec.route), "weather": weather,
                                "span": span})
                plan += [{"town": sec.town, "route": int(sec.route), "weather": weather,
                          "repetition": rep, "span": span} for rep in range(ev.repetitions)]
        return plan
    for town in towns:
        world.validate({"town": town, "route": None, "weather": weathers[0]})
        routes = list(ev.routes) if ev.routes is not None else world.routes(town)
        for route in routes:
            for weather in weathers:
                world.validate({"town": town, "route": route, "weather": weather})
                for rep in range(ev.repetitions):
                    plan.append({"town": town, "route": route, "weather": weather,
                                 "repetition": rep})
    return plan


def _plugin_versions(cfg: DictConfig, built: dict[str, Any]) -> dict[str, dict[str, str]]:
    out = {}
    for kind, plugin in built.items():
        info = registry.get(kind, cfg[kind].name)
        out[kind] = {"name": info.name, "source": info.source, "module": info.module,
                     "version": plugin.version()}
    return out


@dataclass
class Job:
    """One Hydra job's output: what its body fills in, written as the record whatever happens.

    Parameters
    ----------
    kind : str
        Record kind (a key of :data:`tocd_bench.report.results.RECORD_KINDS`).
    out : Path
        The job's output folder.
    progress : bool
        Whether the body may draw progress bars (not in joblib workers, whose
        bars would interleave).
    choices : dict[str, str]
        Plugin name per kind.
    seeds : dict[str, int]
        Base seeds of the job, by config key.
    """

    kind: str
    out: Path
    progress: bool
    choices: dict[str, str]
    seeds: dict[str, int]
    episodes: list[dict[str, Any]] = field(default_factory=list)
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # per-frame series
    versions: dict[str, Any] = field(default_factory=dict)
    labels: dict[str, str] = field(default_factory=dict)  # plugin labels (backend in use)
    extra: dict[str, Any] = field(default_factory=dict)  # more top-level record keys
    # run once the record of a successful job is written (e.g. dropping what it supersedes)
    on_success: list[Callable[[], None]] = field(default_factory=list)
    # the code that ran: read at the start, as a commit made during a long job is not it
    git_commit: str | None = None
    # the folder already holds this job's finished record: leave it as it is
    finished: bool = False


def run_job(
    cfg: DictConfig, kind: str, seeds: dict[str, int], body: Callable[[DictConfig, Job], None]
) -> str:
    """Run ``body(cfg, job)`` as a Hydra task and write its record; returns the output folder.

    A failure is recorded (``status: failed`` with a one-line error, and the
    episodes finished so far) rather than raised, so the other points of a sweep
    run; the CLI reports it. With ``--debug`` it re-raises after recording. Ctrl-C
    (or SIGTERM) records the job as ``interrupted``, says how to go on, and goes on up.
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    job = Job(
        kind=kind,
        out=Path(hydra_cfg.runtime.output_dir),
        progress=bool(cfg.progress) and not (
            multirun and "joblib" in str(hydra_cfg.launcher.get("_target_", ""))
        ),
        choices={k: str(cfg[k].name) for k in registry.KINDS},
        seeds=seeds,
        git_commit=git_commit(),
    )
    error: str | None = None
    started = time.perf_counter()
    leave_with_the_sweep()
    with folder_lock(job.out), sigterm_interrupts():
        try:
            body(cfg, job)
        except FolderBusy:
            raise
        except KeyboardInterrupt as exc:
            how = exc.how if isinstance(exc, Interrupted) else "Ctrl-C"
            _write(job, cfg, hydra_cfg, f"interrupted ({how})", started, "interrupted")
            print(f"interrupted: {job.out} keeps the {len(job.episodes)} episodes it finished;"
                  " run the same command again to go on from there", file=sys.stderr)
            raise
        except Exception as exc:
            error = one_line(exc)
            if os.environ.get("TOCD_DEBUG") == "1" or os.environ.get("HYDRA_FULL_ERROR") == "1":
                _write(job, cfg, hydra_cfg, error, started)
                raise
        if job.finished:
            return str(job.out)
        _write(job, cfg, hydra_cfg, error, started)
        if error is None:
            for action in job.on_success:
                action()
    return str(job.out)


def build_plugins(cfg: DictConfig, job: Job) -> dict[str, Any]:
    """The plugins ``cfg`` names (drop-in folders loaded first); records their versions."""
    registry.discover(list(cfg.plugins.paths))
    built = {kind: registry.create(kind, cfg[kind]) for kind in registry.KINDS}
    job.versions["plugins"] = _plugin_versions(cfg, built)
    job.labels = {kind: plugin.label for kind, plugin in built.items()}
    return built


def drive_job(cfg: DictConfig) -> str:
    """Hydra task: run the driving protocol of ``cfg``; returns the job's output folder."""
    return run_job(cfg, "drive", {"eval.seed": int(cfg.eval.seed)}, _drive)


def default_identity(cfg: DictConfig) -> dict[str, Any]:
    """The :func:`job_identity` config of ``cfg``'s plugins and schema left at their
    defaults (flattened): what a journal's missing keys are compared with."""
    from tocd_bench.config.schema import RunConfig

    tree = OmegaConf.to_container(OmegaConf.structured(RunConfig))
    for kind in registry.KINDS:
        name = str(cfg[kind].name)
        tree[kind] = OmegaConf.to_container(
            OmegaConf.structured(registry.get(kind, name).config(name=name)))
    return job_identity(tree, {})["config"]


def closed_loop(cfg: DictConfig, built: dict[str, Any]) -> ClosedLoop:
    """The closed loop of a ``tocd-bench run`` config over its ``built`` plugins."""
    return ClosedLoop(
        world=built["world"], codec=built["codec"], channel=built["channel"],
        agent=built["agent"], names={k: str(cfg[k].name) for k in registry.KINDS},
        link=DigitalLink(to_dataclass(LinkConfig, cfg.link)),
        delay=to_dataclass(Delay, cfg.delay),
        failure_policy=cfg.loop.failure_policy,
        score=to_dataclass(ScoreConfig, cfg.score),
        max_slots=cfg.loop.max_slots,
    )


def _drive(cfg: DictConfig, job: Job) -> None:
    built = build_plugins(cfg, job)
    choices = job.choices
    workers = int(cfg.eval.workers)
    if workers < 1:
        raise ValueError(f"eval.workers must be >= 1, got {workers}")
    plan = episodes_of(cfg, built["world"])
    label = f"{choices['agent']} · {choices['codec']} · {choices['channel']}"
    identity = job_identity(OmegaConf.to_container(cfg, resolve=True), job.versions["plugins"])
    if _finished_here(job.out, identity):
        job.finished = True
        print(f"{job.out}: this job finished before; its record stands", file=sys.stderr)
        return
    journal = EpisodeJournal(job.out, identity, plan, job.git_commit, default_identity(cfg))
    done, commits = journal.load()
    if done:
        job.extra["resumed"] = {"episodes": len(done),
                                "git_commits": sorted({str(c) for c in commits})}
        added = ""
        if journal.added_keys:
            job.extra["resumed"]["config_keys_added"] = journal.added_keys
            added = f" (they predate {', '.join(journal.added_keys)}, at the default)"
        print(f"{job.out}: {len(done)} of {len(plan)} episodes were driven before{added}; "
              "going on from there", file=sys.stderr)
    todo = [plan[i] for i in range(len(plan)) if i not in done]
    fresh: Iterator[dict[str, Any]] = iter(())
    if todo and workers == 1:
        loop = closed_loop(cfg, built)
        fresh = (loop.run_episode(**ep, base_seed=int(cfg.eval.seed)) for ep in todo)
    elif todo:
        fresh = _parallel_episodes(cfg, todo, min(workers, len(todo)))
    rows = _in_plan_order(done, fresh, journal)
    try:
        _collect_rows(rows, len(plan), job.episodes, job.frames, job.progress, label)
    finally:  # stopped part-way (Ctrl-C, SIGTERM, an error): cancel the episodes not begun
        # now, not when the traceback is freed (the pool would drive all of them first)
        rows.close()
        getattr(fresh, "close", lambda: None)()
    built["world"].close()
    job.on_success.append(journal.remove)


def _finished_here(folder: Path, identity: dict[str, Any]) -> bool:
    """Whether ``folder`` holds an ``ok`` record of the job ``identity`` names (a sweep run
    again skips it); :class:`FolderBusy` for a finished record of another job, which this
    one would replace."""
    path = folder / "record.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return False  # none, or unreadable: the job runs and writes a new one
    if record.get("kind") != "drive" or record.get("status") != "ok":
        return False
    theirs = job_identity(record.get("config") or {},
                          (record.get("versions") or {}).get("plugins") or {})
    if theirs == identity:
        return True
    raise FolderBusy(f"{folder} holds the finished record of another job (another config or "
                     f"plugin version): give this one another hydra.run.dir, or delete {path} "
                     "to drive it again there")


def _in_plan_order(done: dict[int, dict[str, Any]], fresh: Iterator[dict[str, Any]],
                   journal: EpisodeJournal) -> Iterator[tuple[dict[str, Any], bool]]:
    """Every episode of the plan in order, as ``(row, driven now)``: the journal's rows,
    and between them the ``fresh`` ones, each kept in the journal as it arrives."""
    for index in range(len(journal.plan)):
        if index in done:
            yield done[index], False
        else:
            row = next(fresh)
            journal.add(index, row)
            yield row, True


# The episodes of one job in worker processes: each worker builds the job's plugins once
# (spawned, so it starts from a clean interpreter, imports drop-in plugins itself and
# shares no torch/OpenMP state), then drives episodes; rows come back in plan order, so
# the record is the one a single process writes.
_WORKER: dict[str, Any] = {}


def _worker_init(config: dict[str, Any], parent: int) -> None:
    # a parent killed outright (SIGTERM, SIGKILL) runs no clean-up: leave with it, rather
    # than idle on as an orphan holding a model in memory
    threading.Thread(target=_exit_with, args=(parent,), name="parent-watch",
                     daemon=True).start()
    cfg = OmegaConf.create(config)
    registry.discover(list(cfg.plugins.paths))
    built = {kind: registry.create(kind, cfg[kind]) for kind in registry.KINDS}
    _WORKER.update(loop=closed_loop(cfg, built), seed=int(cfg.eval.seed))


#: the pid of the process that launched a sweep; a job in another process (a joblib or
#: submitit worker) leaves when that one is gone
SWEEP_PID_ENV = "TOCD_SWEEP_PID"
_watching: set[int] = set()


def leave_with_the_sweep() -> None:
    """In a sweep's worker process: exit as soon as the launching process is gone (killed
    outright, it runs no clean-up and its workers would drive on, writing records)."""
    launcher = int(os.environ.get(SWEEP_PID_ENV) or 0)
    if launcher in (0, os.getpid()) or os.getppid() != launcher or launcher in _watching:
        return
    _watching.add(launcher)
    threading.Thread(target=_exit_with, args=(launcher,), name="sweep-watch",
                     daemon=True).start()


def _exit_with(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _worker_episode(ep: dict[str, Any]) -> dict[str, Any]:
    return _WORKER["loop"].run_episode(**ep, base_seed=_WORKER["seed"])


def _parallel_episodes(cfg: DictConfig, plan: list[dict[str, Any]], workers: int
                       ) -> Iterator[dict[str, Any]]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    config = OmegaConf.to_container(cfg, resolve=True)
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_worker_init, initargs=(config, os.getpid())) as pool:
        futures = [pool.submit(_worker_episode, ep) for ep in plan]
        try:
            for future in futures:
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


def _write(job: Job, cfg: DictConfig, hydra_cfg: Any, error: str | None, started: float,
           status: str = "failed") -> None:
    """Write ``frames.npz`` (per-frame series, key ``<episode>/<name>``), then the record."""
    out, frames = job.out, job.frames
    if frames:
        out.mkdir(parents=True, exist_ok=True)
        write_npz(out / "frames.npz", frames)
    record = make_record(
        kind=job.kind, status=status if error else "ok", error=error,
        config=OmegaConf.to_container(cfg, resolve=True), choices=job.choices,
        overrides=list(hydra_cfg.overrides.task), seeds=job.seeds,
        episodes=job.episodes, versions=job.versions, git=job.git_commit,
    )
    record["wall_time_s"] = time.perf_counter() - started
    record["labels"] = job.labels
    record.update(job.extra)
    if frames:
        record["frames_file"] = "frames.npz"
    write_record(out, record)


def _collect_rows(
    rows: Iterator[tuple[dict[str, Any], bool]],
    total: int,
    episodes: list[dict[str, Any]],
    frames: dict[str, np.ndarray],
    show: bool,
    label: str,
) -> None:
    """Append each finished episode's row (its per-frame series into ``frames``) as it
    arrives, so that a failure keeps the episodes driven before it. ``rows`` pairs each
    row with whether it was driven now (the rate counts those only)."""
    from tocd_bench.jobs.progress import progress_bar

    fields = "episodes · {task.fields[rate]:>6.0f} slots/s · DS {task.fields[ds]}"
    with progress_bar(show, fields) as progress:
        task = progress.add_task(label, total=total, rate=0.0, ds="-")
        t0, slots = time.perf_counter(), 0
        for row, driven in rows:
            slots += int(row.get("slots", 0)) if driven else 0
            frames.update({f"{len(episodes)}/{k}": v for k, v in row.pop("frames").items()})
            episodes.append(row)
            mean = sum(e["driving_score"] for e in episodes) / len(episodes)
            progress.update(task, advance=1, ds=f"{mean:5.1f}",
                            rate=slots / max(time.perf_counter() - t0, 1e-9))
