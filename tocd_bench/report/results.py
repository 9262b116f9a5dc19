"""Result records: one JSON file per job, written atomically, read back in bulk, aggregated.

A job writes ``record.json`` in its output folder::

    {"schema": 1, "kind": "drive", "status": "ok" | "failed" | "interrupted", "error": str | null,
     "config": {...resolved config...}, "choices": {"world": .., "codec": .., ...},
     "overrides": [...], "versions": {...}, "git_commit": str | null, "seeds": {...},
     "episodes": [{"town", "route", "weather", "repetition", "seed", "driving_score",
                   "route_completion", "infraction_penalty", "infractions": {kind: count},
                   "infraction_list": [...], "outside_lane_fraction", "termination",
                   "slots", "wall_time_s", ...}],
     "summary": {...}}

The metrics aggregated per record kind are defined once, in :data:`RECORD_KINDS`;
tables read their columns from there. ``link`` records (``tocd-bench link``) hold one
row per weather in ``episodes`` (``weather``, ``frames``, ``psnr``, ``ssim``, ``ratio``,
``block_error_rate``, ``frame_failure_rate``, ``decode_failure_rate``, ...; see
:mod:`tocd_bench.jobs.linklevel`).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

SCHEMA = 1
RECORD_NAME = "record.json"


@dataclass(frozen=True)
class Metric:
    """One per-episode metric averaged over episodes.

    Parameters
    ----------
    key : str
        Episode field; the aggregate is ``<key>_mean`` (and ``<key>_ci95`` if ``ci``).
    header : str
        Column title in tables.
    digits : int
        Decimals shown in tables.
    higher_is_better : bool
        Ranking direction when sorting by it.
    ci : bool
        Also report the half-width of the 95 % confidence interval of the mean.
    """

    key: str
    header: str
    digits: int = 1
    higher_is_better: bool = True
    ci: bool = False


@dataclass(frozen=True)
class RecordKind:
    """What a record kind aggregates: the ranking metric first, then the others.

    ``counts`` names the episode field holding ``{name: count}`` dicts that are summed;
    ``count_order`` the order (and short table titles) of the usual names.
    """

    metrics: tuple[Metric, ...]
    counts: str | None = None
    count_order: tuple[tuple[str, str], ...] = ()

    @property
    def primary(self) -> Metric:
        return self.metrics[0]


RECORD_KINDS: dict[str, RecordKind] = {
    "drive": RecordKind(
        metrics=(
            Metric("driving_score", "DS", 1, True, ci=True),
            Metric("route_completion", "RC", 1),
            Metric("infraction_penalty", "IP", 3),
        ),
        counts="infractions",
        count_order=(
            ("collision_pedestrian", "ped"),
            ("collision_vehicle", "veh"),
            ("collision_static", "static"),
            ("red_light", "red"),
            ("stop_sign", "stop"),
            ("outside_route_lanes", "lane"),
            ("route_deviation", "dev"),
            ("blocked", "blocked"),
            ("timeout", "timeout"),
        ),
    ),
    # one "episode" row per weather of the link-level mode (tocd_bench.jobs.linklevel)
    "link": RecordKind(
        metrics=(
            Metric("psnr", "PSNR [dB]", 2),
            Metric("ssim", "SSIM", 4),
            Metric("ratio", "ratio", 4, higher_is_better=False),
            Metric("block_error_rate", "BLER", 4, higher_is_better=False),
            Metric("frame_failure_rate", "FER", 4, higher_is_better=False),
            Metric("decode_failure_rate", "dec. fail", 4, higher_is_better=False),
        ),
        counts="counts",
        count_order=(
            ("frames", "frames"),
            ("lost_frames", "lost"),
            ("blocks", "blocks"),
            ("block_errors", "blk err"),
        ),
    ),
    # one row per training run: its last step and validation (tocd_bench.train.trainer)
    "train": RecordKind(
        metrics=(
            Metric("val_total", "val loss", 4, higher_is_better=False),
            Metric("train_total", "train loss", 4, higher_is_better=False),
            Metric("step", "steps", 0),
        ),
    ),
    # one row per episode the expert drove for a dataset (tocd_bench.data.collect)
    "collect": RecordKind(
        metrics=(
            Metric("slots", "slots", 0),
            Metric("perturbed_slots", "perturbed", 0),
            Metric("driving_score", "expert DS", 1),
            Metric("route_completion", "RC", 1),
        ),
        counts="infractions",
    ),
}


class RecordError(ValueError):
    """A result record that cannot be used; the message names its file."""


class ResultsNotFoundError(FileNotFoundError):
    """A results path that does not exist."""

    def __str__(self) -> str:  # FileNotFoundError's default adds errno noise
        return str(self.args[0])


# ------------------------------------------------------------------ writing


def _jsonable(obj: Any) -> Any:
    """``json.dump`` fallback: numpy values, paths and dataclasses."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return asdict(obj)
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):  # numpy arrays and scalars, without importing numpy
        return obj.tolist()
    raise TypeError(f"cannot store {type(obj).__name__} in a result record")


