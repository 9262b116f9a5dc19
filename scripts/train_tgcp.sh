#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/checkpoints/tgcp.pt): collect the
# expert dataset, train, install the weights and their recipe. Same commit + seeds give the
# same datasets (content hashes in the recipe); training is seeded (float rounding in
# multi-threaded kernels can still differ across machines).
#   bash scripts/train_tgcp.sh            # ~6 min collecting + ~30 min training on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
tb=.venv/bin/tocd-bench
[ -f data/train/manifest.json ] ||
  $tb collect collect.episodes=200 collect.max_slots=1000 collect.out=data/train
[ -f data/val/manifest.json ] ||
  $tb collect collect.episodes=16 collect.max_slots=600 collect.seed=1 \
    'collect.towns=[test_town05,test_town06,test_town07,test_town08]' 'collect.routes=[0,4]' \
    collect.out=data/val
$tb train agent=tgcp train.data=data/train train.val_data=data/val train.epochs=2 \
  train.val_every=1000 train.val_batches=60 train.log_every=50 train.out=runs/tgcp
mkdir -p plugins/agents/checkpoints
cp runs/tgcp/model.pt plugins/agents/checkpoints/tgcp.pt
.venv/bin/python - <<'PY'
import json
recipe = json.load(open("runs/tgcp/recipe.json"))
manifests = {name: json.load(open(f"data/{name}/manifest.json")) for name in ("train", "val")}
recipe["collect"] = {name: {"content_hash": m["content_hash"], "counts": m["counts"],
                            "recipe": m["recipe"], "collect": m["config"]["collect"]}
                     for name, m in manifests.items()}
recipe["script"] = "scripts/train_tgcp.sh"
with open("plugins/agents/checkpoints/tgcp.json", "w") as f:
    json.dump(recipe, f, indent=1, default=str)
    f.write("\n")
PY
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png 2>/dev/null || true
echo "installed plugins/agents/checkpoints/tgcp.pt (+ tgcp.json recipe)"
