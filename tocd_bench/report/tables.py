"""Ranked tables over result records: one row per configuration.

Records are grouped by the config values that vary across the set (config dicts
flattened to dotted keys, plus the plugin choices ``world``, ``codec``, ``channel``,
``agent``), or by the keys given explicitly. Each row aggregates the episodes of
its group with :func:`tocd_bench.report.results.summarise` and counts the group's failed
jobs. Rows are ranked by the record kind's primary metric (mean driving score for
``drive`` records, mean PSNR for ``link`` records); the metric and count columns come
from :data:`tocd_bench.report.results.RECORD_KINDS`, so a new kind needs no change here.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from tocd_bench.report.results import RECORD_KINDS, RecordKind, summarise

FORMATS = ("rich", "markdown", "csv", "latex", "json")

IGNORED_KEYS = ("hydra", "hydra.*", "progress", "plugins.*", "*.dir", "*_dir", "*.path", "*_path")
"""Dotted config keys that never distinguish configurations (output places, display)."""

_MISSING = "-"


@dataclass
class Group:
    """The records of one configuration and their aggregate."""

    values: dict[str, Any]
    records: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed(self) -> int:
        return sum(r.get("status") != "ok" for r in self.records)


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}, "c": [1, 2], "d": {}}`` -> ``{"a.b": 1, "c": "[1, 2]", "d": "{}"}``.

    Lists and empty dicts become JSON text, so that a key set to ``{}`` stays a column.
    """
    if isinstance(tree, dict) and tree:
        flat: dict[str, Any] = {}
        for key, value in tree.items():
            flat.update(flatten(value, f"{prefix}{key}."))
        return flat
    if isinstance(tree, dict | list | tuple):
        tree = json.dumps(tree if isinstance(tree, dict) else list(tree), sort_keys=True)
    return {prefix[:-1]: tree} if prefix else {}


def config_values(record: dict[str, Any]) -> dict[str, Any]:
    """The dotted config values of a record, plugin choices first.

    ``<group>.name`` is dropped for each chosen plugin group: the choice says it.
    """
    labels = record.get("labels") or {}  # e.g. "bpg (pillow_heif)": which backend ran
    choices = {
        k: labels.get(k, v) for k, v in (record.get("choices") or {}).items() if v is not None
    }
    flat = flatten(record.get("config") or {})
    for group in choices:
        flat.pop(f"{group}.name", None)
    values = {**choices, **{k: v for k, v in flat.items() if k not in choices}}
    return {k: v for k, v in values.items() if not _ignored(k)}


def _ignored(key: str) -> bool:
    return any(fnmatch.fnmatchcase(key, pattern) for pattern in IGNORED_KEYS)


def varying_keys(records: Sequence[dict[str, Any]]) -> list[str]:
    """Config keys whose value differs between records.

    A plugin's own key (``codec.quality``) counts as varying only between the
    records that have it: where it is missing, the plugin choice already differs.
    """
    flats = [config_values(r) for r in records]
    keys: list[str] = []
    for flat in flats:
        keys.extend(k for k in flat if k not in keys)
    varying = []
    for key in keys:
        group = key.split(".", 1)[0]
        having = [f for f in flats if key in f] if "." in key and group in flats[0] else flats
        seen = {json.dumps(f.get(key, _MISSING), sort_keys=True) for f in having}
        if len(seen) > 1:
            varying.append(key)
    return varying


def group_records(
    records: Sequence[dict[str, Any]], by: Sequence[str] | None = None
) -> tuple[list[str], list[Group]]:
    """Group records by ``by`` (default: the varying keys); returns the keys and groups.

    When nothing varies the plugin choices are shown, so a lone row still says what it is.
    """
    flats = [config_values(r) for r in records]
    if by is None:
        keys = varying_keys(records) or [
            k for k in ("agent", "codec", "channel") if flats and k in flats[0]
        ]
    else:
        known = {k for f in flats for k in f}
        for key in by:
            if key not in known:
                raise ValueError(
                    f"unknown --by key {key!r}; keys that vary here: "
                    f"{', '.join(varying_keys(records)) or 'none'}"
                )
        keys = list(by)
    groups: dict[str, Group] = {}
    for record, flat in zip(records, flats, strict=True):
        values = {k: flat.get(k) for k in keys}
        ident = json.dumps([values[k] for k in keys], sort_keys=True, default=str)
        groups.setdefault(ident, Group(values)).records.append(record)
    return keys, list(groups.values())


#: fewer episodes give no interval: a t-interval from 2 to 4 bounded, skewed scores (a
#: crash is 0, a clean route 100) is wider than the scale (55.8 ± 561.8 from 2) and reads as
#: a result; one episode has no spread at all
MIN_EPISODES_FOR_CI = 5
NO_CI_NOTE = f"± n/a: under {MIN_EPISODES_FOR_CI} episodes, too few for a 95 % interval"


