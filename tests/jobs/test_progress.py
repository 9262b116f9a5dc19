"""Progress bars: where stderr is a log file, the bar's state is printed every HEARTBEAT_S."""

from __future__ import annotations

from tocd_bench.jobs import progress


def _count_to_three(show: bool) -> None:
    with progress.progress_bar(show, "· loss {task.fields[loss]}") as bar:
        task = bar.add_task("train", total=3, loss="-")
        for step in range(3):
            bar.update(task, advance=1, loss=f"{0.5 - 0.1 * step:.1f}")


def test_a_log_file_gets_a_line_per_heartbeat(capsys, monkeypatch) -> None:
    monkeypatch.setattr(progress, "HEARTBEAT_S", 0.0)  # every update is a heartbeat
    _count_to_three(True)
    lines = capsys.readouterr().err.splitlines()
    # pytest's captured stderr is not a terminal: 3 heartbeats, then rich's final bar
    assert [line.split()[0] for line in lines] == ["train"] * 4
    assert [" ".join(line.split()[-5:-1]) for line in lines] == \
        ["1/3 · loss 0.5", "2/3 · loss 0.4", "3/3 · loss 0.3", "3/3 · loss 0.3"]


def test_no_line_between_heartbeats_and_none_when_hidden(capsys, monkeypatch) -> None:
    _count_to_three(True)  # well within the default HEARTBEAT_S: the final bar only
    assert len(capsys.readouterr().err.splitlines()) == 1
    monkeypatch.setattr(progress, "HEARTBEAT_S", 0.0)
    _count_to_three(False)
    assert capsys.readouterr().err == ""
