"""Figures over result records (matplotlib, Agg backend, imported on first use)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tocd_bench.report.tables import build_rows

SNR_KEY = "channel.snr_db"


def _series(
    keys: Sequence[str], rows: Sequence[dict[str, Any]], along: Sequence[str]
) -> dict[str, list[dict[str, Any]]]:
    """Rows grouped into curves: one per combination of the keys not in ``along``."""
    label_keys = [k for k in keys if k not in along]
    curves: dict[str, list[dict[str, Any]]] = {}
    for row in sorted(rows, key=lambda r: [_order(r[k]) for k in label_keys]):
        label = ", ".join(_label(k, row[k]) for k in label_keys) or "all"
        curves.setdefault(label, []).append(row)
    return curves


def _order(value: Any) -> tuple[int, float, str]:
    """Numbers in numeric order, before anything else in text order."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def _label(key: str, value: Any) -> str:
    if key == SNR_KEY and isinstance(value, int | float):
        return f"{value:g} dB"
    return str(value) if "." not in key else f"{key}={value}"


def plot_link(records: Sequence[dict[str, Any]], out: str | Path) -> Path:
    """Quality of ``link`` records: PSNR and SSIM vs SNR, and PSNR vs bandwidth ratio.

    Records are grouped as :func:`tocd_bench.report.tables.build_rows` groups them (by the
    config keys that vary). Against SNR, each combination of the varying keys other
    than ``channel.snr_db`` is one curve; against the ratio, each combination of the
    varying keys other than the codec's own knobs (``codec.*``: target ratio,
    quality ...), so a ``codec.target_ratio`` sweep draws one curve per codec and SNR.
    Without an SNR that varies, the SNR panels are left out. Records of other kinds
    and failed jobs are ignored.

    Output
    ------
    : Path, the PNG written (``out``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    link = [r for r in records if r.get("kind") == "link" and r.get("status") == "ok"]
    if not link:
        raise ValueError("no successful link-level records to plot")
    keys, rows = build_rows(link)
    panels = []  # (x key, y key, y label, curves)
    if SNR_KEY in keys:
        by_snr = _series(keys, rows, [SNR_KEY])
        panels += [(SNR_KEY, "psnr_mean", "PSNR [dB]", by_snr),
                   (SNR_KEY, "ssim_mean", "SSIM", by_snr)]
    knobs = [k for k in keys if k.startswith("codec.")]
    panels.append(("ratio_mean", "psnr_mean", "PSNR [dB]", _series(keys, rows, knobs)))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels), 3.8), squeeze=False)
    for ax, (x, y, ylabel, curves) in zip(axes[0], panels, strict=True):
        for label, pts in curves.items():
            pts = sorted((p for p in pts if p.get(y) is not None), key=lambda p: p[x])
            ax.plot([p[x] for p in pts], [p[y] for p in pts], "o-", label=label)
        ax.set_xlabel("SNR [dB]" if x == SNR_KEY else "bandwidth ratio $l_z / l_x$")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    if len(panels) > 1:
        axes[0][-1].legend(fontsize=7)
    n = sum(r["summary"]["episodes"] for r in link)
    fig.suptitle(f"link level: {len(link)} jobs, {n} weather rows", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_curves(curves: Sequence[Any], reference: Any, x_label: str, title: str, x_log: bool,
                out_base: str | Path, x_range: tuple[float, float] | None = None
                ) -> list[Path]:
    """DS against one swept value, a curve per series with its 95 % intervals; the
    ``reference`` curve's first point as a dashed horizontal line. ``x_range`` (the
    figure's full axis) keeps a run of a few points on the axis of the whole figure.

    ``curves`` hold ``label`` and ``points`` ``[(x, mean, half or None, episodes)]``
    (:class:`tocd_bench.experiments.reproduce.Curve`). Writes ``out_base`` ``.png`` and
    ``.pdf``; returns both paths.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for curve in curves:
        if not curve.points:
            continue
        xs = [p[0] for p in curve.points]
        ys = [p[1] for p in curve.points]
        err = [p[2] if p[2] is not None else 0.0 for p in curve.points]
        ax.errorbar(xs, ys, yerr=err, marker="o", ms=4, capsize=3, label=curve.label)
    if reference is not None and reference.points:
        ax.axhline(reference.points[0][1], ls="--", color="grey", label=reference.label)
    if x_log:
        ax.set_xscale("log")
    if x_range is not None:
        lo, hi = x_range
        pad = (hi / lo) ** 0.05 if x_log else 0.05 * (hi - lo)
        ax.set_xlim(*((lo / pad, hi * pad) if x_log else (lo - pad, hi + pad)))
    ax.set_xlabel(x_label)
    ax.set_ylabel("driving score")
    ax.set_ylim(-2, 102)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    base = Path(out_base)
    base.parent.mkdir(parents=True, exist_ok=True)
    paths = [base.with_suffix(".png"), base.with_suffix(".pdf")]
    for path in paths:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return paths
