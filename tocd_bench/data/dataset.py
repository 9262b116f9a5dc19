"""Driving datasets on disk: episode shards, a manifest with a content hash, a streaming reader.

A dataset is a folder::

    manifest.json          format, counts, fields, shard list (file, sha256, ids), config, recipe
    shard-00000.npz        one episode: per-slot arrays + the frames (PNG, or raw pixels)
    shard-00001.npz        ...

Each shard is a zip of ``.npy`` members (``numpy.load`` reads it), written with fixed
timestamps so that the same episode gives the same bytes, and atomically (a
temporary file, then ``os.replace``); the manifest is written last, so a folder
without one is an unfinished collection. Members, ``n`` the episode's slots:

- the frames, in the manifest's ``image.encoding``:

  - ``png`` (the default): ``png`` ``[bytes]`` uint8, each frame a lossless PNG,
    concatenated (OpenCV, zlib level 1, RLE strategy, SUB filter: ~45 KB for a 96 x 256
    frame of the pymunk town with its camera noise against 74 KB raw, 0.7 ms to encode,
    0.45-0.8 ms to decode; the default filter choice saves 2 % and costs 1.3 ms);
    ``png_offsets`` ``[n + 1]`` int64: frame i is ``png[offsets[i]:offsets[i + 1]]``;
  - ``raw``: ``frames`` ``[n, H, W, 3]`` uint8, the pixels themselves: 1.6 times the
    disk, and nothing to decode, which is up to a third of a small network's training step
    on two cores (docs/learning);
- one array ``[n, *shape]`` per entry of :func:`slot_fields` (m_t, the labeller's
  action and plan, the executed command, the perturbation flag, the future actions, and
  the labeller's scene facts when it has any: ``affordances``, named in the manifest).

A set written with ``slot_stride`` k (the manifest's, 1 for older sets) keeps every k-th
slot of each episode (slots 0, k, 2k, ...), its labels derived from the whole episode
first: neighbouring slots 50 ms apart show nearly the same frame, so a set of k times as
many episodes, each thinned so, holds k times as many scenes in the same disk and in the
same training steps. Row ``r`` of a shard is then slot ``r k`` of its episode.

The content hash is the SHA-256 of the shards' ``name sha256`` lines in order: it
changes with any recorded byte and with nothing else (not the output path, the
recipe or the wall time). :class:`Dataset` checks the manifest, that every shard is
there with its size and hash, and each shard's hash again as it streams it; a
problem raises :class:`DatasetError` with one line naming the file.

This module knows no plugin: the collector (:mod:`tocd_bench.data.collect`) fills it.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tocd_bench.report.results import atomic_write

FORMAT = "tocd-bench-dataset"
VERSION = 1
MANIFEST = "manifest.json"
IMAGE_ENCODINGS = ("png", "raw")
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member timestamps: same content, same bytes
_IDS = ("town", "route", "weather", "episode")  # per-shard ids every sample carries


class DatasetError(ValueError):
    """A dataset that cannot be used; the one-line message names the file."""


@dataclass(frozen=True)
class FieldSpec:
    """One per-slot array: numpy dtype name and shape after the slot axis."""

    dtype: str
    shape: tuple[int, ...]
    doc: str = ""


def slot_fields(plan_slots: int, future_slots: int,
                affordances: Sequence[str] = ()) -> dict[str, FieldSpec]:
    """The per-slot arrays of a shard (and of a sample), in storage order.

    Parameters
    ----------
    plan_slots : int
        P, slots of the labeller's planned trajectory (the expert's: 40).
    future_slots : int
        K, future actions recorded per slot.
    affordances : sequence of str
        Names of the labeller's scene facts per slot (the expert's ``AFFORDANCES``); none:
        no ``affordances`` field.
    """
    f4 = "float32"
    fields = {
        "speed": FieldSpec(f4, (), "ego speed [m/s] (m_t)"),
        "command": FieldSpec("int8", (), "navigation command, RoadOption 1..4 (m_t)"),
        "target_point": FieldSpec(f4, (2,), "next route node, ego frame x fwd, y right [m]"),
        "timestamp": FieldSpec("int32", (), "capture slot t (m_t)"),
        "action": FieldSpec(f4, (3,), "label: the expert's steer, throttle, brake"),
        "executed": FieldSpec(f4, (3,), "the command the car executed (label + noise)"),
        "perturbed": FieldSpec("bool", (), "the executed command is not the label (a noise "
                               "window, or another driver: collect.dagger)"),
        "target_speed": FieldSpec(f4, (), "the expert's target speed [m/s]"),
        "waypoints": FieldSpec(f4, (plan_slots, 2), "planned positions at t+1..t+P, ego [m]"),
        "plan_speeds": FieldSpec(f4, (plan_slots,), "planned speeds at t+1..t+P [m/s]"),
        "future_actions": FieldSpec(f4, (future_slots, 3), "labels at t+1..t+K (0 past end)"),
        "future_mask": FieldSpec("bool", (future_slots,), "future_actions[k] exists"),
    }
    if affordances:
        fields["affordances"] = fact_field(affordances)
    return fields


def fact_field(affordances: Sequence[str]) -> FieldSpec:
    """The ``[len(affordances)]`` float32 column of the labeller's scene facts."""
    return FieldSpec("float32", (len(affordances),),
                     "the labeller's scene facts: " + ", ".join(affordances))


