"""Shared fixtures."""

from __future__ import annotations

import pytest
from fixtures.sandbox import registry_sandbox

from tocd_bench import registry
from tocd_bench.cli import main


@pytest.fixture
def sandbox(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(registry.PATH_ENV, raising=False)
    for debug in ("TOCD_DEBUG", "HYDRA_FULL_ERROR"):  # they turn one-line errors into raises
        monkeypatch.delenv(debug, raising=False)
    with registry_sandbox() as state:
        yield state


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run the CLI in-process; assert it failed with one ``error: ...`` line; return it."""
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: ") and "Traceback" not in err
    return err
