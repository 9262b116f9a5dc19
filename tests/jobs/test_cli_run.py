"""`tocd-bench run`: single jobs, sweeps, records, reproducibility and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error
from fixtures.sandbox import FIXTURES

from tocd_bench.cli import main

SLOT = f"plugins.paths=[{FIXTURES / 'slot_plugins'}]"
BASE = [SLOT, "world=slot_line", "agent=slot_echo", "progress=false"]
VOLATILE = {"wall_time_s", "timing_ms_per_slot", "git_commit"}


def strip(obj):
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def records(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.rglob("record.json"))]


def test_single_run_writes_one_record_and_prints_table(tmp_path, capsys) -> None:
    assert main(["run", *BASE, f"hydra.run.dir={tmp_path}"]) == 0
    (rec,) = records(tmp_path)
    assert rec["status"] == "ok"
    assert rec["choices"] == {"world": "slot_line", "codec": "raw", "channel": "ideal",
                              "agent": "slot_echo"}
    # 2 towns? no: the test split has one town, 2 routes, 1 weather, 3 repetitions
    assert len(rec["episodes"]) == 6
    ep = rec["episodes"][0]
    for key in ("town", "route", "weather", "repetition", "seed", "driving_score",
                "route_completion", "infraction_penalty", "infractions", "infraction_list",
                "slots", "wall_time_s"):
        assert key in ep
    assert rec["summary"]["episodes"] == 6
    assert rec["versions"]["plugins"]["world"]["source"].startswith("folder")
    frames = np.load(tmp_path / rec["frames_file"])
    ratio = frames["5/bandwidth_ratio"]  # one value per frame of episode 5 (route 1: 50 slots)
    assert ratio.shape == (50,)
    assert ratio.mean() == pytest.approx(rec["episodes"][5]["link"]["bandwidth_ratio"])
    assert "DS" in capsys.readouterr().out


def test_same_config_same_record_whatever_the_launcher(tmp_path) -> None:
    sweep = ["delay.uplink=0,2"]
    assert main(["run", "-m", *BASE, *sweep, f"hydra.sweep.dir={tmp_path / 'basic'}"]) == 0
    assert main(["run", "-m", *BASE, *sweep, "hydra/launcher=joblib",
                 "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path / 'joblib'}"]) == 0
    assert main(["run", *BASE, "delay.uplink=2", f"hydra.run.dir={tmp_path / 'single'}"]) == 0
    basic, joblib = records(tmp_path / "basic"), records(tmp_path / "joblib")
    assert len(basic) == len(joblib) == 2
    for a, b in zip(basic, joblib, strict=True):
        assert strip(a["episodes"]) == strip(b["episodes"])
        assert a["config"] == b["config"]
    (single,) = records(tmp_path / "single")
    assert strip(single["episodes"]) == strip(basic[1]["episodes"])


def test_failed_sweep_point_is_recorded_and_the_sweep_goes_on(tmp_path, capsys) -> None:
    code = main(["run", "-m", *BASE, "loop.failure_policy=hold,bogus",
                 f"hydra.sweep.dir={tmp_path}"])
    assert code == 1
    recs = records(tmp_path)
    assert sorted(r["status"] for r in recs) == ["failed", "ok"]
    failed = next(r for r in recs if r["status"] == "failed")
    assert "failure_policy" in failed["error"]
    captured = capsys.readouterr()
    assert "failed job" in captured.err


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["codec=rwa"], "unknown codec 'rwa' (did you mean 'raw'?); available:"),
        (["agent=nobody"], "unknown agent 'nobody'"),
        (["eval.repetitions=abc"], "eval.repetitions"),
        (["delay.uplink=1.5"], "delay.uplink"),
        (["eval.repetiton=2"], "repetiton"),
        (["agent=slot_latent"], "needs latent but codec 'raw' delivers image"),
        (["eval.towns=[nowhere]"], "unknown town 'nowhere'; choose from"),
        (["eval.weathers=[fog]"], "unknown weather 'fog'; choose from"),
        (["eval.routes=[9]"], "unknown route 9"),
        (["codec=slot_symbols", "codec.crash_at=5"],
         "codec plugin 'slot_symbols' raised RuntimeError: boom at the crash slot"),
        (["codec=slot_symbols", "channel=slot_nan"],
         "channel plugin 'slot_nan' returned NaN or Inf symbols"),
        (["channel=slot_nan", "link.mode=abstraction"],
         "channel plugin 'slot_nan' raised ValueError: returned NaN or Inf symbols"),
    ],
)
def test_bad_input_gives_one_line_error(tmp_path, capsys, overrides, message) -> None:
    args = [a for a in BASE if not a.startswith(tuple(o.split("=")[0] + "=" for o in overrides))]
    err = one_line_error(capsys, ["run", *args, *overrides, f"hydra.run.dir={tmp_path}"])
    assert message in err


@pytest.mark.parametrize("workers", [1, 2])
def test_failed_job_keeps_the_episodes_it_finished(tmp_path, capsys, workers) -> None:
    # route 0 lasts 40 slots and route 1 50: a crash at slot 45 hits route 1 only (in a
    # worker process too: the rows before it come back in plan order)
    code = main(["run", *BASE, "codec=slot_symbols", "codec.crash_at=45",
                 f"eval.workers={workers}", f"hydra.run.dir={tmp_path}"])
    assert code == 2
    assert "boom" in capsys.readouterr().err
    (rec,) = records(tmp_path)
    assert rec["status"] == "failed" and "boom" in rec["error"]
    assert [(e["route"], e["repetition"]) for e in rec["episodes"]] == [(0, 0), (0, 1), (0, 2)]


def test_submitit_launcher_runs_the_sweep(tmp_path) -> None:
    code = main(["run", "-m", *BASE, "delay.uplink=0,1", "hydra/launcher=submitit_local",
                 f"hydra.sweep.dir={tmp_path}"])
    assert code == 0
    assert [r["status"] for r in records(tmp_path)] == ["ok", "ok"]


def test_debug_shows_the_traceback(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown weather"):
        main(["--debug", "run", *BASE, "eval.weathers=[fog]", f"hydra.run.dir={tmp_path}"])


def test_real_world_run_is_reproducible_across_launchers(tmp_path) -> None:
    short = ["eval.towns=[test_town05]", "eval.routes=[0]", "eval.repetitions=1",
             "progress=false"]
    weathers = "eval.weathers=[ClearNoon],[HardRainNight]"
    assert main(["run", "-m", *short, weathers, f"hydra.sweep.dir={tmp_path / 'basic'}"]) == 0
    assert main(["run", "-m", *short, weathers, "hydra/launcher=joblib",
                 "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path / 'joblib'}"]) == 0
    basic, joblib = records(tmp_path / "basic"), records(tmp_path / "joblib")
    assert [strip(r["episodes"]) for r in basic] == [strip(r["episodes"]) for r in joblib]
    assert basic[0]["episodes"][0]["slots"] > 100
    assert basic[0]["episodes"][0]["seed"] != basic[1]["episodes"][0]["seed"]


def test_parallel_episodes_give_the_single_process_record(tmp_path) -> None:
    """eval.workers=2 drives the episodes in spawned processes (drop-in plugins imported
    there from plugins.paths); the rows come back in plan order, identical."""
    assert main(["run", *BASE, f"hydra.run.dir={tmp_path / 'one'}"]) == 0
    assert main(["run", *BASE, "eval.workers=2", f"hydra.run.dir={tmp_path / 'two'}"]) == 0
    (one,), (two,) = records(tmp_path / "one"), records(tmp_path / "two")
    assert two["status"] == "ok" and len(two["episodes"]) == 6
    assert strip(one["episodes"]) == strip(two["episodes"])
    a, b = np.load(tmp_path / "one" / "frames.npz"), np.load(tmp_path / "two" / "frames.npz")
    assert sorted(a.files) == sorted(b.files)
    assert all(np.array_equal(a[k], b[k]) for k in a.files)


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _workers_leave_a_killed_parent(argv: list[str], ready) -> None:
    """Start ``tocd-bench ARGV``, wait until ``ready(pid)`` returns its worker pids, kill it
    outright (no clean-up runs) and check that its workers are gone within 10 s."""
    import signal
    import time

    parent = subprocess.Popen([sys.executable, "-c", "import sys; from tocd_bench.cli import "
                               "main; sys.exit(main(sys.argv[1:]))", *argv],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        workers: list[int] = []
        while len(workers) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
            workers = ready(parent.pid)
        assert len(workers) == 2, "the command did not start its 2 workers"
        assert parent.poll() is None, "the command ended before it could be killed"
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10
        while any(map(_alive, workers)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(map(_alive, workers)), "workers outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def _children_running(pid: int, marker: bytes) -> list[int]:
    return [p for p in _children(pid) if marker in Path(f"/proc/{p}/cmdline").read_bytes()]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_episode_workers_leave_with_a_killed_parent(tmp_path) -> None:
    """A killed `tocd-bench run` takes its eval.workers with it instead of leaving them idle
    as orphans."""
    _workers_leave_a_killed_parent(
        ["run", *BASE, "eval.repetitions=400", "eval.workers=2", f"hydra.run.dir={tmp_path}"],
        lambda pid: _children_running(pid, b"spawn_main"))


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sweep_workers_leave_with_a_killed_sweep(tmp_path) -> None:
    """A killed `run -m hydra/launcher=joblib`: its workers stop with it instead of driving
    on and writing records nobody asked for any more."""
    def driving(pid: int) -> list[int]:  # both jobs have finished an episode
        jobs = {p.parent for p in tmp_path.glob("*/partial/[0-9]*.json")}
        return _children_running(pid, b"popen_loky") if len(jobs) == 2 else []

    _workers_leave_a_killed_parent(
        ["run", "-m", *BASE, "delay.uplink=0,1", "eval.repetitions=400",
         "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path}"],
        driving)
    assert not list(tmp_path.rglob("record.json"))


def test_record_names_the_commit_the_job_started_on(tmp_path, monkeypatch) -> None:
    """A commit made while a long job runs is not the code that ran: the record keeps the
    commit read at the start."""
    from tocd_bench.jobs import runner
    from tocd_bench.report import results

    commits = iter(["at-start", "later", "later"])
    monkeypatch.setattr(runner, "git_commit", lambda: next(commits))
    monkeypatch.setattr(results, "git_commit", lambda *a, **k: "later")
    assert main(["run", *BASE, "eval.repetitions=1", f"hydra.run.dir={tmp_path}"]) == 0
    (rec,) = records(tmp_path)
    assert rec["git_commit"] == "at-start"


def _journaled(folder: Path) -> int:
    return len(list((folder / "partial").glob("[0-9]*.json")))


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="POSIX signals")
@pytest.mark.parametrize(("stop", "workers"), [("SIGKILL", 2), ("SIGINT", 1), ("SIGTERM", 2)])
def test_stopped_run_goes_on_where_it_stopped(tmp_path, stop, workers) -> None:
    """A run stopped part-way (killed outright, Ctrl-C or SIGTERM) and started again with the same
    command drives only the episodes it had not finished, and writes the record that an
    uninterrupted run writes."""
    import signal
    import subprocess
    import sys
    import time

    argv = ["run", *BASE, "eval.repetitions=50", f"eval.workers={workers}"]
    stopped = tmp_path / "stopped"
    # SIGINT's default handler, in case pytest runs as a background job, whose children
    # inherit SIGINT ignored: Ctrl-C would then not reach the job
    job = subprocess.Popen([sys.executable, "-c", "import signal, sys; signal.signal("
                            "signal.SIGINT, signal.default_int_handler); from tocd_bench.cli "
                            "import main; sys.exit(main(sys.argv[1:]))", *argv,
                            f"hydra.run.dir={stopped}"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while _journaled(stopped) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert job.poll() is None, "the run ended before it could be stopped"
        job.send_signal(getattr(signal, stop))
        code = job.wait(30)
    finally:
        if job.poll() is None:
            job.kill()
    kept = _journaled(stopped)
    assert 10 <= kept < 100
    if stop != "SIGKILL":  # Ctrl-C, SIGTERM: a record of what was driven, how to go on
        err = job.stderr.read().decode()
        assert code == 130, err
        (interim,) = records(stopped)
        how = {"SIGINT": "Ctrl-C", "SIGTERM": "SIGTERM"}[stop]
        assert interim["status"] == "interrupted" and interim["error"] == f"interrupted ({how})"
        assert len(interim["episodes"]) >= 10
        assert "run the same command again to go on from there" in err
    assert main([*argv, f"hydra.run.dir={stopped}"]) == 0
    assert main([*argv, f"hydra.run.dir={tmp_path / 'whole'}"]) == 0
    (resumed,), (whole,) = records(stopped), records(tmp_path / "whole")
    assert resumed["status"] == "ok" and resumed["resumed"]["episodes"] == kept
    assert "resumed" not in whole
    assert strip(resumed["episodes"]) == strip(whole["episodes"])
    assert strip(resumed["summary"]) == strip(whole["summary"])
    a, b = np.load(stopped / "frames.npz"), np.load(tmp_path / "whole" / "frames.npz")
    assert sorted(a.files) == sorted(b.files)
    assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert not (stopped / "partial").exists(), "a finished job leaves no journal"


def test_failed_run_goes_on_only_with_the_same_config(tmp_path, capsys) -> None:
    """The episodes a failed job finished are kept for a rerun of the same job; another
    config in that folder is refused with a one-line error, not mixed in."""
    crash = [*BASE, "codec=slot_symbols", "codec.crash_at=45", f"hydra.run.dir={tmp_path}"]
    assert main(["run", *crash]) == 2
    assert _journaled(tmp_path) == 3  # route 0's three repetitions; route 1 crashed
    capsys.readouterr()
    assert main(["run", *crash]) == 2
    assert "3 of 6 episodes were driven before" in capsys.readouterr().err
    (rec,) = records(tmp_path)
    assert rec["status"] == "failed" and rec["resumed"]["episodes"] == 3
    assert len(rec["episodes"]) == 3
    other = [a.replace("crash_at=45", "crash_at=46") for a in crash]
    err = one_line_error(capsys, ["run", *other])
    assert "holds episodes of another job (codec.crash_at was 45, is 46)" in err
    assert "remove that folder" in err


def test_a_run_into_a_folder_another_run_writes_is_one_line_and_touches_nothing(
        sandbox, capsys, tmp_path) -> None:
    """The job folder is locked while a run writes it: a second run there fails at once
    with one line and leaves the first's files as they are."""
    from tocd_bench.jobs.runner import LOCK, folder_lock

    busy = tmp_path / "busy"
    (busy / "record.json").parent.mkdir()
    (busy / "record.json").write_text('{"status": "ok"}')
    with folder_lock(busy):
        err = one_line_error(capsys, ["run", *BASE, f"hydra.run.dir={busy}"])
    assert f"{busy} is being written by another run (pid " in err and "Errno" not in err
    assert sorted(p.name for p in busy.iterdir()) == [LOCK, "record.json"]
    assert json.loads((busy / "record.json").read_text()) == {"status": "ok"}
    assert main(["run", *BASE, f"hydra.run.dir={busy}"]) == 0  # free again: it runs


