"""BPG (HEVC intra) through libbpg's binaries, or the same x265 core through libheif.

libbpg's ``bpgenc`` / ``bpgdec`` are in no Debian or PyPI package. When they are missing,
``backend="auto"`` falls back, with a warning, to x265 inside pillow-heif; the backend
in use is the plugin's ``backend`` attribute and ``Payload.meta["backend"]``, so records
and tables say which one produced the numbers.

Backends
--------
``bpg``
    ``bpgenc -q QP -f 420`` and ``bpgdec`` as subprocesses; the stream is the .bpg file.
``pillow_heif``
    x265 in-process through pillow-heif (libheif), constant QP set directly with the
    x265 option ``qp`` (libheif's own ``quality`` knob would mean CRF = (100 - q) / 2,
    a different rate control, so it is bypassed: QP means what it means for bpgenc).
``heif_cli``
    libheif's ``heif-enc -p x265:qp=QP`` and ``heif-convert`` as subprocesses (Debian
    ``libheif-examples``), same encoder and options as ``pillow_heif``.

Both HEIF backends run x265 without its thread pool (``pools=none``): building the pool
for every frame costs more than the parallelism saves on a 96x256 frame (~5 ms instead
of ~12 ms per encode here, streams within a few bytes).

The HEIF backends do not transmit the HEIF file: its boxes (~300 bytes, more than a
tenth of a stream at the paper's ratio) are fixed by the session's configuration, as
BPG's ~10-byte header is. The stream is the HEVC data itself: the parameter-set NAL
units (VPS, SPS, PPS) each as ``u16`` length + NAL, then the coded slice NALs as
libheif stores them (``u32`` length + NAL). The receiver rebuilds the container around
them from the frame shape in ``meta`` and the session constants (4:2:0, 8 bit, the
colour description x265 was given), taking profile and level from the received SPS.
"""

from __future__ import annotations

import io
import shutil
import struct
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tocd_bench.contract import Payload, PluginConfig, RateControlledCodec, register_codec

from ._tools import run_tool, stderr_tail

BACKENDS = ("auto", "bpg", "pillow_heif", "heif_cli")
X265_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                "slower", "veryslow", "placebo")


@dataclass
class BpgConfig(PluginConfig):
    qp: int = 29  # HEVC quantisation parameter, 0 (best) .. 51 (smallest)
    target_ratio: float | None = None  # l_z / l_x per frame; null: use `qp`
    backend: str = "auto"  # auto | bpg | pillow_heif | heif_cli (auto: bpg, else pillow_heif)
    bpgenc: str = "bpgenc"  # path, or a name looked up on PATH
    bpgdec: str = "bpgdec"
    heif_enc: str = "heif-enc"  # heif_cli backend
    heif_convert: str = "heif-convert"
    preset: str = "ultrafast"  # x265 preset of the pillow_heif and heif_cli backends
    timeout_s: float = 5.0  # per external tool call [s]


