"""Wall time of ``tocd-bench --help`` and ``tocd-bench plugins`` (target < 1 s each).

Each command runs as a fresh process, ``--repeats`` times (median reported), next to
the interpreter's own start-up (``python -c pass``) measured in the same run, so
that a slow machine shows up as a slow baseline rather than a slow CLI. Then
``python -X importtime`` names the heaviest imports of ``plugins``: a plugin that
imports torch or Sionna at module level makes every listing slow (keep such
imports inside the functions that need them).

Usage: ``python bench/bench_cli.py [--repeats 5]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HEAVY = ("torch", "sionna", "tensorflow", "jax", "matplotlib", "scipy", "pandas")
TARGET = 1.0  # [s]


def _command() -> list[str]:
    script = Path(sys.executable).with_name("tocd-bench")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from tocd_bench.cli import main; sys.exit(main())"]


def _time(argv: list[str], repeats: int, cwd: str) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return times


def _import_profile(cwd: str) -> list[tuple[float, str]]:
    """Packages imported by ``plugins`` (any depth), cumulative time [s], slowest first."""
    code = "import sys; from tocd_bench.cli import main; main(['plugins', '--format', 'json'])"
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", code], cwd=cwd,
                          capture_output=True, text=True, check=True)
    rows = []
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = (part.strip() for part in line[len("import time:"):].split("|"))
        if "." not in name:  # packages, not their submodules
            rows.append((int(cumulative) / 1e6, name))
    return sorted(rows, reverse=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    cli = _command()
    # An empty folder: no ./tocd_plugins of the checkout in the listing.
    with tempfile.TemporaryDirectory() as cwd:
        env_note = os.environ.get("TOCD_PLUGIN_PATH")
        cases = [
            ("python -c pass (baseline)", [sys.executable, "-c", "pass"]),
            ("tocd-bench --help", [*cli, "--help"]),
            ("tocd-bench plugins", [*cli, "plugins"]),
            ("tocd-bench plugins --format json", [*cli, "plugins", "--format", "json"]),
        ]
        _time(cases[2][1], 1, cwd)  # warm the file cache and __pycache__
        print(f"CLI wall time, median of {args.repeats} fresh processes "
              f"(target < {TARGET:.1f} s; {os.cpu_count()} CPUs)")
        if env_note:
            print(f"  TOCD_PLUGIN_PATH={env_note}")
        if os.environ.get("PYTHONDONTWRITEBYTECODE"):
            print("  PYTHONDONTWRITEBYTECODE is set: each process compiles the checkout's modules "
                  "from source (unset it to time what an install with __pycache__ gets)")
        baseline = None
        for label, argv in cases:
            times = _time(argv, args.repeats, cwd)
            median = statistics.median(times)
            baseline = median if baseline is None else baseline
            extra = "" if label.endswith("(baseline)") else (
                f"  (+{median - baseline:.3f} s over baseline)"
                + ("" if median < TARGET else "  ABOVE TARGET")
            )
            print(f"  {label:34s} {median:7.3f} s  [min {min(times):.3f}, "
                  f"max {max(times):.3f}]{extra}")

        profile = _import_profile(cwd)
        print("heaviest top-level imports of `tocd-bench plugins` (cumulative):")
        for seconds, name in profile[:8]:
            print(f"  {name:28s} {seconds:6.3f} s")
        heavy = [name for _, name in profile if name in HEAVY]
        if heavy:
            print(f"WARNING: `plugins` imports {', '.join(heavy)}: some plugin imports them at "
                  "module level; move those imports inside the functions that use them.")
        else:
            print(f"no heavy imports ({', '.join(HEAVY)}) during `plugins`")


if __name__ == "__main__":
    main()