def build_rows(
    records: Sequence[dict[str, Any]],
    by: Sequence[str] | None = None,
    sort: str | None = None,
) -> tuple[list[str], list[dict[str, Any]]]:
    """Rows of one record kind, ranked; returns the grouping keys and the rows.

    Each row has ``rank``, ``kind``, the grouping keys, the summary of
    :func:`~tocd_bench.report.results.summarise` (``<metric>_mean``, ``<metric>_ci95``,
    ``episodes``, counts), ``jobs`` and ``failed``. Under :data:`MIN_EPISODES_FOR_CI`
    episodes the intervals are ``None``.
    """
    kinds = {r.get("kind", "drive") for r in records}
    if len(kinds) != 1:
        raise ValueError(f"build_rows takes records of one kind, got {sorted(kinds)}")
    kind = kinds.pop()
    spec = _spec(kind)
    keys, groups = group_records(records, by)
    rows = []
    for g in groups:
        episodes = [e for r in g.records if r.get("status") == "ok" for e in r.get("episodes", [])]
        rows.append(
            {
                "kind": kind,
                **g.values,
                **summarise(episodes, kind),
                "jobs": len(g.records),
                "failed": g.failed,
            }
        )
    for row in rows:
        if row["episodes"] < MIN_EPISODES_FOR_CI:
            row.update({m.key + "_ci95": None for m in spec.metrics if m.ci})
    sort_key, descending = _sort_key(spec, keys, sort)

    def order(row: dict[str, Any]) -> tuple[bool, Any]:
        value = row.get(sort_key)
        if value is None:
            return (True, 0)  # rows without a value go last either way
        if isinstance(value, int | float) and not isinstance(value, bool):
            return (False, -value if descending else value)
        return (False, str(value))

    rows.sort(key=order)
    for rank, row in enumerate(rows, 1):
        row["rank"] = rank
    return keys, [{"rank": row.pop("rank"), **row} for row in rows]


def _spec(kind: str) -> RecordKind:
    spec = RECORD_KINDS.get(kind)
    if spec is None:
        raise ValueError(f"unknown record kind {kind!r}; choose from {sorted(RECORD_KINDS)}")
    return spec


def _sort_key(spec: RecordKind, keys: Sequence[str], sort: str | None) -> tuple[str, bool]:
    """The row key to sort by and whether larger comes first."""
    if sort is None:
        return spec.primary.key + "_mean", spec.primary.higher_is_better
    for m in spec.metrics:
        if sort in (m.key, m.key + "_mean") or sort.lower() == m.header.lower():
            return m.key + "_mean", m.higher_is_better
    if sort in ("episodes", "jobs"):
        return sort, True
    if sort == "failed":
        return sort, False
    if sort in keys:
        return sort, False
    choices = [m.key for m in spec.metrics] + ["episodes", "jobs", "failed", *keys]
    raise ValueError(f"unknown --sort key {sort!r}; choose from {', '.join(choices)}")


# ------------------------------------------------------------------ rendering


@dataclass
class _Column:
    title: str
    cells: list[str]
    numeric: bool


def _columns(
    spec: RecordKind, keys: Sequence[str], rows: Sequence[dict[str, Any]]
) -> list[_Column]:
    """Display columns: rank, config values, metrics (primary with its CI), counts, n, failed.

    Count columns that are zero in every row are left out to keep the table narrow.
    """
    cols = [_Column("#", [str(r["rank"]) for r in rows], True)]
    for key in keys:
        cols.append(_Column(key, [_text(r.get(key)) for r in rows], False))
    for m in spec.metrics:
        cells = []
        for r in rows:
            mean = r.get(m.key + "_mean")
            if mean is None:
                cells.append(_MISSING)
            elif m.ci and r.get(m.key + "_ci95") is None:
                cells.append(f"{mean:.{m.digits}f} ± n/a")
            elif m.ci:
                cells.append(f"{mean:.{m.digits}f} ± {r[m.key + '_ci95']:.{m.digits}f}")
            else:
                cells.append(f"{mean:.{m.digits}f}")
        cols.append(_Column(m.header, cells, True))
    if spec.counts:
        for name, title in _count_names(spec, rows):
            counts = [(r.get(spec.counts) or {}).get(name, 0) for r in rows]
            if any(counts):
                cols.append(_Column(title, [str(c) for c in counts], True))
    cols.append(_Column("n", [str(r["episodes"]) for r in rows], True))
    cols.append(_Column("failed", [str(r["failed"]) for r in rows], True))
    return cols


def _count_names(spec: RecordKind, rows: Sequence[dict[str, Any]]) -> list[tuple[str, str]]:
    names = list(spec.count_order)
    known = {n for n, _ in names}
    extra = sorted({n for r in rows for n in (r.get(spec.counts) or {}) if n not in known})
    return names + [(n, n) for n in extra]