def future_actions(actions: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The actions at ``t + 1 .. t + k`` for every slot t of an episode, padded at its end.

    Input
    -----
    actions : [n, 3] float32
        An episode's actions.
    k : int
        Horizon [slots].

    Output
    ------
    future : [n, k, 3] float32
        ``future[t, j] = actions[t + 1 + j]``, zeros past the episode's end.
    mask : [n, k] bool
        Whether ``future[t, j]`` exists (``t + 1 + j < n``).
    """
    n = len(actions)
    future = np.zeros((n, k, actions.shape[1]), np.float32)
    mask = np.zeros((n, k), bool)
    for j in range(k):
        m = n - 1 - j  # slots t with t + 1 + j < n
        if m <= 0:
            break
        future[:m, j] = actions[1 + j:]
        mask[:m, j] = True
    return future, mask


def encode_image(image: np.ndarray) -> bytes:
    """``[H, W, 3]`` uint8 RGB frame -> lossless PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", image[:, :, ::-1], [
        cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
        cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB])
    if not ok:
        raise RuntimeError(f"PNG encoding failed for a frame of shape {image.shape}")
    return buf.tobytes()


def decode_image(data: np.ndarray | bytes) -> np.ndarray:
    """PNG bytes -> ``[H, W, 3]`` uint8 RGB frame."""
    import cv2

    rgb = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        raise ValueError("not a PNG frame")
    return rgb


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def content_hash(shards: Sequence[dict[str, Any]]) -> str:
    """SHA-256 over the shards' ``file sha256`` lines, in order."""
    return _sha256("".join(f"{s['file']} {s['sha256']}\n" for s in shards).encode())


