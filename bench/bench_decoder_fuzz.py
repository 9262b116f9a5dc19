"""Benchmark: corrupted streams through every byte codec's decoder, in a watched process.

What a noisy link hands a decoder is a damaged stream; the loop needs ``decode`` to return
(an image, damaged or not, or ``ok=False``) every time, quickly. Per codec, streams of
real camera frames (``pymunk_town``, every weather) are corrupted ``--streams`` times:
random bit flips (1-16), burst overwrites, truncation, bytes inserted or deleted, and
header-region flips, seeded. A child process decodes them one by one; the parent counts

* crashes: an exception that escapes ``decode``, or the decoder process dying (a signal);
* hangs: a decode that takes longer than ``--hang-s`` (the child is killed and restarted);
* the slowest decode, against the median decode of the clean streams measured in the same
  run (the baseline), and how many streams decoded ok, ok but damaged, or failed.

    .venv/bin/python bench/bench_decoder_fuzz.py [--streams 10000] [--codecs jpeg,jpeg2000,bpg]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import time
import warnings
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_codecs import collect_frames  # noqa: E402 - sibling script, not a package

from tocd_bench.contract import Payload, registry  # noqa: E402

MUTATIONS = ("flips", "burst", "truncate", "insert", "delete", "header")


def make_codec(name: str):
    registry.discover()
    with warnings.catch_warnings():  # bpg says once that it falls back to pillow_heif
        warnings.simplefilter("ignore")
        return registry.create("codec", name)


def corrupt(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One damaged copy of ``data`` and the mutation that made it."""
    buf = bytearray(data)
    kind = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
    n = len(buf)
    if kind == "flips":
        for at in rng.integers(0, n, int(rng.integers(1, 17))):
            buf[at] ^= 1 << int(rng.integers(8))
    elif kind == "burst":
        at = int(rng.integers(n))
        size = int(rng.integers(1, 65))
        buf[at:at + size] = rng.integers(0, 256, min(size, n - at), dtype=np.uint8).tobytes()
    elif kind == "truncate":
        del buf[int(rng.integers(1, n)):]
    elif kind == "insert":
        at = int(rng.integers(n))
        buf[at:at] = rng.integers(0, 256, int(rng.integers(1, 33)), dtype=np.uint8).tobytes()
    elif kind == "delete":
        at = int(rng.integers(n))
        del buf[at:at + int(rng.integers(1, 33))]
    else:  # the first 64 bytes: markers, sizes, tables
        for at in rng.integers(0, min(64, n), int(rng.integers(1, 5))):
            buf[at] = int(rng.integers(256))
    return kind, bytes(buf)


def _decoder(name: str, conn: Connection) -> None:
    """Child: decode each ``(data, meta)`` received; answer ``(state, seconds)``."""
    codec = make_codec(name)
    while True:
        job = conn.recv()
        if job is None:
            return
        data, meta = job
        t0 = time.perf_counter()
        try:
            out = codec.decode(Payload(data=data, meta=meta), None)
            state = "failed" if not out.ok else "damaged" if out.damaged else "ok"
        except Exception as exc:  # noqa: BLE001 - what escapes decode is what we count
            state = f"raised {type(exc).__name__}: {exc}"
        conn.send((state, time.perf_counter() - t0))


class WatchedDecoder:
    """A decoder child that is restarted after it dies or hangs."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._start()

    def _start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_decoder, args=(self.name, child), daemon=True)
        self.proc.start()

    def decode(self, data: bytes, meta: dict, hang_s: float) -> tuple[str, float]:
        self.conn.send((data, meta))
        t0 = time.perf_counter()
        if not self.conn.poll(hang_s):
            self.proc.kill()
            self.proc.join()
            self._start()
            return "hang", time.perf_counter() - t0
        try:
            return self.conn.recv()
        except EOFError:  # the decoder process died on this stream
            self.proc.join()
            code = self.proc.exitcode
            self._start()
            return f"died (exit {code})", time.perf_counter() - t0

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(5)


def fuzz(name: str, frames: list[np.ndarray], streams: int, hang_s: float, seed: int,
         progress: Progress) -> dict:
    codec = make_codec(name)
    clean = [codec.encode(f) for f in frames]
    decoder = WatchedDecoder(name)
    # the first decode in a fresh process loads libraries: not part of the baseline
    decoder.decode(clean[0].data, clean[0].meta, 60.0)
    baseline = [decoder.decode(p.data, p.meta, 60.0)[1] for p in clean]
    rng = np.random.default_rng(seed)
    states: dict[str, int] = {}
    crashes: list[str] = []
    slowest = (0.0, "")
    task = progress.add_task(name, total=streams)
    for _ in range(streams):
        payload = clean[int(rng.integers(len(clean)))]
        kind, data = corrupt(payload.data, rng)
        state, seconds = decoder.decode(data, payload.meta, hang_s)
        key = state if state in ("ok", "damaged", "failed", "hang") else "crash"
        states[key] = states.get(key, 0) + 1
        if key == "crash":
            crashes.append(f"{kind}: {state}")
        if key != "hang" and seconds > slowest[0]:
            slowest = (seconds, kind)
        progress.advance(task)
    decoder.close()
    return {"codec": name, "states": states, "crashes": crashes, "slowest": slowest,
            "baseline_ms": 1e3 * statistics.median(baseline)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=10_000, help="corrupted streams per codec")
    parser.add_argument("--codecs", default="jpeg,jpeg2000,bpg")
    parser.add_argument("--frames", type=int, default=40, help="camera frames to corrupt")
    parser.add_argument("--hang-s", type=float, default=5.0, help="a decode slower is a hang")
    parser.add_argument("--town", default="test_town05")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    registry.discover()
    frames = collect_frames(args.frames, args.town)
    console = Console()
    if not console.is_terminal:  # a pipe or a log: room for every column
        console.width = 120
    results = []
    with Progress(console=console) as progress:
        for name in args.codecs.split(","):
            results.append(fuzz(name, frames, args.streams, args.hang_s, args.seed, progress))
    table = Table(title=f"{args.streams} corrupted streams per codec, from {len(frames)} "
                        f"frames of {args.town} (hang: a decode over {args.hang_s:g} s)")
    for col in ("codec", "crashes", "hangs", "ok", "damaged", "failed", "clean ms",
                "slowest ms", "slowest by"):
        table.add_column(col, justify="left" if col in ("codec", "slowest by") else "right")
    for r in results:
        s = r["states"]
        table.add_row(r["codec"], str(len(r["crashes"])), str(s.get("hang", 0)),
                      str(s.get("ok", 0)), str(s.get("damaged", 0)), str(s.get("failed", 0)),
                      f"{r['baseline_ms']:.2f}", f"{1e3 * r['slowest'][0]:.2f}", r["slowest"][1])
    console.print(table)
    console.print("clean ms: median decode of the clean streams (the baseline); slowest ms: "
                  "the slowest decode of a corrupted one, and the mutation that made it")
    for r in results:
        for line in r["crashes"][:5]:
            console.print(f"{r['codec']} crash: {line}")


if __name__ == "__main__":
    main()
