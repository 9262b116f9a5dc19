"""Install a trained model as a shipped checkpoint, with its recipe beside it.

    python scripts/install_checkpoint.py RUN_DIR DEST.pt SCRIPT

copies RUN_DIR/model.pt to DEST.pt and writes DEST.json: the training recipe plus the
content hash, counts, command and config of the collected datasets it used (data/train,
data/val, and each part of a union such as data/train + data/dagger_a), the recipe of the
model it was fine-tuned from (``train.init``, nested the same way, or the ``.json`` beside an
installed one), and the script that reproduces it all. RUN_DIR may hold joined heads
(scripts/join_fact_heads.py): then each head's recipe is completed so.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any

from tocd_bench import checkpoint
from tocd_bench.dataset import Dataset


def with_datasets(recipe: dict[str, Any]) -> dict[str, Any]:
    """``recipe`` with ``collect``: each dataset's manifest summary, by role; a recipe of
    joined heads (scripts/join_fact_heads.py) gets it in each head's training recipe."""
    if "heads" in recipe:
        for head in recipe["heads"]:
            head["recipe"] = completed(head["checkpoint"], head["recipe"])
        return recipe
    parts = recipe["dataset"].get("parts")
    folders = ({f"train{i}": p["folder"] for i, p in enumerate(parts)} if parts
               else {"train": recipe["dataset"]["folder"]})
    if recipe.get("val_dataset"):
        folders["val"] = recipe["val_dataset"]["folder"]
    recipe["collect"] = {name: Dataset(folder, verify=False).summary()
                         for name, folder in folders.items()}
    init = recipe.get("init")
    if init:
        kind = recipe["train_config"]["target"]
        init["recipe"] = completed(init["path"], checkpoint.load(
            init["path"], kind, recipe["config"][kind]["name"])["recipe"])
    return recipe


def completed(path: str, recipe: dict[str, Any]) -> dict[str, Any]:
    """The recipe of the checkpoint at ``path``: the ``.json`` beside it when it was
    installed (complete already), else ``recipe`` (its own) :func:`with_datasets`."""
    installed = Path(path).with_suffix(".json")
    return (json.loads(installed.read_text()) if installed.is_file()
            else with_datasets(dict(recipe)))


def main(run: str, dest: str, script: str) -> None:
    run_dir, target = Path(run), Path(dest)
    recipe = with_datasets(json.loads((run_dir / "recipe.json").read_text()))
    recipe["script"] = script
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "model.pt", target)
    target.with_suffix(".json").write_text(json.dumps(recipe, indent=1, default=str) + "\n")
    print(f"installed {target} (+ {target.with_suffix('.json').name} recipe)")


if __name__ == "__main__":
    main(*sys.argv[1:4])
