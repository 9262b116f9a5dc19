"""``tocd-bench reproduce``: the paper's experiments run as sweeps, then their figures,
tables and report.

Every available series (:mod:`tocd_bench.experiments.paper`) is one ``tocd-bench run -m``
sweep into ``OUT/runs/<experiment>/<series>``; run again with the same ``OUT``, finished
jobs are kept and stopped ones go on, so a reproduction resumes where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tocd_bench.experiments.paper import (
    QUICK_EVAL,
    Experiment,
    Series,
    available,
    delay_split,
    experiments,
)


@dataclass
class Curve:
    """What one series measured: per point its x, DS mean, 95 % half-width (None under
    the tables' episode minimum) and episodes; ``failed`` the errors of failed points."""

    label: str
    points: list[tuple[float, float, float | None, int]] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    available: bool = True


def series_of(experiment: Experiment) -> list[Series]:
    return [*experiment.series, *([experiment.reference] if experiment.reference else [])]


def sweep_dir(out: Path, experiment: Experiment, series: Series) -> Path:
    return out / "runs" / experiment.name / series.slug


def run(scale: str, only: Sequence[str], out: Path, overrides: Sequence[str],
        say: Any = print) -> list[Experiment]:
    """Run every available point of the chosen experiments; returns those experiments."""
    from tocd_bench.contract import registry
    from tocd_bench.jobs import hydra_app
    from tocd_bench.jobs.runner import drive_job

    chosen = [e for e in experiments(scale) if not only or e.name in only]
    unknown = set(only) - {e.name for e in experiments(scale)}
    if unknown:
        raise ValueError(f"unknown experiment {sorted(unknown)[0]!r}; choose from "
                         f"{', '.join(e.name for e in experiments(scale))}")
    registry.discover(hydra_app.plugin_paths(overrides))  # drop-in plugins count too
    todo = [(e, s) for e in chosen for s in series_of(e) if available(s, registry.names)]
    total = sum(len(s.values) for _, s in todo)
    each = {(e.name, s.label): _episodes_per_point(e, s, scale, overrides) for e, s in todo}
    episodes = sum(each[e.name, s.label] * len(s.values) for e, s in todo)
    done, driven, started = 0, 0, time.monotonic()
    for e in chosen:
        for s in series_of(e):
            if not available(s, registry.names):
                say(f"{e.name} / {s.label}: not available "
                    f"({', '.join(f'{k} {n}' for k, n in s.needs)} not registered)")
    for e, s in todo:
        elapsed = time.monotonic() - started
        eta = (f", about {elapsed / driven * (episodes - driven) / 60:.0f} min left"
               if driven else "")
        say(f"[{done}/{total} points, {driven}/{episodes} episodes{eta}] {e.name} / "
            f"{s.label}: {len(s.values)} points")
        hydra_app.launch(drive_job, [
            e.preset, *s.sweep(), *(QUICK_EVAL if scale == "quick" else ()), *overrides,
            f"hydra.sweep.dir={sweep_dir(out, e, s)}"], multirun=True)
        done += len(s.values)
        driven += each[e.name, s.label] * len(s.values)
    say(f"[{done}/{total} points, {driven}/{episodes} episodes] done in "
        f"{(time.monotonic() - started) / 60:.1f} min")
    return chosen


def _episodes_per_point(e: Experiment, s: Series, scale: str, overrides: Sequence[str]
                        ) -> int:
    """Episodes of one point of ``s``: its protocol's sections x weathers x repetitions."""
    from tocd_bench.jobs import hydra_app

    ev = hydra_app.compose([e.preset, *s.fixed, *(QUICK_EVAL if scale == "quick" else ()),
                            *overrides]).eval
    sections = len(ev.sections) if ev.sections is not None else 1
    weathers = len(ev.weathers) if ev.weathers is not None else 1
    return sections * weathers * int(ev.repetitions)


def curves(out: Path, experiment: Experiment) -> list[Curve]:
    """The measured curves of ``experiment`` under ``out`` (not-available series empty)."""
    from tocd_bench.contract import registry
    from tocd_bench.report.results import mean_ci95, read_records
    from tocd_bench.report.tables import MIN_EPISODES_FOR_CI

    registry.discover()
    result = []
    for s in series_of(experiment):
        curve = Curve(s.label, available=available(s, registry.names))
        folder = sweep_dir(out, experiment, s)
        records = read_records([folder]) if folder.is_dir() else []
        for rec in records:
            if not s.measures(rec.get("config", {})):
                continue  # a point of an earlier grid
            if rec.get("status") != "ok":
                curve.failed.append(str(rec.get("error")))
                continue
            scores = [float(ep["driving_score"]) for ep in rec["episodes"]]
            mean, half = mean_ci95(scores)
            assert mean is not None
            x = 0.0 if s is experiment.reference else experiment.x_of(rec)  # a level only
            curve.points.append((x, mean,
                                 half if len(scores) >= MIN_EPISODES_FOR_CI else None,
                                 len(scores)))
        curve.points.sort()
        result.append(curve)
    return result


def write_outputs(out: Path, chosen: Sequence[Experiment]) -> tuple[list[Path], int]:
    """Figures (PNG and PDF), ranked tables (markdown and CSV) and ``REPORT.md``; returns
    the files written and how many points failed."""
    from tocd_bench.experiments import claims as paper_claims
    from tocd_bench.report.plots import plot_curves
    from tocd_bench.report.results import read_records
    from tocd_bench.report.tables import render_table

    written: list[Path] = []
    sections = []
    failed = 0
    claims = paper_claims.load()
    by_experiment: dict[str, dict[str, Any]] = {}
    for e in chosen:
        measured = curves(out, e)
        by_experiment[e.name] = {c.label: c.points for c in measured}
        failed += sum(len(c.failed) for c in measured)
        ref = next((c for c in measured if e.reference and c.label == e.reference.label), None)
        lines = [c for c in measured if c is not ref]
        if any(c.points for c in measured):  # the report says so where none
            written += plot_curves(lines, ref, e.x_label, e.figure, e.x_log,
                                   out / "figures" / e.name, e.x_range)
        records = read_records([out / "runs" / e.name]) if (out / "runs" / e.name).is_dir() \
            else []
        if records:
            for fmt, ext in (("markdown", "md"), ("csv", "csv")):
                path = out / "tables" / f"{e.name}.{ext}"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(render_table(records, fmt=fmt) + "\n")
                written.append(path)
        sections.append(_report_section(e, measured, claims["values"].get(e.name, {})))
    verdicts = paper_claims.judge(
        [c for c in claims["claims"] if c["experiment"] in by_experiment], by_experiment)
    report = out / "REPORT.md"
    out.mkdir(parents=True, exist_ok=True)  # nothing ran where nothing is available
    report.write_text("# Reproduction of the paper's experiments\n\n"
                      "Made by `tocd-bench reproduce`; each number is the mean driving score "
                      "of a point's episodes ± its 95 % half-width; `paper` is the paper's "
                      "number where its text gives one.\n\n" + "\n".join(sections)
                      + "\n" + _claims_section(verdicts))
    return [*written, report], failed


def _report_section(e: Experiment, measured: Sequence[Curve],
                    paper: dict[str, dict[Any, float]]) -> str:
    from tocd_bench.experiments.claims import ratio_at

    drawn = any(c.points for c in measured)
    rows = [f"## {e.name}: {e.figure}", "",
            f"![{e.name}](figures/{e.name}.png)" if drawn else "(no figure: nothing measured)",
            "",
            f"| series | {e.x_label} | DS | episodes | paper |",
            "| :--- | ---: | ---: | ---: | ---: |"]
    for c in measured:
        theirs = {float(x): v for x, v in paper.get(c.label, {}).items()}
        if not c.available:
            rows.append(f"| {c.label} | | not available | | "
                        f"{', '.join(f'{v:g} at {x:g}' for x, v in theirs.items())} |")
        for x, mean, half, n in c.points:
            ci = f"± {half:.1f}" if half is not None else "± n/a"
            rows.append(f"| {c.label} | {x:.4g} | {mean:.1f} {ci} | {n} | "
                        f"{theirs.get(x, '')} |")
        for error in c.failed:
            rows.append(f"| {c.label} | | failed: {error} | | |")
    if e.name == "bandwidth":
        rows += ["", "Smallest ratio at which each curve reaches DS 90 (interpolated):", ""]
        for c in measured:
            if c.points:
                r = ratio_at(c.points, 90.0)
                rows.append(f"- {c.label}: {'never' if r is None else f'{r:.4g}'}")
    if e.name == "delay":
        split = delay_split(7)
        rows += ["", f"A delay δ runs split over the link's two ways (δ = 7: "
                 f"`delay.uplink={split['uplink']}`, `delay.downlink={split['downlink']}`; "
                 "`delay.*` overrides change it). How much delay this world's steering "
                 "tolerates, and why: `docs/delay/README.md` in the repository."]
    return "\n".join(rows) + "\n"


def _claims_section(verdicts: Sequence[Any]) -> str:
    rows = ["## The paper's claims", "",
            "Each claim of the paper's text about these figures "
            "(`tocd_bench/experiments/paper_claims.yaml`), judged from the records.", "",
            "| claim | paper section | verdict | measured |", "| :--- | :--- | :--- | :--- |"]
    for v in verdicts:
        rows.append(f"| {v.claim['text']} | {v.claim['section']} | **{v.verdict}** | "
                    f"{v.detail} |")
    return "\n".join(rows) + "\n"
