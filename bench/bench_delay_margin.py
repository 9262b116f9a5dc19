"""Benchmark: how much end-to-end delay the shipped lateral controllers tolerate, by
analysis and in the closed loop.

1. **Delay margin** of each steering law, linearised about a straight lane (kinematic
   bicycle, small angles): heading error psi and lateral offset e obey
   ``psi' = v delta / L`` and ``e' = v psi``, and a law ``delta = -K (psi + c e)`` closes
   the loop ``G(s) = K (v / L) (s + c v) / s^2``. A dead time T multiplies it by
   ``exp(-s T)``; the loop turns unstable at ``T = PM / w_c`` (phase margin over
   crossover frequency). Printed per speed for

   - ``tgcp`` trajectory branch: pure pursuit to the mean of the first two waypoints,
     ``d = 1.5 * waypoint_stride * tau * v`` ahead: ``K = 2 L / d``, ``c = 1 / d``;
   - ``expert`` (which the control branch imitates): Stanley, ``K = 1``,
     ``c = k / (v + v_soft)``;
   - ``tgcp`` as it steers: the two branches blended ``lambda_c : 1 - lambda_c``;
   - TCP in CARLA, for comparison (OpenDriveLab/TCP ``config.py``): the aim point's
     bearing in units of 90 degrees through a PID with ``K_P = 0.75`` (its I and D terms
     are left out), aim 4 m ahead, CARLA's steer 1 = 70 degrees of wheel (assumed),
     wheelbase 2.85 m: ``K = 0.75 * 70 / 90``, ``c = 1 / 4``.

2. **Measured**: the driving score and its infractions against ``delay.uplink`` for the
   ``expert`` (the privileged state is as stale as the frame) and ``tgcp`` on raw frames
   over the ideal link, on ``eval=paper``'s sections in one weather, one repetition
   (through ``tocd-bench run -m``; ``--skip-runs`` prints the analysis only).

    .venv/bin/python bench/bench_delay_margin.py [--delays 0,2,4,6,8,10,14,20]
        [--weathers ClearNoon] [--out bench_out/delay_margin] [--skip-runs]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from tocd_bench_plugins.agents._tcp.config import TgcpConfig
from tocd_bench_plugins.agents.expert import ExpertConfig
from tocd_bench_plugins.worlds.pymunk_town.vehicle import VehicleParams

from tocd_bench.contract import World

SPEEDS = (3.0, 5.0, 8.0)  # [m/s]; pymunk_town's speed limit is 8
TCP_K, TCP_AIM, TCP_WHEELBASE = 0.75 * 70.0 / 90.0, 4.0, 2.85


def delay_margin(gain: float, cross: float, v: float, wheelbase: float) -> tuple[float, float]:
    """``(crossover [rad/s], delay margin [s])`` of ``G(s) = K (v/L) (s + c v) / s^2``."""
    a, z = gain * v / wheelbase, cross * v
    # |G(jw)| = a sqrt(w^2 + z^2) / w^2 = 1  <=>  w^4 - a^2 w^2 - a^2 z^2 = 0
    w2 = 0.5 * (a * a + math.sqrt(a**4 + 4 * a * a * z * z))
    wc = math.sqrt(w2)
    phase_margin = math.atan2(wc, z)  # -pi from the double integrator, + the zero's lead
    return wc, phase_margin / wc


def blended(laws: list[tuple[float, float, float]], v: float, wheelbase: float
            ) -> tuple[float, float]:
    """Delay margin of ``sum_i w_i K_i (psi + c_i e)``: the same form, K = sum w_i K_i and
    c = sum w_i K_i c_i / K."""
    k = sum(w * g for w, g, _ in laws)
    c = sum(w * g * cr for w, g, cr in laws) / k
    return delay_margin(k, c, v, wheelbase)


def analysis(tau: float) -> None:
    tg, ex, car = TgcpConfig(name="tgcp"), ExpertConfig(name="expert"), VehicleParams()
    wheelbase = car.lf + car.lr
    print(f"delay margin of the lateral loop [slots of {tau} s], linearised; "
          f"pymunk_town ego wheelbase {wheelbase:.2f} m")
    print(f"  {'law':<44}" + "".join(f"{f'v={v:g} m/s':>16}" for v in SPEEDS))
    rows: dict[str, list[tuple[float, float]]] = {}
    for v in SPEEDS:
        d = 1.5 * tg.waypoint_stride * tau * v
        pursuit = (2 * wheelbase / d, 1 / d)
        stanley = (1.0, ex.stanley_gain / (v + ex.stanley_soft))
        rows.setdefault("tgcp trajectory branch (pure pursuit)", []).append(
            delay_margin(*pursuit, v, wheelbase))
        rows.setdefault("expert / tgcp control branch (Stanley)", []).append(
            delay_margin(*stanley, v, wheelbase))
        rows.setdefault(f"tgcp as it steers (blend {tg.lambda_c:g})", []).append(
            blended([(tg.lambda_c, *pursuit), (1 - tg.lambda_c, *stanley)], v, wheelbase))
        rows.setdefault("TCP in CARLA (K_P 0.75, aim 4 m)", []).append(
            delay_margin(TCP_K, 1 / TCP_AIM, v, TCP_WHEELBASE))
    for law, cells in rows.items():
        print(f"  {law:<44}" + "".join(f"{m / tau:>9.1f} (w{wc:3.1f})" for wc, m in cells))
    print("  (w: crossover frequency [rad/s]; unstable beyond the margin, degraded well before)")


def measured(delays: list[int], weathers: str, out: Path) -> None:
    exe = Path(sys.executable).with_name("tocd-bench")
    cmd = [str(exe), "run", "-m", "agent=expert,tgcp", "codec=raw", "channel=ideal",
           "eval=paper", f"eval.weathers=[{weathers}]", "eval.repetitions=1",
           "eval.workers=2", f"delay.uplink={','.join(map(str, delays))}",
           f"hydra.sweep.dir={out}", "hydra.sweep.subdir='${agent.name}/uplink=${delay.uplink}'"]
    print("\n$ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    kinds = ("outside_route_lanes", "red_light", "collision_static", "collision_vehicle",
             "collision_pedestrian", "blocked", "timeout")
    print(f"\n  {'agent':<8}{'delay':>6}{'DS':>8}{'RC':>8}  infractions ({', '.join(kinds)})")
    for agent in ("expert", "tgcp"):
        for delay in delays:
            rec = json.loads((out / agent / f"uplink={delay}" / "record.json").read_text())
            eps = rec["episodes"]
            ds = np.mean([e["driving_score"] for e in eps])
            rc = np.mean([e["route_completion"] for e in eps])
            counts = [sum(e["infractions"][k] for e in eps) for k in kinds]
            print(f"  {agent:<8}{delay:>6}{ds:>8.1f}{rc:>8.1f}  {counts}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delays", default="0,2,4,6,8,10,14,20")
    ap.add_argument("--weathers", default="ClearNoon")
    ap.add_argument("--out", type=Path, default=Path("bench_out/delay_margin"))
    ap.add_argument("--skip-runs", action="store_true")
    args = ap.parse_args()
    analysis(World.tau)
    if not args.skip_runs:
        measured([int(d) for d in args.delays.split(",")], args.weathers, args.out.resolve())


if __name__ == "__main__":
    main()
