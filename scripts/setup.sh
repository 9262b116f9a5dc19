#!/usr/bin/env bash
# Idempotent set-up: a virtualenv in .venv with the CPU build of torch and tocd-bench (editable).
# Re-runs pip only when pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=".venv/.setup-$(sha256sum pyproject.toml | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "setting up .venv (first run only)..." >&2
  .venv/bin/python -m pip install -q --upgrade pip
  # Pinned: an unpinned torch pulls a multi-GB CUDA build.
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -e '.[dev]'
  rm -f .venv/.setup-*
  touch "$stamp"
fi
