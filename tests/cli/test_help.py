"""``--help`` shows each command's examples as they are typed: rich markup must not eat the
``[...]`` of a Hydra list override."""

from __future__ import annotations

import pytest

from tocd_bench.cli import collect, link, main, run, train


@pytest.mark.parametrize("module", [run, collect, train, link], ids=lambda m: m.__name__)
def test_help_prints_the_examples_verbatim(module, capsys) -> None:
    name = module.__name__.rsplit(".", 1)[-1]
    main([name, "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    for example in module.EPILOG.removeprefix("Examples: ").split(" | "):
        assert " ".join(example.split()) in shown, example


def test_table_help_explains_every_count_column(capsys) -> None:
    from tocd_bench.report.results import RECORD_KINDS

    main(["table", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    for _, header in RECORD_KINDS["drive"].count_order:
        assert f"({header}" in shown, header
    assert "n/a under 5 episodes" in shown