def _text(value: Any) -> str:
    if value is None:
        return _MISSING
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _by_kind(records: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    if not records:
        raise ValueError("no result records to tabulate")
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_kind.setdefault(r.get("kind", "drive"), []).append(r)
    return by_kind


def render_table(
    records: Sequence[dict[str, Any]],
    by: Sequence[str] | None = None,
    sort: str | None = None,
    fmt: str = "rich",
    width: int | None = None,
) -> str:
    """The ranked table of ``records`` as text in ``fmt`` (one of :data:`FORMATS`).

    Records of several kinds give one table per kind, separated by a blank line
    (``json``: one list of rows, each with its ``kind``). ``width`` is the line
    width of the ``rich`` format (default 160).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown table format {fmt!r}; choose from {', '.join(FORMATS)}")
    parts: list[str] = []
    json_rows: list[dict[str, Any]] = []
    for kind, recs in _by_kind(records).items():
        spec = _spec(kind)
        keys, rows = build_rows(recs, by, sort)
        if fmt == "json":
            json_rows.extend(rows)
        elif fmt == "csv":
            parts.append(_csv(spec, keys, rows))
        elif fmt == "markdown":
            cols = _columns(spec, keys, rows)
            note = _note(cols)
            parts.append(_markdown(cols) + (f"\n\n{note}" if note else ""))
        elif fmt == "latex":
            parts.append(_latex(_columns(spec, keys, rows)))
        else:
            parts.append(_rich_text(_rich_table(_columns(spec, keys, rows), kind, recs), width))
    if fmt == "json":
        return json.dumps(json_rows, indent=1, allow_nan=False)
    return "\n\n".join(parts)


def print_table(
    records: Sequence[dict[str, Any]],
    by: Sequence[str] | None = None,
    sort: str | None = None,
    fmt: str = "rich",
    file: TextIO | None = None,
) -> None:
    """Print the table; ``rich`` uses the terminal's width and colours (what ``run -m`` calls)."""
    if fmt != "rich":
        print(render_table(records, by, sort, fmt), file=file)
        return
    from rich.console import Console

    console = Console(file=file)
    if not console.is_terminal:  # a pipe or a log: no 80-column squeeze
        console.width = 200
    for kind, recs in _by_kind(records).items():
        keys, rows = build_rows(recs, by, sort)
        console.print(_rich_table(_columns(_spec(kind), keys, rows), kind, recs))


def _rich_table(cols: Sequence[_Column], kind: str, records: Sequence[dict[str, Any]]):
    from rich.table import Table

    title = f"{kind}: {len(records)} jobs, ranked by {_spec(kind).primary.header}"
    table = Table(title=title, title_justify="left", caption=_note(cols),
                  caption_justify="left")
    for c in cols:
        table.add_column(c.title, justify="right" if c.numeric else "left")
    for i in range(len(cols[0].cells)):
        table.add_row(*(c.cells[i] for c in cols))
    return table


def _note(cols: Sequence[_Column]) -> str | None:
    """The footnote that a table with ``± n/a`` cells needs."""
    return NO_CI_NOTE if any(c.endswith("± n/a") for col in cols for c in col.cells) else None


def _rich_text(table: Any, width: int | None) -> str:
    from rich.console import Console

    buffer = io.StringIO()
    console = Console(file=buffer, width=width or 160, color_system=None, force_terminal=False)
    console.print(table)
    return buffer.getvalue().rstrip("\n")


def _markdown(cols: Sequence[_Column]) -> str:
    def line(cells: Iterable[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [line(c.title for c in cols), line("---:" if c.numeric else ":---" for c in cols)]
    lines += [line(c.cells[i] for c in cols) for i in range(len(cols[0].cells))]
    return "\n".join(lines)


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text).replace("±", r"$\pm$")


def _latex(cols: Sequence[_Column]) -> str:
    """A booktabs ``tabular``."""
    align = "".join("r" if c.numeric else "l" for c in cols)
    lines = [
        rf"\begin{{tabular}}{{{align}}}",
        r"\toprule",
        " & ".join(_latex_escape(c.title) for c in cols) + r" \\",
        r"\midrule",
    ]
    for i in range(len(cols[0].cells)):
        lines.append(" & ".join(_latex_escape(c.cells[i]) for c in cols) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines)


def _csv(spec: RecordKind, keys: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    """Machine-readable: full-precision metrics and one column per count name."""
    values = ["rank", "kind", *keys]
    for m in spec.metrics:
        values.append(m.key + "_mean")
        if m.ci:
            values.append(m.key + "_ci95")
    values += ["episodes", "jobs", "failed"]
    counts = [name for name, _ in _count_names(spec, rows)] if spec.counts else []
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(values + counts)
    for r in rows:
        tally = r.get(spec.counts) or {} if spec.counts else {}
        writer.writerow(
            ["" if r.get(v) is None else r[v] for v in values] + [tally.get(c, 0) for c in counts]
        )
    return buffer.getvalue().rstrip("\n")
