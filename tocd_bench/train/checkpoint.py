"""Model checkpoints: one file per trained model, checked before a single weight is used.

A checkpoint is a ``torch.save`` of a plain dict (read back with
``torch.load(weights_only=True)``, so loading never runs pickled code)::

    format      "tocd-bench-checkpoint"
    version     1
    kind        plugin kind it belongs to ("agent", "codec", ...)
    plugin      registered plugin name ("tgcp", ...)
    meta        what the weights mean: network sizes, input size, label definitions;
                a loader compares it with what it expects, key by key
    state_dict  the model's tensors
    recipe      how it was made: command, config, seed, dataset hash, git commit
    training    (resumable checkpoints only) optimizer, schedule, step, history, RNG

This module knows no plugin; plugins and the trainer call :func:`save` and :func:`load`.
Every problem is a :class:`CheckpointError` with one line naming the file and the fix.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

FORMAT = "tocd-bench-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the one-line message names the file."""


def save(path: str | os.PathLike[str], kind: str, plugin: str, meta: dict[str, Any],
         state_dict: dict[str, Any], recipe: dict[str, Any],
         training: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically (temporary file, then rename); returns its path."""
    import torch

    from tocd_bench.report.results import atomic_write

    blob = {"format": FORMAT, "version": VERSION, "kind": kind, "plugin": plugin,
            "meta": meta, "state_dict": state_dict, "recipe": recipe}
    if training is not None:
        blob["training"] = training
    buffer = io.BytesIO()
    torch.save(blob, buffer)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, buffer.getvalue())
    return path


def load(path: str | os.PathLike[str], kind: str, plugin: str,
         meta: dict[str, Any] | None = None, hint: str = "") -> dict[str, Any]:
    """Read and check a checkpoint of ``kind``/``plugin``.

    Parameters
    ----------
    path : Path
        The checkpoint file.
    kind, plugin : str
        What it must be for.
    meta : dict or None
        Keys the checkpoint's ``meta`` must match exactly (others are not compared).
    hint : str
        How to get a right one (e.g. the train command), appended to the error.

    Output
    ------
    The checkpoint dict (see the module docstring).
    """
    import pickle
    import zipfile

    import torch

    path = Path(path)
    fix = f"; {hint}" if hint else ""
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found{fix}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError, pickle.UnpicklingError,
            zipfile.BadZipFile) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file "
                              f"({first[:120]}){fix}") from exc
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a tocd-bench checkpoint{fix}")
    if blob.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path}: format version {blob.get('version')!r}, "
                              f"this reader reads {VERSION}{fix}")
    if (blob.get("kind"), blob.get("plugin")) != (kind, plugin):
        raise CheckpointError(f"checkpoint {path} is for {blob.get('kind')} "
                              f"{blob.get('plugin')!r}, not {kind} {plugin!r}{fix}")
    if not isinstance(blob.get("meta"), dict) or not isinstance(blob.get("state_dict"), dict):
        raise CheckpointError(f"checkpoint {path} lacks its meta or state_dict{fix}")
    check_meta(blob, path, meta or {}, hint)
    return blob


def amend(path: str | os.PathLike[str], kind: str, plugin: str, meta: dict[str, Any],
          recipe: dict[str, Any]) -> Path:
    """Rewrite the checkpoint at ``path`` with the keys of ``meta`` set in its meta and
    those of ``recipe`` in its recipe (a setting measured on the trained model, such as a
    threshold calibrated on held-out data); the weights and any training state stay as they
    are. Returns its path."""
    blob = load(path, kind, plugin)
    blob["meta"].update(meta)
    blob["recipe"].update(recipe)
    return save(path, kind, plugin, blob["meta"], blob["state_dict"], blob["recipe"],
                blob.get("training"))


def check_meta(blob: dict[str, Any], path: str | os.PathLike[str], meta: dict[str, Any],
               hint: str = "") -> None:
    """One-line :class:`CheckpointError` unless the keys of ``meta`` equal those of the
    loaded checkpoint ``blob`` (others are not compared)."""
    got, fix = blob["meta"], f"; {hint}" if hint else ""
    for key, want in meta.items():
        if plain(got.get(key)) != plain(want):
            raise CheckpointError(f"checkpoint {path} was made with {key}={got.get(key)!r}, "
                                  f"this config needs {want!r}{fix}")


def load_weights(model: Any, blob: dict[str, Any], path: str | os.PathLike[str],
                 hint: str = "") -> None:
    """``model.load_state_dict(strict=True)`` with a one-line error on any mismatch."""
    try:
        model.load_state_dict(blob["state_dict"], strict=True)
    except (RuntimeError, KeyError, TypeError) as exc:
        text = " ".join(str(exc).split())[:200]
        fix = f"; {hint}" if hint else ""
        raise CheckpointError(f"checkpoint {path} does not fit the model ({text}){fix}") from exc


def load_model(path: str | os.PathLike[str], kind: str, plugin: str,
               build: Callable[[dict[str, Any]], Any], meta: dict[str, Any] | None = None,
               hint: str = "") -> Any:
    """:func:`load`, then :func:`build_model`."""
    return build_model(load(path, kind, plugin, meta, hint), path, build, hint)


def build_model(blob: dict[str, Any], path: str | os.PathLike[str],
                build: Callable[[dict[str, Any]], Any], hint: str = "") -> Any:
    """``build(meta)`` -> model of a loaded checkpoint ``blob``, then :func:`load_weights`;
    a ``build`` that raises ``KeyError``, ``TypeError`` or ``ValueError`` on the meta gives
    a one-line :class:`CheckpointError`."""
    try:
        model = build(blob["meta"])
    except (KeyError, TypeError, ValueError) as exc:
        fix = f"; {hint}" if hint else ""
        raise CheckpointError(f"checkpoint {path}: bad meta ({exc}){fix}") from exc
    load_weights(model, blob, path, hint)
    return model


def digest(path: str | os.PathLike[str]) -> str:
    """First 12 hex digits of the file's SHA-256 (``none`` when missing): plugin versions
    include it, since other weights give other results."""
    import hashlib

    path = Path(path)
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path.is_file() else "none"


def plain(value: Any) -> Any:
    """Tuples and lists compare equal (JSON and torch round trips turn one into the other)."""
    if isinstance(value, tuple | list):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value
