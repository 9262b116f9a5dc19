"""``train.install``: a trained model as a shipped checkpoint, with its whole recipe beside it.

``DEST.pt`` holds what the plugin needs to act (:meth:`Trainable.acting`); ``DEST.json`` the
training recipe plus the content hash, counts, command and config of every dataset it used
(each part of a union such as ``[data/train, data/dagger_a]``) and, nested the same way, the
recipe of the model it was fine-tuned from (``train.init``; the ``.json`` beside an installed
one). The JSON alone tells how to make the checkpoint again from this repository's commands.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tocd_bench.contract import Trainable
from tocd_bench.data.dataset import Dataset
from tocd_bench.report.results import atomic_write
from tocd_bench.train import checkpoint


def with_datasets(recipe: dict[str, Any]) -> dict[str, Any]:
    """``recipe`` with ``collect``: each dataset's manifest summary by role (``train``, or
    ``train0``, ``train1``, ... for a union, and ``val``), and the ``init`` model's recipe
    completed the same way."""
    parts = recipe["dataset"].get("parts")
    folders = ({f"train{i}": p["folder"] for i, p in enumerate(parts)} if parts
               else {"train": recipe["dataset"]["folder"]})
    if recipe.get("val_dataset"):
        folders["val"] = recipe["val_dataset"]["folder"]
    recipe["collect"] = {name: Dataset(folder, verify=False).summary()
                         for name, folder in folders.items()}
    init = recipe.get("init")
    if init:
        installed = Path(init["path"]).with_suffix(".json")
        kind = recipe["train_config"]["target"]
        init["recipe"] = (json.loads(installed.read_text()) if installed.is_file() else
                          with_datasets(checkpoint.load(init["path"], kind,
                                                        recipe["config"][kind]["name"])["recipe"]))
    return recipe


def install(model: Path, dest: Path, trainable: Trainable,
            companions: dict[str, str] | None = None) -> list[Path]:
    """Write ``dest`` (``.pt``) and its ``.json`` recipe from the trained ``model``, and the
    checkpoint of every other plugin it trained (:meth:`Trainable.companions`) at
    ``companions[kind]``, else beside ``dest`` as ``<plugin>.pt``; returns the paths."""
    blob = checkpoint.load(model, trainable.kind, trainable.plugin, trainable.meta())
    recipe = with_datasets(dict(blob["recipe"]))
    parts = {trainable.kind: (trainable.plugin,
                              *trainable.acting(blob["meta"], blob["state_dict"]))}
    parts.update(trainable.companions(blob["meta"], blob["state_dict"]))
    written = []
    for kind, (plugin, meta, state) in parts.items():
        path = dest if kind == trainable.kind else Path(
            (companions or {}).get(kind) or dest.with_name(f"{plugin}.pt"))
        checkpoint.save(path, kind, plugin, meta, state, recipe)
        atomic_write(path.with_suffix(".json"),
                     (json.dumps(recipe, indent=1, default=str) + "\n").encode())
        written.append(path)
    return written
