"""On-policy collection (DAgger): a learner drives, the expert labels every slot."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import one_line_error
from fixtures.tiny import COLLECT

pytest.importorskip("torch")

from tocd_bench_plugins.agents.tgcp.agent import __version__ as tgcp_version  # noqa: E402

from tocd_bench.cli import main  # noqa: E402
from tocd_bench.data.dataset import Dataset  # noqa: E402
from tocd_bench.train import checkpoint  # noqa: E402


def test_dagger_collection_drives_with_the_learner_and_labels_with_the_expert(
        trained, tmp_path) -> None:
    def collect(name: str, *extra: str) -> Dataset:
        assert main(["collect", *COLLECT, "collect.episodes=1", "collect.perturb.episode_prob=0",
                     f"collect.out={tmp_path / name}", f"hydra.run.dir={tmp_path / name}-job",
                     *extra]) == 0
        return Dataset(tmp_path / name)

    driver = f"collect.dagger.driver={{name:tgcp,checkpoint:'{trained.model}'}}"
    plain = collect("plain")
    learner = collect("learner", driver, "collect.dagger.beta=0")
    expert = collect("expert", driver, "collect.dagger.beta=1")
    # the labeller driving every window is the plain collection, shard for shard
    assert expert.content_hash == plain.content_hash
    shard = learner.load_shard(0)
    assert shard["perturbed"].all()  # the learner's command at every slot
    assert not np.allclose(shard["action"], shard["executed"])  # labels are the expert's
    manifest = json.loads((tmp_path / "learner" / "manifest.json").read_text())
    assert manifest["recipe"]["versions"]["plugins"]["driver"]["version"] == \
        f"{tgcp_version}+{checkpoint.digest(trained.model)}"


def test_dagger_collection_errors_are_one_line(sandbox, capsys, tmp_path) -> None:
    base = ["collect", *COLLECT, "collect.episodes=1"]
    cases = [
        (["collect.dagger.beta=1.5", "collect.dagger.driver=tgcp"],
         "collect.dagger.beta must be in [0, 1]"),
        (["collect.dagger.window=[50,10]", "collect.dagger.driver=tgcp"],
         "collect.dagger.window must be [min, max]"),
        (["collect.dagger.driver={name:nope}"], "unknown agent 'nope'"),
        (["collect.dagger.driver={checkpoint:x.pt}"], "collect.dagger.driver must name an agent"),
        ([f"collect.dagger.driver={{name:tgcp,checkpoint:'{tmp_path / 'none.pt'}'}}"],
         "none.pt not found"),
        (["collect.dagger.driver={name:tgcp,lamda_c:0.7}"],
         "agent 'tgcp' has no setting 'lamda_c' (did you mean 'lambda_c'?)"),
        (["collect.dagger.codec={name:jscc_vib}"],
         "collect.dagger.codec and collect.dagger.channel are the driver's link: set "
         "collect.dagger.driver too"),
        (["collect.dagger.driver=dtcp"],
         "collect.dagger.driver 'dtcp' needs latent: give it a codec that delivers it"),
        (["collect.dagger.driver=tgcp", "collect.dagger.codec=jscc_vib"],
         "agent 'tgcp' needs image but codec 'jscc_vib' delivers latent"),
    ]
    for i, (extra, message) in enumerate(cases):
        err = one_line_error(capsys, [*base, *extra, f"collect.out={tmp_path / str(i)}",
                                      f"hydra.run.dir=job{i}"])
        assert message in err, (extra, err)


def test_future_slots_fewer_than_every_learner_trains_on_is_refused_before_collecting(
        sandbox, capsys, tmp_path) -> None:
    err = one_line_error(capsys, ["collect", *COLLECT, "collect.future_slots=3",
                                  f"collect.out={tmp_path / 'set'}", "hydra.run.dir=job"])
    assert ("collect.future_slots=3 is fewer future actions than any learning agent trains "
            "on (dtcp: 20, tgcp: 20); set collect.future_slots>=20") in err
    assert not (tmp_path / "set").exists()


def test_a_driver_behind_a_link_keeps_the_last_frame_that_decoded() -> None:
    from types import SimpleNamespace

    from tocd_bench.contract import Action, Decoded, Measurements
    from tocd_bench.data.collect import Driver

    seen = []

    class Recorder:  # the driver's agent: records the frames it is shown
        consumes = frozenset({"image"})
        reads_privileged = False

        def seed(self, rng) -> None: ...

        def act(self, obs) -> Action:
            seen.append(None if obs.image is None else int(obs.image[0, 0, 0]))
            return Action()

    class Link:  # frames 1 and 3 decode, frame 2 does not
        codec = channel = SimpleNamespace(seed=lambda rng: None)

        def send(self, image):
            ok = int(image[0, 0, 0]) != 2
            return SimpleNamespace(decoded=Decoded(image=image if ok else None, ok=ok),
                                   csi=None)

    driver = Driver(Recorder(), "recorder", Link())
    m = Measurements(speed=0.0, command=4, target_point=np.zeros(2, np.float32), timestamp=0)
    for slot, value in enumerate((1, 2, 3)):
        frame = np.full((2, 2, 3), value, np.uint8)
        driver.act(SimpleNamespace(measurements=m, image=frame, privileged=None), slot)
    assert seen == [1, 1, 3]
    driver.seed(np.random.SeedSequence(0), np.random.SeedSequence(1))  # a new episode
    driver.act(SimpleNamespace(measurements=m, image=np.full((2, 2, 3), 2, np.uint8),
                               privileged=None), 0)
    assert seen[-1] is None  # nothing held from the last episode
