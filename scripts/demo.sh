#!/usr/bin/env bash
# The main job on built-in defaults: the shipped TGCP agent (learned from the expert) drives
# the 4 test towns x 4 routes x 4 weathers x 3 repetitions over a raw codec and an ideal
# channel, two episodes at a time, then prints the ranked table.
# Extra arguments are Hydra overrides, e.g. `bash scripts/demo.sh eval.repetitions=1`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/tocd-bench run agent=tgcp eval.workers=2 "$@"
