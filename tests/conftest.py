"""Shared fixtures."""

from __future__ import annotations

import pytest
from fixtures.sandbox import registry_sandbox

from tocd_bench import registry


@pytest.fixture
def sandbox(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(registry.PATH_ENV, raising=False)
    for debug in ("TOCD_DEBUG", "HYDRA_FULL_ERROR"):  # they turn one-line errors into raises
        monkeypatch.delenv(debug, raising=False)
    with registry_sandbox() as state:
        yield state
