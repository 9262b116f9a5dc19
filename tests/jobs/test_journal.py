"""The episode journal of a drive job: what it keeps, what it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from tocd_bench.jobs.journal import EpisodeJournal, JournalError, job_identity

PLAN = [{"town": "t", "route": r, "weather": "w", "repetition": 0} for r in range(3)]
CONFIG = {"eval": {"workers": 2, "seed": 0}, "progress": True, "codec": {"name": "raw"}}
PLUGINS = {"agent": {"name": "a", "version": "1+abc"}}


def _row(value: float) -> dict:
    return {"driving_score": value, "slots": 4, "nan_metric": float("nan"),
            "frames": {"bandwidth_ratio": np.full(4, value, np.float32)}}


def test_kept_episodes_read_back_as_they_were(tmp_path) -> None:
    journal = EpisodeJournal(tmp_path, job_identity(CONFIG, PLUGINS), PLAN, "c1")
    assert journal.load() == ({}, [])
    journal.add(0, _row(50.0))
    journal.add(2, _row(70.0))
    # another run of the job: eval.workers and progress do not change what it finds
    again = {**CONFIG, "eval": {"workers": 1, "seed": 0}, "progress": False}
    done, commits = EpisodeJournal(tmp_path, job_identity(again, PLUGINS), PLAN, "c2").load()
    assert sorted(done) == [0, 2] and commits == ["c1", "c1"]
    assert done[2]["driving_score"] == 70.0 and np.isnan(done[2]["nan_metric"])
    assert np.array_equal(done[2]["frames"]["bandwidth_ratio"], np.full(4, 70.0, np.float32))
    journal.remove()
    assert not (tmp_path / "partial").exists()


@pytest.mark.parametrize(("config", "plugins", "message"), [
    ({**CONFIG, "eval": {"workers": 2, "seed": 1}}, PLUGINS, "eval.seed was 0, is 1"),
    (CONFIG, {"agent": {"name": "a", "version": "1+def"}},
     "plugin agent.version was '1+abc', is '1+def'"),
])
def test_episodes_of_another_job_are_refused(tmp_path, config, plugins, message) -> None:
    journal = EpisodeJournal(tmp_path, job_identity(CONFIG, PLUGINS), PLAN, None)
    journal.load()
    journal.add(1, _row(10.0))
    other = EpisodeJournal(tmp_path, job_identity(config, plugins), PLAN, None)
    with pytest.raises(JournalError, match="holds episodes of another job") as err:
        other.load()
    assert message in str(err.value) and "remove that folder" in str(err.value)


def test_a_journal_without_episodes_starts_afresh(tmp_path) -> None:
    EpisodeJournal(tmp_path, job_identity(CONFIG, PLUGINS), PLAN, None).load()
    other = {**CONFIG, "codec": {"name": "jpeg"}}
    assert EpisodeJournal(tmp_path, job_identity(other, PLUGINS), PLAN, None).load() == ({}, [])


def test_an_unreadable_episode_is_one_clear_error(tmp_path) -> None:
    journal = EpisodeJournal(tmp_path, job_identity(CONFIG, PLUGINS), PLAN, None)
    journal.load()
    journal.add(0, _row(10.0))
    npz = tmp_path / "partial" / "00000.npz"
    npz.write_bytes(npz.read_bytes()[:40])  # a torn copy: a zip's head, no directory
    with pytest.raises(JournalError, match="unreadable episode 00000.json"):
        journal.load()


@pytest.mark.parametrize(("value", "accepted"), [(False, True), (True, False)])
def test_a_key_added_since_is_accepted_only_at_its_default(tmp_path, value, accepted) -> None:
    # the journal of an older release, before the option codec.new_option existed
    journal = EpisodeJournal(tmp_path, job_identity(CONFIG, PLUGINS), PLAN, None)
    journal.load()
    journal.add(0, _row(10.0))
    newer = {**CONFIG, "codec": {"name": "raw", "new_option": value}}
    defaults = {"codec.name": "raw", "codec.new_option": False}
    other = EpisodeJournal(tmp_path, job_identity(newer, PLUGINS), PLAN, None, defaults)
    if accepted:
        assert sorted(other.load()[0]) == [0] and other.added_keys == ["codec.new_option"]
    else:
        with pytest.raises(JournalError, match="codec.new_option was '<unset>', is True"):
            other.load()


@pytest.mark.parametrize("choices", [["agent=expert"], ["codec=jscc_ae", "channel=ofdm",
                                                        "agent=tgcp"]])
def test_the_defaults_a_journal_is_checked_against_are_the_composed_defaults(choices) -> None:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from tocd_bench.config import schema
    from tocd_bench.contract import registry
    from tocd_bench.jobs.runner import default_identity

    registry.discover()
    schema.store()
    with initialize_config_module("tocd_bench.config", version_base=None):
        cfg = compose("run", overrides=choices)
    composed = job_identity(OmegaConf.to_container(cfg, resolve=True), {})["config"]
    assert default_identity(cfg) == composed