def _zip_arrays(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` (stored, not deflated: the frames are PNG already) with fixed timestamps."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as z:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
            info.external_attr = 0o644 << 16
            with z.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)
    return buffer.getvalue()


# ------------------------------------------------------------------ writing


class DatasetWriter:
    """Writes episode shards, then the manifest, into ``folder``.

    Parameters
    ----------
    folder : Path
        Output folder (created); it must not already hold a manifest.
    image_shape : tuple[int, int, int]
        ``(H, W, 3)`` of every frame.
    plan_slots, future_slots, affordances :
        See :func:`slot_fields`.
    image_encoding : str
        How the shards store the frames, one of :data:`IMAGE_ENCODINGS` (module docstring).
    slot_stride : int
        Keep every ``slot_stride``-th slot of each episode (module docstring).
    """

    def __init__(self, folder: str | os.PathLike[str], image_shape: tuple[int, int, int],
                 plan_slots: int, future_slots: int, affordances: Sequence[str] = (),
                 image_encoding: str = "png", slot_stride: int = 1) -> None:
        if image_encoding not in IMAGE_ENCODINGS:
            raise ValueError(f"image encoding {image_encoding!r} is not one of "
                             f"{', '.join(IMAGE_ENCODINGS)}")
        if slot_stride < 1:
            raise ValueError(f"slot stride must be >= 1, got {slot_stride}")
        self.folder = Path(folder)
        if (self.folder / MANIFEST).exists():
            raise DatasetError(f"{self.folder / MANIFEST} exists: {self.folder} already holds "
                               "a dataset; pick another output folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.image_shape = tuple(int(v) for v in image_shape)
        self.fields = slot_fields(plan_slots, future_slots, affordances)
        self.affordances = list(affordances)
        self.future_slots = future_slots
        self.image_encoding = image_encoding
        self.slot_stride = int(slot_stride)
        self.shards: list[dict[str, Any]] = []
        self.bytes_images = 0

    def add_episode(self, ids: dict[str, Any], arrays: dict[str, np.ndarray],
                    images: Sequence[np.ndarray]) -> dict[str, Any]:
        """Write one episode as a shard (every ``slot_stride``-th slot of it); returns its
        manifest entry.

        Parameters
        ----------
        ids : dict
            ``town`` (str), ``route`` (int), ``weather`` (str), ``episode`` (int) and any
            extra JSON values (e.g. ``seed``), kept in the manifest entry.
        arrays : dict[str, numpy.ndarray]
            Every field of :func:`slot_fields` but ``future_actions`` and ``future_mask``
            (derived here from ``action``, over the whole episode), each ``[n, *shape]``.
        images : sequence of [H, W, 3] uint8
            The n frames.
        """
        n = len(images)  # an empty episode is refused by add_rows
        future, mask = future_actions(np.asarray(arrays["action"], np.float32), self.future_slots)
        given = {**arrays, "future_actions": future, "future_mask": mask}
        bad = next((k for k, a in given.items() if len(a) != n), None)
        if bad is not None:
            raise ValueError(f"{bad}: {len(given[bad])} slots, the episode has {n} frames")
        k = self.slot_stride
        return self.add_rows(ids, {name: np.asarray(a)[::k] for name, a in given.items()},
                             images[::k])

    def add_rows(self, ids: dict[str, Any], rows: dict[str, np.ndarray],
                 images: Sequence[np.ndarray]) -> dict[str, Any]:
        """Write one shard of rows as they are stored (a copy of another set's shard);
        returns its manifest entry.

        Parameters
        ----------
        ids : dict
            As :meth:`add_episode`'s.
        rows : dict[str, numpy.ndarray]
            Every field of :func:`slot_fields`, each ``[r, *shape]``.
        images : sequence of [H, W, 3] uint8
            The r frames.
        """
        missing = [k for k in _IDS if k not in ids]
        if missing:
            raise ValueError(f"episode ids lack {missing}")
        r = len(images)
        if r == 0:
            raise ValueError("an episode needs at least one slot")
        out: dict[str, np.ndarray] = {}
        for name, spec in self.fields.items():
            if name not in rows:
                raise ValueError(f"episode arrays lack {name!r}")
            a = np.asarray(rows[name]).astype(spec.dtype, copy=False)
            if a.shape != (r, *spec.shape):
                raise ValueError(f"{name}: shape {a.shape}, expected {(r, *spec.shape)}")
            out[name] = a
        extra = set(rows) - set(self.fields)
        if extra:
            raise ValueError(f"unknown episode arrays {sorted(extra)}")
        for image in images:
            if image.shape != self.image_shape or image.dtype != np.uint8:
                raise ValueError(f"frame {image.shape} {image.dtype}, expected "
                                 f"{self.image_shape} uint8")
        frames = self._frame_arrays(images)
        data = _zip_arrays({**frames, **out})
        name = f"shard-{len(self.shards):05d}.npz"
        atomic_write(self.folder / name, data)
        self.bytes_images += int(sum(a.nbytes for k, a in frames.items() if k != "png_offsets"))
        entry = {"file": name, "sha256": _sha256(data), "bytes": len(data), "slots": r,
                 "perturbed_slots": int(out["perturbed"].sum()), **ids}
        self.shards.append(entry)
        return entry

    def _frame_arrays(self, images: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
        if self.image_encoding == "raw":
            return {"frames": np.stack(images)}
        blobs = [encode_image(image) for image in images]
        offsets = np.zeros(len(blobs) + 1, np.int64)
        offsets[1:] = np.cumsum([len(b) for b in blobs])
        return {"png": np.frombuffer(b"".join(blobs), np.uint8), "png_offsets": offsets}

    def finish(self, config: dict[str, Any], recipe: dict[str, Any]) -> dict[str, Any]:
        """Write ``manifest.json`` (atomically, last); returns the manifest."""
        counts: dict[str, Any] = {
            "episodes": len(self.shards),
            "slots": sum(s["slots"] for s in self.shards),
            "perturbed_slots": sum(s["perturbed_slots"] for s in self.shards),
            "bytes": sum(s["bytes"] for s in self.shards),
            "image_bytes": self.bytes_images,
        }
        for key in ("town", "weather"):
            per: dict[str, dict[str, int]] = {}
            for s in self.shards:
                row = per.setdefault(s[key], {"episodes": 0, "slots": 0})
                row["episodes"] += 1
                row["slots"] += s["slots"]
            counts[f"per_{key}"] = dict(sorted(per.items()))
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "content_hash": content_hash(self.shards),
            "counts": counts,
            "image": {"shape": list(self.image_shape), "dtype": "uint8",
                      "encoding": self.image_encoding},
            "fields": {k: {"dtype": v.dtype, "shape": list(v.shape), "doc": v.doc}
                       for k, v in self.fields.items()},
            "future_slots": self.future_slots,
            "slot_stride": self.slot_stride,
            "affordances": self.affordances,
            "shards": self.shards,
            "config": config,
            "recipe": recipe,
        }
        text = json.dumps(manifest, indent=1, default=_plain) + "\n"
        atomic_write(self.folder / MANIFEST, text.encode())
        return manifest


def _plain(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return str(obj)


# ------------------------------------------------------------------ reading


class Dataset:
    """A dataset folder, validated on open, streamed shard by shard.

    Parameters
    ----------
    folder : Path
        Holds ``manifest.json`` and the shards.
    verify : bool
        Also hash every shard now (one read of the set; fails before training starts
        rather than mid-epoch). Each shard's hash is checked again whenever it is read.

    Raises
    ------
    DatasetError
        One line naming the manifest or the shard at fault.
    """

    def __init__(self, folder: str | os.PathLike[str], verify: bool = True) -> None:
        self.folder = Path(folder)
        path = self.folder / MANIFEST
        if not path.is_file():
            raise DatasetError(f"no dataset at {self.folder}: {MANIFEST} is missing "
                               "(an unfinished collection, or the wrong folder)")
        try:
            m = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: unreadable manifest ({exc})") from exc
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise DatasetError(f"{path}: not a {FORMAT} manifest")
        if m.get("version") != VERSION:
            raise DatasetError(f"{path}: format version {m.get('version')!r}, this reader "
                               f"reads {VERSION}")
        try:
            shards = list(m["shards"])
            self.fields = {k: FieldSpec(v["dtype"], tuple(v["shape"]))
                           for k, v in m["fields"].items()}
            self.image_shape = tuple(int(v) for v in m["image"]["shape"])
            self.image_encoding = str(m["image"].get("encoding", "png"))
            counts = m["counts"]
            for s in shards:
                _ = s["file"], s["sha256"], s["bytes"], s["slots"], *(s[k] for k in _IDS)
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: malformed manifest (missing or bad {exc})") from exc
        stride = m.get("slot_stride", 1)
        if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
            raise DatasetError(f"{path}: slot_stride {stride!r} is not a whole number >= 1")
        if self.image_encoding not in IMAGE_ENCODINGS:
            raise DatasetError(f"{path}: image encoding {self.image_encoding!r} is not one of "
                               f"{', '.join(IMAGE_ENCODINGS)} (written by a newer version?)")
        if content_hash(shards) != m.get("content_hash"):
            raise DatasetError(f"{path}: content_hash does not match its shard list")
        if counts.get("episodes") != len(shards) or \
                counts.get("slots") != sum(s["slots"] for s in shards):
            raise DatasetError(f"{path}: counts do not match its shard list")
        for s in shards:
            f = self.folder / s["file"]
            if not f.is_file():
                raise DatasetError(f"shard {f} is missing")
            if f.stat().st_size != s["bytes"]:
                raise DatasetError(f"shard {f}: {f.stat().st_size} bytes, manifest says "
                                   f"{s['bytes']} (truncated or replaced)")
        self.manifest = m
        self.affordances = [str(a) for a in m.get("affordances", [])]  # older sets: none
        self.shards = shards
        self.paths = [self.folder / s["file"] for s in shards]
        self.encodings = [self.image_encoding] * len(shards)  # per shard: a union mixes them
        self.slot_strides = [stride] * len(shards)  # as encodings
        # per shard, the stored fact columns that make up ``affordances`` (None: all of them,
        # in order); a union of sets with different facts keeps the ones they share
        self.fact_columns: list[list[int] | None] = [None] * len(shards)
        if verify:
            self.verify()

    @property
    def content_hash(self) -> str:
        return str(self.manifest["content_hash"])

    def summary(self) -> dict[str, Any]:
        """What a model's recipe records of a collected set it used: ``content_hash``,
        ``counts``, the collection's ``recipe`` and ``collect`` config (one folder)."""
        m = self.manifest
        return {"content_hash": m["content_hash"], "counts": m["counts"],
                "recipe": m["recipe"], "collect": m["config"]["collect"]}

    def __len__(self) -> int:
        """Number of slots (samples)."""
        return int(self.manifest["counts"]["slots"])

    def _read(self, i: int) -> bytes:
        s, f = self.shards[i], self.paths[i]
        try:
            data = f.read_bytes()
        except OSError as exc:
            raise DatasetError(f"shard {f}: unreadable ({exc.strerror or exc})") from exc
        if _sha256(data) != s["sha256"]:
            raise DatasetError(f"shard {f}: sha256 does not match the manifest (corrupt)")
        return data

    def verify(self) -> None:
        """Hash every shard against the manifest."""
        for i in range(len(self.shards)):
            self._read(i)

    def load_shard(self, i: int) -> dict[str, Any]:
        """Shard ``i`` checked and parsed: field arrays ``[n, ...]``, the frames as stored
        (``png`` and ``png_offsets``, still encoded, or ``frames``), and its ids."""
        s, f = self.shards[i], self.paths[i]
        try:
            with np.load(io.BytesIO(self._read(i)), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (ValueError, OSError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"shard {f}: unreadable ({exc})") from exc
        self._select_facts(i, arrays)
        n = s["slots"]
        for name, spec in self.fields.items():
            a = arrays.get(name)
            if a is None or a.dtype != np.dtype(spec.dtype) or a.shape != (n, *spec.shape):
                got = "missing" if a is None else f"{a.dtype} {a.shape}"
                raise DatasetError(f"shard {f}: field {name!r} is {got}, manifest says "
                                   f"{spec.dtype} {(n, *spec.shape)}")
        if self.encodings[i] == "raw":
            frames = arrays.get("frames")
            if frames is None or frames.dtype != np.uint8 or \
                    frames.shape != (n, *self.image_shape):
                raise DatasetError(f"shard {f}: frames do not match the manifest's "
                                   f"{n} x {self.image_shape} uint8")
        else:
            offsets = arrays.get("png_offsets")
            if offsets is None or offsets.shape != (n + 1,) or "png" not in arrays \
                    or offsets[-1] != arrays["png"].size:
                raise DatasetError(f"shard {f}: frame index does not match its frames")
        arrays.update({k: s[k] for k in _IDS})
        return arrays

    def frame(self, shard: dict[str, Any], t: int) -> np.ndarray:
        """Frame ``t`` of a shard from :meth:`load_shard`: ``[H, W, 3]`` uint8 RGB."""
        if "frames" in shard:
            return shard["frames"][t]
        o = shard["png_offsets"]
        return decode_image(shard["png"][o[t]:o[t + 1]])

    def read_fields(self, i: int, names: Sequence[str]) -> dict[str, np.ndarray]:
        """Some per-slot arrays of shard ``i``, read without its frames or a hash check
        (for planning a selection over a whole set; :meth:`load_shard` checks the hash)."""
        f = self.paths[i]
        try:
            with np.load(f, allow_pickle=False) as z:
                return self._select_facts(i, {k: z[k] for k in names})
        except (ValueError, OSError, KeyError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"shard {f}: unreadable ({exc})") from exc

    def _select_facts(self, i: int, arrays: dict[str, Any]) -> dict[str, Any]:
        """``arrays`` of shard ``i`` with its ``affordances`` columns cut to this set's facts
        (in place; a shard too narrow for them is left for the field check to report)."""
        columns, facts = self.fact_columns[i], arrays.get("affordances")
        if columns is not None and facts is not None and facts.ndim == 2 \
                and facts.shape[1] > max(columns):
            arrays["affordances"] = facts[:, columns]
        return arrays

    def read_facts(self, names: Sequence[str], facts: Sequence[str],
                   every: int = 1) -> dict[str, np.ndarray]:
        """Per-slot arrays ``names`` and the named scene facts of every ``every``-th shard,
        concatenated over slots, without frames (for statistics over a whole set).

        Output
        ------
        : dict of ``[N, ...]`` arrays: each field of ``names``, and each fact of ``facts`` as
          its ``[N]`` column of ``affordances``.
        """
        missing = [f for f in facts if f not in self.affordances]
        if missing:
            raise DatasetError(f"dataset {self.folder} has no scene facts {missing}: collect it "
                               "again with the expert labelling")
        read = list(dict.fromkeys([*names, "affordances"] if facts else names))
        shards = [self.read_fields(i, read) for i in range(0, len(self.paths), every)]
        out = {k: np.concatenate([s[k] for s in shards]) for k in read}
        for f in facts:
            out[f] = out["affordances"][:, self.affordances.index(f)]
        return out

    def samples(self, shuffle: bool = False, seed: int = 0, mix: int = 4,
                skip: int = 0, selection: Sequence[np.ndarray] | None = None
                ) -> Iterator[dict]:
        """Stream samples; with ``shuffle``, shards in random order and slots shuffled
        across ``mix`` shards at a time (only those shards' encoded frames in memory).
        The first ``skip`` samples of that order are passed over without decoding
        (resuming mid-epoch). ``selection`` (one array of row indices per shard: slot
        divided by the shard's slot stride) streams only those rows.

        Output
        ------
        : dict per slot: ``image`` ``[H, W, 3]`` uint8, each field of :func:`slot_fields`
          (one slot's array), ``town`` and ``weather`` (str), ``route``, ``episode`` (int),
          ``slot`` (index in its episode).
        """
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.shards)) if shuffle else np.arange(len(self.shards))
        group = max(int(mix), 1) if shuffle else 1
        for g in range(0, len(order), group):
            members = [int(i) for i in order[g:g + group]]
            # the shuffle needs only the manifest's slot counts: skipped groups are not read
            index = [(j, int(t)) for j, i in enumerate(members)
                     for t in (range(self.shards[i]["slots"]) if selection is None
                               else selection[i])]
            if shuffle:
                index = [index[i] for i in rng.permutation(len(index))]
            if skip >= len(index):
                skip -= len(index)
                continue
            index, skip = index[skip:], 0
            loaded = [self.load_shard(i) for i in members]
            for j, t in index:
                sh, stride = loaded[j], self.slot_strides[members[j]]
                sample = {"image": self.frame(sh, t)}
                sample.update({k: sh[k][t] for k in self.fields})
                sample.update({k: sh[k] for k in _IDS})
                sample["slot"] = t * stride
                yield sample

    def batches(self, batch_size: int, shuffle: bool = False, seed: int = 0, mix: int = 4,
                drop_last: bool = False, skip: int = 0,
                selection: Sequence[np.ndarray] | None = None
                ) -> Iterator[dict[str, np.ndarray]]:
        """Stream batches of :meth:`samples`: each key stacked along a new first axis
        (``image`` ``[B, H, W, 3]`` uint8, ``town`` ``[B]`` str, ...)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        chunk: list[dict[str, Any]] = []
        for sample in self.samples(shuffle=shuffle, seed=seed, mix=mix, skip=skip,
                                   selection=selection):
            chunk.append(sample)
            if len(chunk) == batch_size:
                yield _stack(chunk)
                chunk = []
        if chunk and not drop_last:
            yield _stack(chunk)


def reencode(source: Dataset | str | os.PathLike[str], folder: str | os.PathLike[str],
             image_encoding: str, on_shard: Callable[[], None] | None = None,
             shards: Sequence[int] | None = None) -> dict[str, Any]:
    """Copy the dataset ``source`` (a folder, or an open one) into ``folder`` with its
    frames stored as ``image_encoding``: the same frames and per-slot arrays, so another
    content hash; the manifest keeps the collection's config and recipe and names the
    source's hash (``recipe.reencoded_from``, and ``recipe.reencoded_shards`` when
    ``shards``, indices into the source's shard list, copies only those).
    ``on_shard()`` is called after each shard. Returns the new manifest."""
    # each shard's hash is checked as it is read
    src = source if isinstance(source, Dataset) else Dataset(source, verify=False)
    if len(set(src.slot_strides)) > 1:
        raise ValueError(f"{src.folder} mixes slot strides {sorted(set(src.slot_strides))}: "
                         "re-encode its parts one by one")
    writer = DatasetWriter(folder, src.image_shape, src.fields["waypoints"].shape[0],
                           int(src.manifest["future_slots"]), src.affordances, image_encoding,
                           src.slot_strides[0])
    entry_keys = ("file", "sha256", "bytes", "slots", "perturbed_slots")
    for i in range(len(src.shards)) if shards is None else shards:
        shard, entry = src.load_shard(i), src.shards[i]
        ids = {k: v for k, v in entry.items() if k not in entry_keys}
        writer.add_rows(ids, {k: shard[k] for k in src.fields},
                        [src.frame(shard, t) for t in range(entry["slots"])])
        if on_shard is not None:
            on_shard()
    recipe = {**src.manifest["recipe"], "reencoded_from": src.content_hash}
    if shards is not None:
        recipe["reencoded_shards"] = [int(i) for i in shards]
    return writer.finish(src.manifest["config"], recipe)


def open_datasets(folders: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
                  verify: bool = True) -> Dataset:
    """One dataset folder, or several read as one set (their shards in the order given).

    The parts must share the frame size and the per-slot fields (the same ``collect``
    settings for plan and future lengths); e.g. the expert's set and an on-policy
    (``collect.dagger``) set. The labeller's scene facts (``affordances``) are those every
    part has, in the first part's order: a set collected before a fact was recorded still
    mixes with a newer one, without that fact (without any, if one part has none). The
    union's ``content_hash`` hashes the parts' hashes in order, so another mix or order is
    another training set.

    Raises
    ------
    DatasetError
        One line naming the part that does not match the first.
    """
    if isinstance(folders, (str, os.PathLike)):
        return Dataset(folders, verify)
    parts = [Dataset(f, verify) for f in folders]
    if not parts:
        raise DatasetError("no dataset folder given")
    if len(parts) == 1:
        return parts[0]
    first = parts[0]

    def required(fields: dict[str, FieldSpec]) -> dict[str, FieldSpec]:
        return {k: v for k, v in fields.items() if k != "affordances"}

    for d in parts[1:]:
        if d.image_shape != first.image_shape or required(d.fields) != required(first.fields):
            raise DatasetError(f"dataset {d.folder} does not match {first.folder}: frames "
                               f"{d.image_shape} vs {first.image_shape}, fields must be equal "
                               "(collect both with the same world and collect.future_slots)")
    union = copy.copy(first)
    shared = [f for f in first.affordances if all(f in d.affordances for d in parts)]
    union.affordances, union.fields = shared, required(first.fields)
    if shared:
        union.fields["affordances"] = fact_field(shared)
    union.folder = Path(" + ".join(str(d.folder) for d in parts))
    union.shards = [s for d in parts for s in d.shards]
    union.paths = [p for d in parts for p in d.paths]
    union.encodings = [e for d in parts for e in d.encodings]
    union.slot_strides = [k for d in parts for k in d.slot_strides]
    union.fact_columns = [None if not shared or d.affordances == shared
                          else [d.affordances.index(f) for f in shared]
                          for d in parts for _ in d.shards]
    union.manifest = {**first.manifest, "counts": _sum_counts([d.manifest["counts"]
                                                                for d in parts]),
                      "content_hash": _sha256("+".join(d.content_hash for d in parts).encode()),
                      "parts": [{"folder": str(d.folder), "content_hash": d.content_hash,
                                 "counts": d.manifest["counts"]} for d in parts]}
    if len(set(union.slot_strides)) > 1:  # no one stride to name: slot_strides has each
        union.manifest.pop("slot_stride", None)
    return union


def _sum_counts(counts: list[dict[str, Any]]) -> dict[str, Any]:
    """Manifest counts added up key by key (numbers, and the per-town / per-weather tables)."""
    out: dict[str, Any] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = _sum_counts([out.get(k, {}), v]) if isinstance(v, dict) else out.get(k, 0) + v
    return out


def _stack(samples: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    return {k: np.stack([s[k] for s in samples]) if isinstance(samples[0][k], np.ndarray)
            else np.asarray([s[k] for s in samples]) for k in samples[0]}
