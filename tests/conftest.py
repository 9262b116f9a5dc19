"""Shared fixtures."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from fixtures.sandbox import registry_sandbox

from tocd_bench.cli import main
from tocd_bench.contract import registry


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


@pytest.fixture(scope="session")
def data(tmp_path_factory) -> SimpleNamespace:
    """Tiny expert sets (:mod:`fixtures.tiny`): train, 2 episodes x 60 slots (seed 0);
    validation, 1 episode (seed 1)."""
    from fixtures.tiny import COLLECT

    root = tmp_path_factory.mktemp("data")
    train, val = root / "train", root / "val"
    assert main(["collect", *COLLECT, "collect.episodes=2", f"collect.out={train}",
                 f"hydra.run.dir={root / 'job-train'}"]) == 0
    assert main(["collect", *COLLECT, "collect.episodes=1", "collect.seed=1",
                 f"collect.out={val}", f"hydra.run.dir={root / 'job-val'}"]) == 0
    return SimpleNamespace(train=train, val=val)


@pytest.fixture(scope="session")
def trained(data, tmp_path_factory) -> SimpleNamespace:
    """The tiny TGCP trained 60 steps (4 epochs of 15 batches of 8) at lr 3e-3, validated
    every 25 steps."""
    from fixtures.tiny import FAST, NET

    root = tmp_path_factory.mktemp("trained")
    out, job = root / "out", root / "job"
    assert main(["train", *NET, *FAST, f"train.data={data.train}", f"train.val_data={data.val}",
                 "train.batch_size=8", "train.epochs=4", "train.max_steps=60", "train.lr=3e-3",
                 "train.warmup_steps=5", "train.log_every=5", "train.val_every=25",
                 f"train.out={out}", f"hydra.run.dir={job}"]) == 0
    return SimpleNamespace(out=out, job=job, model=out / "model.pt")