def _finite(obj: Any) -> Any:
    """Non-finite floats as strings ("nan", "inf"): strict JSON has no NaN, and a bad
    config value (``channel.snr_db=nan``) must still be recorded with the failure."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def atomic_write(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path.

    The bytes go to a temporary file in the same folder, are flushed to disk, and
    replace the target in one ``os.replace``: a reader sees the old file or the new
    one, never a part; a failure leaves no temporary file behind.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o644)  # results and datasets are for sharing (mkstemp makes 0600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_npz(path: str | os.PathLike[str], arrays: dict[str, Any]) -> Path:
    """Write ``arrays`` (name -> numpy array) to ``path`` as a compressed .npz, atomically."""
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return atomic_write(path, buffer.getvalue())


def to_json(obj: Any, indent: int | None = None, strict: bool = True) -> str:
    """``obj`` as JSON, numpy values as lists or numbers. ``strict``: non-finite floats
    as strings (see :func:`_finite`); else as Python's ``NaN``/``Infinity``, which
    :func:`json.loads` reads back as floats."""
    if not strict:
        return json.dumps(obj, default=_jsonable, indent=indent)
    plain = json.loads(json.dumps(obj, default=_jsonable))
    return json.dumps(_finite(plain), indent=indent, allow_nan=False)


def write_record(folder: str | os.PathLike[str], record: dict[str, Any]) -> Path:
    """Write ``record`` to ``folder/record.json`` atomically; returns the file path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text = to_json(record, indent=1) + "\n"
    return atomic_write(folder / RECORD_NAME, text.encode("utf-8"))


STATUSES = ("ok", "failed", "interrupted")


def make_record(
    *,
    kind: str = "drive",
    status: str = "ok",
    error: str | None = None,
    config: dict[str, Any] | None = None,
    choices: dict[str, str] | None = None,
    overrides: Sequence[str] = (),
    seeds: dict[str, Any] | None = None,
    episodes: Sequence[dict[str, Any]] = (),
    versions: dict[str, str | None] | None = None,
    git: str | None = None,
) -> dict[str, Any]:
    """A record in the schema above, with versions, git commit and summary filled in.

    ``versions`` adds to (and overrides) :func:`collect_versions`, e.g. plugin versions;
    ``git`` defaults to :func:`git_commit` of the installed package.
    """
    if status not in STATUSES:
        raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
    episodes = list(episodes)
    return {
        "schema": SCHEMA,
        "kind": kind,
        "status": status,
        "error": error,
        "config": config or {},
        "choices": choices or {},
        "overrides": list(overrides),
        "versions": {**collect_versions(), **(versions or {})},
        "git_commit": git if git is not None else git_commit(),
        "seeds": seeds or {},
        "episodes": episodes,
        "summary": summarise(episodes, kind),
    }


_VERSIONED = ("tocd-bench", "numpy", "pymunk", "hydra-core", "omegaconf", "opencv-python-headless")


def collect_versions(packages: Iterable[str] = _VERSIONED) -> dict[str, str | None]:
    """Python and package versions from installed metadata (nothing is imported).

    A package that is not installed maps to ``None``.
    """
    import platform
    from importlib import metadata

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def git_commit(path: str | os.PathLike[str] | None = None, timeout: float = 5.0) -> str | None:
    """The commit checked out at ``path`` (default: this package's folder), ``None`` if none.

    A tree with uncommitted changes gets a ``-dirty`` suffix, so a record never
    claims a commit it was not run from.
    """
    import subprocess

    cwd = Path(path) if path is not None else Path(__file__).resolve().parent
    if path is None and "site-packages" in cwd.parts:
        return None  # an installed copy: a surrounding repository says nothing about it
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return commit + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


# ------------------------------------------------------------------ reading


def read_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load one record file; raises :class:`RecordError` naming the file if it is unusable.

    The returned dict carries the file path under ``"_path"``.
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordError(f"corrupt result record {path}: {exc}") from exc
    if not isinstance(record, dict) or not isinstance(record.get("schema"), int):
        raise RecordError(f"corrupt result record {path}: not a tocd-bench record")
    if record["schema"] > SCHEMA:
        raise RecordError(
            f"result record {path} has schema {record['schema']}; this tocd-bench reads "
            f"up to {SCHEMA}: upgrade tocd-bench"
        )
    record["_path"] = str(path)
    return record