@register_codec("bpg", config=BpgConfig)
class BpgCodec(RateControlledCodec):
    """BPG / HEVC intra at a QP (bpgenc, or x265 via libheif when libbpg is missing).

    The knob is k = 51 - QP; with ``target_ratio`` the search runs over QP.
    ``meta["quality"]`` is the QP used and ``meta["backend"]`` the backend.

    Input
    -----
    image : [H, W, 3] uint8 RGB (H, W >= 16 for x265).

    Output
    ------
    Payload.data: the .bpg file (``bpg``) or the bare HEVC stream (HEIF backends).
    """

    k_min, k_max = 0, 51

    def __init__(self, cfg: BpgConfig) -> None:
        if not 0 <= cfg.qp <= 51:
            raise ValueError(f"codec.qp must be in 0..51, got {cfg.qp}")
        if cfg.backend not in BACKENDS:
            raise ValueError(f"unknown codec.backend {cfg.backend!r}; choose from "
                             f"{', '.join(BACKENDS)}")
        if cfg.preset not in X265_PRESETS:
            raise ValueError(f"unknown codec.preset {cfg.preset!r}; choose from "
                             f"{', '.join(X265_PRESETS)}")
        if not cfg.timeout_s > 0:
            raise ValueError(f"codec.timeout_s must be > 0, got {cfg.timeout_s}")
        super().__init__(cfg)
        self.backend = self._pick_backend(cfg)

    @property
    def label(self) -> str:
        return f"bpg ({self.backend})"

    def _pick_backend(self, cfg: BpgConfig) -> str:
        enc, dec = shutil.which(cfg.bpgenc), shutil.which(cfg.bpgdec)
        if cfg.backend == "auto":
            if enc and dec:
                self._bpg = (enc, dec)
                return "bpg"
            warnings.warn(
                f"{cfg.bpgenc if not enc else cfg.bpgdec} not found on PATH (libbpg is not "
                "installed): codec bpg falls back to x265 through pillow-heif "
                "(backend=pillow_heif); results are labelled with it",
                RuntimeWarning, stacklevel=2,  # one location: Python shows it once
            )
            return "pillow_heif"
        if cfg.backend == "bpg":
            for tool, found in ((cfg.bpgenc, enc), (cfg.bpgdec, dec)):
                if not found:
                    raise ValueError(f"{tool} not found on PATH; install libbpg or set "
                                     "codec.backend=pillow_heif")
            assert enc and dec
            self._bpg = (enc, dec)
        elif cfg.backend == "heif_cli":
            enc, dec = shutil.which(cfg.heif_enc), shutil.which(cfg.heif_convert)
            for tool, found in ((cfg.heif_enc, enc), (cfg.heif_convert, dec)):
                if not found:
                    raise ValueError(f"{tool} not found on PATH; install libheif-examples or "
                                     "set codec.backend=pillow_heif")
            assert enc and dec
            self._heif_cli = (enc, dec)
        return cfg.backend

    def fixed_k(self) -> int:
        return 51 - self.cfg.qp

    def quality_of(self, k: int) -> int:
        return 51 - k

    def describe(self, k: int) -> str:
        return f"qp {51 - k}"

    def encode(self, image: np.ndarray) -> Payload:
        payload = super().encode(image)
        payload.meta["backend"] = self.backend
        return payload

    # -- backends ------------------------------------------------------------------------

    def encode_at(self, image: np.ndarray, k: int) -> bytes:
        qp = 51 - k
        if self.backend == "pillow_heif":
            import pillow_heif

            out = io.BytesIO()
            pillow_heif.encode(
                "RGB", (image.shape[1], image.shape[0]), image.tobytes(), out,
                enc_params={"x265:qp": str(qp), "chroma": "420", "preset": self.cfg.preset,
                            "x265:pools": "none"},
            )
            return heif_to_stream(out.getvalue())
        with tempfile.TemporaryDirectory(prefix="tocd_bpg_") as tmp:
            src, dst = Path(tmp, "in.png"), Path(tmp, "out")
            if not cv2.imwrite(str(src), image[..., ::-1]):
                raise RuntimeError(f"cannot write a temporary PNG in {tmp}")
            if self.backend == "bpg":
                cmd = [self._bpg[0], "-q", str(qp), "-f", "420", "-o", str(dst), str(src)]
            else:
                cmd = [self._heif_cli[0], "-p", f"x265:qp={qp}", "-p", "chroma=420",
                       "-p", f"preset={self.cfg.preset}", "-p", "x265:pools=none",
                       "-o", str(dst), str(src)]
            proc = run_tool(cmd, self.cfg.timeout_s)
            if proc.returncode != 0 or not dst.is_file():
                raise RuntimeError(f"{Path(cmd[0]).name} failed: {stderr_tail(proc)}")
            data = dst.read_bytes()
        return data if self.backend == "bpg" else heif_to_stream(data)

    def decode_bytes(self, data: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
        if self.backend == "pillow_heif":
            import pillow_heif

            heif = pillow_heif.open_heif(io.BytesIO(stream_to_heif(data, shape)),
                                         convert_hdr_to_8bit=True)
            return np.asarray(heif)
        with tempfile.TemporaryDirectory(prefix="tocd_bpg_") as tmp:
            src, dst = Path(tmp, "in"), Path(tmp, "out.png")
            if self.backend == "bpg":
                src.write_bytes(data)
                cmd = [self._bpg[1], "-o", str(dst), str(src)]
            else:
                src.write_bytes(stream_to_heif(data, shape))
                cmd = [self._heif_cli[1], str(src), str(dst)]
            try:
                proc = run_tool(cmd, self.cfg.timeout_s)
            except RuntimeError:  # a decoder stuck on a damaged stream: the frame is lost
                return None
            bgr = cv2.imread(str(dst), cv2.IMREAD_COLOR) if proc.returncode == 0 else None
        return None if bgr is None else bgr[..., ::-1]


# --------------------------------------------------------------------- HEIF <-> HEVC stream

# Session constants of the HEIF backends: what libheif writes for an 8-bit 4:2:0 RGB
# frame (brands; handler; one hvc1 item; nclx BT.709 primaries, sRGB transfer, BT.601
# matrix, full range; 3x8-bit pixi; item 1 -> properties 1 (essential), 2, 3, 4).
_FTYP = bytes.fromhex("0000001c6674797068656963000000006d696631686569636d696166")
_HDLR = bytes.fromhex("0000002168646c7200000000000000007069637400000000000000000000000000")
_IINF = bytes.fromhex("0000002369696e6600000000000100000015696e666502000000000100006876633100")
_PITM = bytes.fromhex("0000000e7069746d000000000001")
_COLR = bytes.fromhex("00000013636f6c726e636c780001000d000680")
_PIXI = bytes.fromhex("00000010706978690000000003080808")
_IPMA = bytes.fromhex("0000001769706d61000000000000000100010481020304")
# hvcC after profile/tier/level: min_spatial_segmentation 0, parallelism 0, chroma 4:2:0,
# 8-bit luma and chroma, frame rate 0, one temporal layer, nested, 4-byte NAL lengths.
_HVCC_TAIL = bytes.fromhex("f000fcfdf8f800000f")


def _box(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", 8 + len(payload)) + kind + payload


def _children(buf: bytes, start: int, end: int) -> dict[bytes, tuple[int, int]]:
    """First box of each type in ``buf[start:end]``: type -> (payload start, box end)."""
    found: dict[bytes, tuple[int, int]] = {}
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack_from(">I4s", buf, pos)
        if size < 8 or pos + size > end:
            raise ValueError("malformed HEIF box")
        found.setdefault(kind, (pos + 8, pos + size))
        pos += size
    return found


def heif_to_stream(heif: bytes) -> bytes:
    """The HEVC stream (parameter sets + slices) of a single-image HEIF from libheif."""
    top = _children(heif, 0, len(heif))
    m0, m1 = top[b"meta"]
    meta = _children(heif, m0 + 4, m1)  # meta is a full box: skip version/flags
    p0, p1 = meta[b"iprp"]
    ipco = _children(heif, *_children(heif, p0, p1)[b"ipco"])
    if heif[slice(*ipco[b"colr"])] != _COLR[8:]:
        raise RuntimeError("the HEVC encoder wrote an unexpected colour description")
    h0, h1 = ipco[b"hvcC"]
    if heif[h0 + 16:h0 + 19] != _HVCC_TAIL[3:6] or heif[h0 + 21] & 3 != 3:
        raise RuntimeError("the HEVC encoder did not write 8-bit 4:2:0 with 4-byte lengths")
    nals, pos = [], h0 + 23
    for _ in range(heif[h0 + 22]):
        count = struct.unpack_from(">H", heif, pos + 1)[0]
        pos += 3
        for _ in range(count):
            size = struct.unpack_from(">H", heif, pos)[0]
            nals.append(heif[pos:pos + 2 + size])
            pos += 2 + size
    i0 = meta[b"iloc"][0]
    version, sizes = heif[i0], heif[i0 + 4]
    if (version, sizes, heif[i0 + 5]) != (0, 0x44, 0x40) or heif[i0 + 7] != 1 or heif[i0 + 6]:
        raise RuntimeError("unexpected HEIF item layout from the HEVC encoder")
    base, n_ext, offset, length = struct.unpack_from(">IHII", heif, i0 + 12)
    if n_ext != 1:
        raise RuntimeError("unexpected HEIF item layout from the HEVC encoder")
    return bytes([len(nals)]) + b"".join(nals) + heif[base + offset:base + offset + length]


def _unescape(nal: bytes) -> bytes:
    """Drop HEVC emulation-prevention bytes (00 00 03 -> 00 00)."""
    return nal.replace(b"\x00\x00\x03", b"\x00\x00")


def stream_to_heif(stream: bytes, shape: tuple[int, int, int]) -> bytes:
    """Rebuild the HEIF file around a received HEVC stream (inverse of heif_to_stream).

    Raises ValueError on a stream too damaged to frame; what is inside the NAL units is
    left to the HEVC decoder.
    """
    pos, arrays = 1, {}
    for _ in range(stream[0]):
        size = struct.unpack_from(">H", stream, pos)[0]
        nal = stream[pos + 2:pos + 2 + size]
        if len(nal) != size or size < 3:
            raise ValueError("truncated parameter set")
        arrays.setdefault((nal[0] >> 1) & 0x3F, []).append(nal)
        pos += 2 + size
    if 33 not in arrays:  # SPS
        raise ValueError("no SPS")
    sps = _unescape(arrays[33][0])
    if len(sps) < 15:
        raise ValueError("truncated SPS")
    hvcc = b"\x01" + sps[3:15] + _HVCC_TAIL + bytes([len(arrays)])
    for nal_type, nals in arrays.items():
        hvcc += struct.pack(">BH", 0x40 | nal_type, len(nals))  # as libheif: reserved bit set
        hvcc += b"".join(struct.pack(">H", len(n)) + n for n in nals)
    slices = stream[pos:]
    ispe = _box(b"ispe", struct.pack(">III", 0, shape[1], shape[0]))
    iprp = _box(b"iprp", _box(b"ipco", _box(b"hvcC", hvcc) + _COLR + ispe + _PIXI) + _IPMA)

    def iloc(base: int) -> bytes:
        return _box(b"iloc", struct.pack(">IBBHHHIHII", 0, 0x44, 0x40, 1, 1, 0, base, 1, 0,
                                         len(slices)))

    def meta(base: int) -> bytes:
        return _box(b"meta", bytes(4) + _HDLR + iloc(base) + _IINF + _PITM + iprp)

    base = len(_FTYP) + len(meta(0)) + 8  # the slices start after mdat's header
    return _FTYP + meta(base) + _box(b"mdat", slices)