def test_two_runs_started_at_once_write_two_folders(tmp_path) -> None:
    """Default output folders are unique to the microsecond, so two runs started in the
    same second both end with their own ok record."""
    code = ("import sys; from tocd_bench.cli import main; "
            f"sys.exit(main(['run', {SLOT!r}, 'world=slot_line', 'agent=slot_echo', "
            "'progress=false']))")
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for _ in range(2)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0], [p.stderr.read() for p in procs]
    recs = records(tmp_path / "outputs")
    assert len(recs) == 2 and {r["status"] for r in recs} == {"ok"}
    assert len({p.parent for p in (tmp_path / "outputs").rglob("record.json")}) == 2


def test_a_sweep_run_again_drives_nothing_and_prints_the_same_table(sandbox, capsys,
                                                                     tmp_path) -> None:
    """Jobs whose record is complete for the same config are skipped, records untouched;
    the table is the first run's."""
    sweep = ["run", "-m", *BASE, "delay.uplink=0,2", f"hydra.sweep.dir={tmp_path / 'sw'}"]
    assert main(sweep) == 0
    first = capsys.readouterr()
    paths = sorted((tmp_path / "sw").rglob("record.json"))
    stamps = [p.stat().st_mtime_ns for p in paths]
    assert main(sweep) == 0
    again = capsys.readouterr()
    assert [p.stat().st_mtime_ns for p in sorted((tmp_path / "sw").rglob("record.json"))] \
        == stamps
    assert again.err.count("this job finished before; its record stands") == 2
    assert again.out == first.out


def test_another_config_in_a_finished_jobs_folder_is_refused(sandbox, capsys,
                                                             tmp_path) -> None:
    out = tmp_path / "job"
    assert main(["run", *BASE, f"hydra.run.dir={out}"]) == 0
    before = (out / "record.json").read_text()
    err = one_line_error(capsys, ["run", *BASE, "delay.uplink=2", f"hydra.run.dir={out}"])
    assert f"{out} holds the finished record of another job" in err
    assert f"delete {out / 'record.json'}" in err
    assert (out / "record.json").read_text() == before