def read_drive_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The driving record at ``path`` (a ``tocd-bench run``'s record.json), its ``episodes``
    a list of rows; raises :class:`RecordError` for an unusable file or another record kind."""
    record = read_record(path)
    if record.get("kind") != "drive" or not isinstance(record.get("episodes"), list):
        raise RecordError(f"{path} holds no driving episodes: give the record.json of a "
                          "`tocd-bench run`")
    return record


def find_records(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Record files under ``paths`` (files are taken as they are, folders searched recursively).

    Raises :class:`ResultsNotFoundError` for a path that does not exist.
    """
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise ResultsNotFoundError(f"results path not found: {p}")
        found.extend([p] if p.is_file() else sorted(p.rglob(RECORD_NAME)))
    seen: set[Path] = set()
    return [f for f in found if not (f.resolve() in seen or seen.add(f.resolve()))]


def read_records(
    paths: Iterable[str | os.PathLike[str]],
    on_error: Callable[[RecordError], None] | None = None,
) -> list[dict[str, Any]]:
    """All records under ``paths``, in path order.

    A corrupt record raises :class:`RecordError` (one line, with its path), unless
    ``on_error`` is given: then it is passed the error and the record is skipped.
    """
    records = []
    for path in find_records(paths):
        try:
            records.append(read_record(path))
        except RecordError as exc:
            if on_error is None:
                raise
            on_error(exc)
    return records


def unfinished(paths: Iterable[str | os.PathLike[str]],
               records: Sequence[dict[str, Any]]) -> list[tuple[Path, str, str]]:
    """Jobs under ``paths`` that did not finish, as ``(folder, state, reason)``: each record
    whose status is not ``ok`` (``interrupted`` or ``failed``, with its error), and each
    episode journal (``partial/``, a job stopped before its record) with no record beside it.
    """
    out = []
    for rec in records:
        if rec.get("status") != "ok":
            state = "interrupted" if rec.get("status") == "interrupted" else "failed"
            out.append((Path(rec["_path"]).parent, state, str(rec.get("error") or "")))
    recorded = {Path(rec["_path"]).parent.resolve() for rec in records}
    for p in map(Path, paths):
        for job in sorted(p.rglob("partial/job.json")) if p.is_dir() else []:
            folder = job.parent.parent
            if folder.resolve() not in recorded:
                kept = sum(1 for f in job.parent.glob("*.json") if f.name != job.name)
                out.append((folder, "partial", f"{kept} episodes kept, no record: run the "
                                               "same command again to finish it"))
    return out


# ------------------------------------------------------------------ statistics

# Two-sided 95 % quantiles of Student's t, df = 1..30.
_T975 = (
    12.7062047,
    4.3026527,
    3.1824463,
    2.7764451,
    2.5705818,
    2.4469119,
    2.3646243,
    2.3060041,
    2.2621572,
    2.2281389,
    2.2009852,
    2.1788128,
    2.1603687,
    2.1447867,
    2.1314495,
    2.1199053,
    2.1098156,
    2.1009220,
    2.0930241,
    2.0859634,
    2.0796138,
    2.0738731,
    2.0686576,
    2.0638986,
    2.0595386,
    2.0555294,
    2.0518305,
    2.0484071,
    2.0452296,
    2.0422725,
)
_Z975 = 1.959963984540054


def t975(df: int) -> float:
    """Student's t quantile at 0.975 for ``df`` degrees of freedom (>= 1).

    Tabulated up to 30; beyond, the Cornish-Fisher expansion (error < 1e-6 there).
    """
    if df < 1:
        raise ValueError("t975 needs df >= 1")
    if df <= len(_T975):
        return _T975[df - 1]
    z = _Z975
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def mean_ci95(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and half-width of its 95 % confidence interval (Student t; 0 for one value).

    ``(None, None)`` for no values.
    """
    n = len(values)
    if n == 0:
        return None, None
    mean = math.fsum(values) / n
    if n == 1:
        return mean, 0.0
    var = math.fsum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, t975(n - 1) * math.sqrt(var / n)


def summarise(episodes: Sequence[dict[str, Any]], kind: str = "drive") -> dict[str, Any]:
    """Aggregate episode rows of a record ``kind``.

    For ``drive``: ``driving_score_mean``, ``driving_score_ci95``,
    ``route_completion_mean``, ``infraction_penalty_mean`` (``None`` without
    episodes), ``episodes`` (count), ``infractions`` (counts summed per name) and
    ``link_counts`` (frames sent, failed, decoded damaged, summed).
    For ``link``: ``psnr_mean``, ``ssim_mean``, ``ratio_mean``, ``block_error_rate_mean``,
    ``frame_failure_rate_mean``, ``decode_failure_rate_mean`` (means over the weather
    rows, each of which holds as many frames), ``episodes`` (weathers) and ``counts``
    (frames, lost frames, blocks, block errors, summed).
    """
    spec = RECORD_KINDS.get(kind)
    if spec is None:
        raise ValueError(f"unknown record kind {kind!r}; choose from {sorted(RECORD_KINDS)}")
    summary: dict[str, Any] = {}
    for m in spec.metrics:
        values = [float(e[m.key]) for e in episodes if e.get(m.key) is not None]
        mean, ci = mean_ci95(values)
        summary[m.key + "_mean"] = mean
        if m.ci:
            summary[m.key + "_ci95"] = ci
    summary["episodes"] = len(episodes)
    if spec.counts:
        totals = {name: 0 for name, _ in spec.count_order}
        for e in episodes:
            for name, count in (e.get(spec.counts) or {}).items():
                totals[name] = totals.get(name, 0) + int(count)
        summary[spec.counts] = totals
    links = [e["link"] for e in episodes if isinstance(e.get("link"), dict)]
    if links:  # a driving job's frames: how many the link lost, how many came damaged
        summary["link_counts"] = {k: sum(int(link.get(k, 0)) for link in links)
                                  for k in ("frames", "failed_frames", "damaged_frames")}
    return summary
