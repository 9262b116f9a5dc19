"""The paper's claims about its figures, judged from measured curves.

``paper_claims.yaml`` beside this module holds the claims as data. Each claim gets a
verdict: *holds*, *does not hold* (with the measured numbers and by how much), or *not
available* (a curve or a point it needs was not measured).
"""

from __future__ import annotations

import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CLAIMS_FILE = Path(__file__).with_name("paper_claims.yaml")
OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}

Points = Sequence[tuple[float, float, Any, int]]  # (x, DS mean, half-width, episodes)


@dataclass
class Verdict:
    claim: dict[str, Any]
    verdict: str  # holds | does not hold | not available
    detail: str


class _Missing(Exception):
    """A curve or a point the claim needs was not measured."""


def load() -> dict[str, Any]:
    import yaml

    return yaml.safe_load(CLAIMS_FILE.read_text())


def ratio_at(points: Points, ds: float) -> float | None:
    """The smallest x at which the curve reaches ``ds``, linearly interpolated between the
    last point below and the first at or above it; None if it never does."""
    pts = sorted(points)
    for k, (x, mean, *_rest) in enumerate(pts):
        if mean >= ds:
            if k == 0:
                return x
            x0, m0 = pts[k - 1][0], pts[k - 1][1]
            return x0 + (ds - m0) / (mean - m0) * (x - x0)
    return None


def judge(claims: Sequence[dict[str, Any]], curves: Mapping[str, Mapping[str, Points]]
          ) -> list[Verdict]:
    """A verdict per claim; ``curves[experiment][series label]`` are the measured points
    (a series absent or empty: not measured)."""
    out = []
    for claim in claims:
        measured = curves.get(claim["experiment"], {})
        try:
            results = [_check(c, measured) for c in claim["checks"]]
        except _Missing as exc:
            out.append(Verdict(claim, "not available", str(exc)))
            continue
        failed = [detail for ok, detail in results if not ok]
        if failed:
            out.append(Verdict(claim, "does not hold", "; ".join(failed)))
        else:
            out.append(Verdict(claim, "holds", "; ".join(d for _, d in results)))
    return out


def _points(measured: Mapping[str, Points], label: str) -> Points:
    pts = measured.get(label)
    if not pts:
        raise _Missing(f"{label} not measured")
    return pts


def _at(points: Points, x: float, label: str) -> float:
    for px, mean, *_rest in points:
        if abs(px - x) <= 1e-6 * max(1.0, abs(x)):
            return mean
    raise _Missing(f"{label} has no point at {x:g}")


def _check(check: dict[str, Any], measured: Mapping[str, Points]) -> tuple[bool, str]:
    op, value = check["op"], float(check["value"])
    compare = OPS[op]
    if "saving" in check:
        return _saving(check, measured, compare)
    if "gap" in check:
        a, b = check["gap"]
        gap = _at(_points(measured, a), check["at"], a) - _at(_points(measured, b), check["at"], b)
        paper = f" (paper {check['paper']:+g})" if "paper" in check else ""
        return compare(gap, value), f"{a} − {b} at {check['at']:g}: {gap:+.1f}{paper}"
    details, ok = [], True
    for label in check["series"]:
        pts = _points(measured, label)
        if "at" in check:
            got = [(check["at"], _at(pts, check["at"], label))]
        else:
            lo, hi = check["over"]
            got = [(x, m) for x, m, *_rest in pts if lo <= x <= hi]
            if not got:
                raise _Missing(f"{label} has no point in [{lo:g}, {hi:g}]")
        bad = [(x, m) for x, m in got if not compare(m, value)]
        ok = ok and not bad
        if bad:
            worst = max(bad, key=lambda p: abs(p[1] - value))
            details.append(f"{label} {worst[1]:.1f} at {worst[0]:.3g}, by "
                           f"{abs(worst[1] - value):.1f} on the wrong side of {op} {value:g}")
        else:
            details.append(f"{label} {', '.join(f'{m:.1f} at {x:.3g}' for x, m in got)}")
    return ok, "; ".join(details)


def _saving(check: dict[str, Any], measured: Mapping[str, Points], compare: Any
            ) -> tuple[bool, str]:
    ds, label = float(check["at_ds"]), check["saving"]
    mine = ratio_at(_points(measured, label), ds)
    theirs = {other: ratio_at(_points(measured, other), ds) for other in check["against"]}
    reached = {k: r for k, r in theirs.items() if r is not None}
    if mine is None:
        return False, f"{label} never reaches DS {ds:g}"
    if not reached:
        return True, f"no classical codec reaches DS {ds:g}; {label} does at {mine:.4g}"
    best = min(reached, key=lambda k: reached[k])
    saving = 1.0 - mine / reached[best]
    return (compare(saving, float(check["value"])),
            f"{label} reaches DS {ds:g} at {mine:.4g}, {best} at {reached[best]:.4g}: "
            f"{100 * saving:.2f} % saved (paper ≥ {100 * float(check['value']):.2f} %)")
