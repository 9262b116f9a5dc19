"""Each image decoder survives >= 1000 corrupted streams: no exception, no crash, no hang.

The decoders are C libraries (libjpeg-turbo, OpenJPEG, libde265): a crash would take the
interpreter with it and a hang would never return, so each codec is fuzzed in a child
process (this file run as a script) under a wall-clock limit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

N_STREAMS = 1000
LIMIT_S = 120  # generous: a healthy run takes a few seconds; only a hang gets near it
BLOCK_BYTES = 256  # one 2048-bit LDPC information block of the paper's link


def corrupt(data: np.ndarray, case: int, rng: np.random.Generator) -> np.ndarray:
    """Case ``case % 5`` of the damage a stream can suffer, applied to ``[n]`` uint8."""
    d = data.copy()
    kind = case % 5
    if kind == 0:  # scattered bit errors
        bits = rng.integers(0, 8 * d.size, rng.integers(1, 65))
        np.bitwise_xor.at(d, bits // 8, (1 << (bits % 8)).astype(np.uint8))
    elif kind == 1:  # truncated
        d = d[: rng.integers(0, d.size)]
    elif kind == 2:  # garbage of any length
        d = rng.integers(0, 256, rng.integers(0, 2 * d.size), dtype=np.uint8)
    elif kind == 3:  # a failed code block: its hard decisions at a bit error rate of 1-20 %
        start = BLOCK_BYTES * rng.integers(0, -(-d.size // BLOCK_BYTES))
        block = d[start:start + BLOCK_BYTES]
        flips = rng.random((block.size, 8)) < rng.uniform(0.01, 0.2)
        block ^= np.packbits(flips, axis=1)[:, 0]
    else:  # headers hit
        head = min(d.size, 64)
        bits = rng.integers(0, 8 * head, rng.integers(1, 9))
        np.bitwise_xor.at(d, bits // 8, (1 << (bits % 8)).astype(np.uint8))
    return d


def fuzz(name: str, frame: np.ndarray, n: int, seed: int) -> dict:
    """Decode ``n`` corrupted streams of one codec; returns counts of outcomes."""
    from tocd_bench_plugins.codecs.bpg import BpgCodec, BpgConfig
    from tocd_bench_plugins.codecs.jpeg import JpegCodec, JpegConfig
    from tocd_bench_plugins.codecs.jpeg2000 import Jpeg2000Codec, Jpeg2000Config

    from tocd_bench.contract import Payload

    warnings.simplefilter("ignore")  # the bpg fallback notice
    cls, cfg = {"jpeg": (JpegCodec, JpegConfig), "jpeg2000": (Jpeg2000Codec, Jpeg2000Config),
                "bpg": (BpgCodec, BpgConfig)}[name]
    codec = cls(cfg(name=name))
    payload = codec.encode(frame)
    data = np.frombuffer(payload.data, np.uint8)
    rng = np.random.default_rng(seed)
    decoded = 0
    for case in range(n):
        damaged = Payload(data=corrupt(data, case, rng).tobytes(), meta=dict(payload.meta))
        out = codec.decode(damaged, None)
        if out.ok:
            assert out.image.shape == frame.shape and out.image.dtype == np.uint8
            decoded += 1
    return {"codec": name, "backend": getattr(codec, "backend", ""), "streams": n,
            "decoded": decoded, "failed": n - decoded}


@pytest.fixture(scope="module")
def frame_file(tmp_path_factory) -> Path:
    from tocd_bench.contract import Action, registry

    registry.discover()
    world = registry.create("world", "pymunk_town")
    town = world.towns("test")[0]
    world.reset(2, {"town": town, "route": world.routes(town)[0],
                    "weather": world.weathers()[-1]})
    for _ in range(5):
        obs, *_ = world.step(Action(throttle=0.7))
    path = tmp_path_factory.mktemp("fuzz") / "frame.npy"
    np.save(path, obs.image)
    return path


@pytest.mark.parametrize("name", ["jpeg", "jpeg2000", "bpg"])
def test_decoder_survives_corrupted_streams(name: str, frame_file: Path) -> None:
    proc = subprocess.run(
        [sys.executable, __file__, name, str(N_STREAMS), "0", str(frame_file)],
        capture_output=True, timeout=LIMIT_S, check=False,
    )
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    result = json.loads(proc.stdout.decode().strip().splitlines()[-1])
    assert result["streams"] == N_STREAMS == result["decoded"] + result["failed"]
    # the corruptions are not all fatal: some frames come out damaged, some are lost
    assert 0 < result["decoded"] < N_STREAMS


if __name__ == "__main__":
    codec_name, count, seed_value, frame_path = sys.argv[1:5]
    report = fuzz(codec_name, np.load(frame_path), int(count), int(seed_value))
    print(json.dumps(report))
