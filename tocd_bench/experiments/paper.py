"""The paper's four experiments as series of sweep points, at two scales.

An experiment is a preset (``+experiment=paper_<name>``: protocol, channel, agent) and
its series, the curves of its figure. A series is one Hydra sweep: fixed overrides (the
codec, the agent) and one swept key (the figure's x axis), so every launcher runs it and a
sweep run again resumes. A series whose plugins are not registered (the paper's own
JSCC-VIB and DTCP, until they exist) is *not available*: listed, never run.

``paper`` scale is every point of the paper's figures on ``eval=paper`` (8 sections x 4
weathers x 3 repetitions = 96 episodes a point); ``quick`` keeps a point or two of a few
curves, one weather and one repetition (8 episodes a point), for a first look in about 18
minutes on 2 cores.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

SCALES = ("quick", "paper")
QUICK_EVAL = ("eval.weathers=[ClearNoon]", "eval.repetitions=1")
PAPER_RATIOS = {"jpeg": 0.232, "jpeg2000": 0.251, "bpg": 0.183}  # paper, Sec. "Noisy
# fading channel": where each classical codec drives above 90
CLASSICAL = {"jpeg": "JPEG", "jpeg2000": "JPEG2000", "bpg": "BPG"}
RECONSTRUCTION_JSCC = {"jscc_ae": "JSCC-AE", "jscc_vae": "JSCC-VAE"}
DTCP = {f"dtcp{i}": f"DTCP-{i}" for i in range(1, 6)}  # presets (config/preset/)
PAIR = (("codec", "jscc_vib"), ("agent", "dtcp"))  # what a DTCP preset runs


@dataclass(frozen=True)
class Series:
    """One curve: the overrides every point shares, the swept key and its values.

    Parameters
    ----------
    label : str
        Legend entry (``JPEG``, ``DTCP-1``).
    fixed : tuple[str, ...]
        Overrides of every point (``codec=jpeg``).
    key : str
        The swept override key (``codec.target_ratio``); a mapping value (``delay``)
        sets several keys per point.
    values : tuple
        The swept values, in the x axis' order.
    needs : tuple[tuple[str, str], ...]
        ``(kind, name)`` of the plugins it runs: missing ones make it not available.
    """

    label: str
    fixed: tuple[str, ...]
    key: str
    values: tuple[Any, ...]
    needs: tuple[tuple[str, str], ...] = ()

    @property
    def slug(self) -> str:
        """The label as a folder name (``DTCP-1``: ``dtcp_1``)."""
        return re.sub(r"[^a-z0-9]+", "_", self.label.lower()).strip("_")

    def sweep(self) -> list[str]:
        """The series as ``tocd-bench run -m`` overrides; each point's folder is named by
        its value (``codec.target_ratio=0.1``), so a grid that changes adds folders."""
        if self.values and isinstance(self.values[0], dict):
            name = "_".join(f"{k}=${{{self.key}.{k}}}" for k in self.values[0])
        else:
            name = f"{self.key}=${{{self.key}}}"
        return [*self.fixed, f"{self.key}={','.join(map(_override_value, self.values))}",
                f"hydra.sweep.subdir='{name}'"]

    def measures(self, config: dict[str, Any]) -> bool:
        """Whether a record's ``config`` is one of this series' points."""
        node: Any = config
        for part in self.key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if self.values and isinstance(self.values[0], dict):
            return isinstance(node, dict) and any(
                all(node.get(k) == v for k, v in value.items()) for value in self.values)
        return any(node == v for v in self.values)


@dataclass(frozen=True)
class Experiment:
    """One figure of the paper.

    ``x_of(record)`` reads a point's x from its record (the achieved ratio, not the target;
    the delay summed over its split), ``reference`` is a series drawn as a horizontal line.
    """

    name: str
    figure: str  # the paper's caption, shortened
    x_label: str
    x_of: Callable[[dict[str, Any]], float]
    series: tuple[Series, ...]
    reference: Series | None = None
    x_log: bool = False
    x_range: tuple[float, float] | None = None  # the paper-scale axis, at every scale

    @property
    def preset(self) -> str:
        return f"+experiment=paper_{self.name}"


def _override_value(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{v}" for k, v in value.items()) + "}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _needs(overrides: Sequence[str]) -> tuple[tuple[str, str], ...]:
    kinds = ("codec", "channel", "agent", "world")
    return tuple((k, v) for k, _, v in (o.partition("=") for o in overrides) if k in kinds)


def _series(label: str, fixed: Sequence[str], key: str, values: Sequence[Any]) -> Series:
    return Series(label, tuple(fixed), key, tuple(values), _needs(fixed))


def _dtcp(preset: str, key: str, values: Sequence[Any], label: str | None = None,
          extra: Sequence[str] = ()) -> Series:
    return Series(label or DTCP[preset], (f"+preset={preset}", *extra), key, tuple(values),
                  PAIR)


def delay_split(delta: int) -> dict[str, int]:
    """The preset's split of an end-to-end delay [slots] over the link's two ways."""
    return {"uplink": delta - delta // 2, "downlink": delta // 2}


def _achieved_ratio(record: dict[str, Any]) -> float:
    ratios = [e["link"]["bandwidth_ratio"] for e in record["episodes"]]
    return sum(ratios) / len(ratios)


def _config(path: str) -> Callable[[dict[str, Any]], float]:
    def read(record: dict[str, Any]) -> float:
        node: Any = record["config"]
        for part in path.split("."):
            node = node[part]
        return float(node)

    return read


def _total_delay(record: dict[str, Any]) -> float:
    return float(sum(record["config"]["delay"].values()))


@dataclass(frozen=True)
class Grids:
    """The x values of each scale."""

    ratios: dict[str, tuple[float, ...]] = field(default_factory=dict)  # per classical codec
    snrs: tuple[float, ...] = ()
    snr_codecs: tuple[str, ...] = (*CLASSICAL, *RECONSTRUCTION_JSCC)  # the SNR figure's
    selected: tuple[int, ...] = ()
    deltas: tuple[int, ...] = ()
    delay_presets: tuple[str, ...] = tuple(DTCP)  # the delay figure's DTCP curves
    # DTCP-1's delay threshold delta_T [slots] besides the paper's 10, which it chose for
    # CARLA: this world's steering tolerates about 8 slots (bench/bench_delay_margin.py)
    thresholds: tuple[int, ...] = ()


# the bandwidth grid, to 0.4 and densest around the knee, from about the smallest ratio
# each codec reaches on test_town05's frames over the paper's link (one 2048-bit block is
# 1024 symbols, 0.0139 of a 96x256 frame): JPEG 0.069-0.083 (its headers; 0.075 failed on
# a frame needing 0.083), BPG 0.014-0.028, JPEG2000 0.014; a point below a frame's minimum
# fails with that minimum in its record
RATIO_GRID = (0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4)
GRIDS = {
    "paper": Grids(
        ratios={"jpeg": RATIO_GRID[4:], "jpeg2000": RATIO_GRID, "bpg": RATIO_GRID[1:]},
        snrs=(0.0, 5.0, 10.0, 15.0, 20.0),
        selected=(168, 336, 504, 672, 840, 1008, 1024),
        deltas=tuple(range(0, 21, 2)),
        thresholds=(4, 6),
    ),
    # JPEG2000 and BPG cost ~40 ms a slot (2-3 encodes of ~20 ms to fit each frame), four
    # times the rest of the loop: quick keeps one of them (BPG, the delay figure's baseline)
    "quick": Grids(
        ratios={"jpeg": (0.1,), "bpg": (0.03,)},
        snrs=(0.0,),
        snr_codecs=("jpeg", "jscc_ae"),
        selected=(504,),
        deltas=(20,),
        delay_presets=("dtcp1", "dtcp4", "dtcp5"),
    ),
}


def experiments(scale: str) -> list[Experiment]:
    """The four experiments at ``scale`` (``quick`` or ``paper``)."""
    if scale not in GRIDS:
        raise ValueError(f"unknown scale {scale!r}; choose from {', '.join(SCALES)}")
    g, full = GRIDS[scale], GRIDS["paper"]
    ratios = [r for grid in full.ratios.values() for r in grid]
    classical = [(name, label) for name, label in CLASSICAL.items()]
    jscc_points = [_series(label, [f"codec={name}"], "channel.snr_db", (20.0,))
                   for name, label in RECONSTRUCTION_JSCC.items()]
    bandwidth = Experiment(
        "bandwidth", "DS against the bandwidth compression ratio, OFDM at 20 dB",
        "bandwidth compression ratio l_z / l_x (achieved)", _achieved_ratio,
        (*[_series(label, [f"codec={name}"], "codec.target_ratio", g.ratios[name])
           for name, label in classical if name in g.ratios],
         *jscc_points,
         _dtcp("dtcp1", "channel.snr_db", (20.0,))),
        x_log=True, x_range=(min(ratios) / 2, max(ratios)),  # JSCC points sit below the grid
    )
    snr = Experiment(
        "snr", "DS against the SNR of the OFDM channel", "SNR [dB]", _config("channel.snr_db"),
        (*[_series(label, [f"codec={name}", f"codec.target_ratio={PAPER_RATIOS[name]}"],
                   "channel.snr_db", g.snrs) for name, label in classical
           if name in g.snr_codecs],
         *[_series(label, [f"codec={name}"], "channel.snr_db", g.snrs)
           for name, label in RECONSTRUCTION_JSCC.items() if name in g.snr_codecs],
         _dtcp("dtcp1", "channel.snr_db", g.snrs)),
        reference=_series("TGCP, raw frames, ideal link", ["codec=raw", "channel=ideal"],
                          "delay.uplink", (0,)),
        x_range=(min(full.snrs), max(full.snrs)),
    )
    selection = Experiment(
        "selection", "DS against the JSCC symbols selected, OFDM at 20 dB",
        "selected JSCC symbols l", _config("codec.selected"),
        (_dtcp("dtcp1", "codec.selected", g.selected),),
        x_range=(min(full.selected), max(full.selected)),
    )
    deltas = [delay_split(d) for d in g.deltas]
    delay = Experiment(
        "delay", "DS against the end-to-end delay, OFDM at 20 dB", "delay delta [slots]",
        _total_delay,
        (*[_dtcp(preset, "delay", deltas) for preset in g.delay_presets],
         *[_dtcp("dtcp1", "delay", deltas, f"DTCP-1, delta_T={t}", [f"agent.delta_t={t}"])
           for t in g.thresholds],
         _series("BPG", ["codec=bpg", f"codec.target_ratio={PAPER_RATIOS['bpg']}", "agent=tgcp"],
                 "delay", deltas)),
        x_range=(min(full.deltas), max(full.deltas)),
    )
    return [bandwidth, snr, selection, delay]


def available(series: Series, names: Callable[[str], list[str]]) -> bool:
    """Whether every plugin ``series`` runs is registered (``names(kind)``)."""
    return all(name in names(kind) for kind, name in series.needs)
