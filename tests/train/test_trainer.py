"""`tocd-bench train`: outputs, recipe, loss, the schedule, exact resume, the weights'
average, read-ahead, fine-tuning, installing a checkpoint, one-line errors.

Everything trains the tiny TgcpNet of :mod:`fixtures.tiny` (session fixtures in conftest),
single-threaded, so that the whole file stays within seconds.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error
from fixtures.tiny import COLLECT, FAST, NET, SMALL, TERMS, H, W, curve_rows, weights

torch = pytest.importorskip("torch")

from tocd_bench_plugins.agents._tcp.network import TgcpNet  # noqa: E402
from tocd_bench_plugins.agents.tgcp import TgcpNetConfig  # noqa: E402

from tocd_bench.cli import main  # noqa: E402
from tocd_bench.config.schema import TrainConfig  # noqa: E402
from tocd_bench.data.dataset import Dataset  # noqa: E402
from tocd_bench.train import checkpoint  # noqa: E402
from tocd_bench.train import trainer as training  # noqa: E402


def test_train_writes_model_checkpoints_curves_recipe_and_record(data, trained) -> None:
    out = trained.out
    for name in (training.LAST, training.MODEL, training.RECIPE, training.CURVES_CSV,
                 training.CURVES_PNG):
        assert (out / name).is_file(), name
    assert (out / training.CURVES_PNG).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    rows = curve_rows(out)
    train_rows = [r for r in rows if r["split"] == "train"]
    val_rows = [r for r in rows if r["split"] == "val"]
    assert [int(r["step"]) for r in train_rows] == list(range(5, 61, 5))
    assert [int(r["step"]) for r in val_rows] == [25, 50, 60]
    for r in rows:
        assert all(np.isfinite(float(r[k])) for k in (*TERMS, "lr")), r
    assert all(float(r["samples_per_s"]) > 0 for r in train_rows)

    recipe = json.loads((out / training.RECIPE).read_text())
    assert recipe["dataset"]["content_hash"] == Dataset(data.train).content_hash
    assert recipe["dataset"]["samples"] == 120
    assert recipe["val_dataset"]["content_hash"] == Dataset(data.val).content_hash
    assert recipe["seed"] == 0 and recipe["steps"] == 60
    assert "git_commit" in recipe and "versions" in recipe
    assert recipe["command"].startswith("tocd-bench train ")
    assert f"train.data={data.train}" in recipe["command"]
    assert recipe["config"]["agent"]["net"]["image_height"] == H
    assert recipe["config"]["train"]["max_steps"] == 60
    assert recipe["train_config"]["batch_size"] == 8

    record = json.loads((trained.job / "record.json").read_text())
    assert record["kind"] == "train" and record["status"] == "ok", record.get("error")
    assert record["training"]["steps"] == 60
    assert record["training"]["model"] == str(trained.model)

    model = checkpoint.load(trained.model, "agent", "tgcp")
    assert "training" not in model  # weights only
    assert model["meta"]["net"]["image_width"] == W and model["meta"]["waypoint_stride"] == 10
    assert model["recipe"]["dataset"]["content_hash"] == recipe["dataset"]["content_hash"]
    last = checkpoint.load(out / training.LAST, "agent", "tgcp")
    assert last["training"]["step"] == 60
    assert last["training"]["dataset_hash"] == recipe["dataset"]["content_hash"]
    assert all(torch.equal(last["state_dict"][k], v) for k, v in model["state_dict"].items())


def test_loss_goes_down(trained) -> None:
    rows = curve_rows(trained.out)
    train_rows = [r for r in rows if r["split"] == "train"]
    total = [float(r["total"]) for r in train_rows]
    wp = [float(r["wp"]) for r in train_rows]
    # every logged value averages 5 steps; first three logs (steps 1-15) vs last three
    assert np.mean(total[:3]) > np.mean(total[-3:]) + 1.0, total
    assert np.mean(wp[-3:]) < 0.75 * np.mean(wp[:3]), wp
    val = [float(r["total"]) for r in rows if r["split"] == "val"]
    assert val[-1] < val[0], val


def test_learning_rate_schedule() -> None:
    tc = TrainConfig(lr=1e-3, warmup_steps=4, min_lr_ratio=0.1)
    lrs = [training.lr_at(s, 20, tc) for s in range(25)]
    assert lrs[:4] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])
    assert lrs[4] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:], strict=False))  # cosine decay
    assert lrs[20] == pytest.approx(1e-4) and lrs[24] == pytest.approx(1e-4)  # floor


@pytest.mark.parametrize("average", [[], ["train.ema_decay=0.8"]], ids=["last", "ema"])
def test_resume_is_exact(data, tmp_path, monkeypatch, average) -> None:
    """10 steps straight vs the same run's step-5 last.pt resumed to 10: same weights,
    and with ``train.ema_decay`` the same moving average, which is what model.pt holds.

    A run killed after its step-5 checkpoint leaves exactly that last.pt; the straight
    run's own is copied aside as it is written (later saves overwrite it). 120 samples
    in batches of 16 give 7 steps an epoch, so the resume starts mid-epoch (skipping
    5 batches) and crosses into the second epoch.
    """
    saved = training.Trainer._save_last

    def keep_every_last(self) -> None:
        saved(self)
        shutil.copy(self.out / training.LAST, self.out / f"last-{self.step}.pt")

    monkeypatch.setattr(training.Trainer, "_save_last", keep_every_last)
    common = [*NET, *FAST, f"train.data={data.train}", f"train.val_data={data.val}",
              "train.batch_size=16", "train.epochs=2", "train.max_steps=10", "train.lr=3e-3",
              "train.warmup_steps=2", "train.log_every=1", "train.val_every=5", *average]
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert main(["train", *common, f"train.out={straight}",
                 f"hydra.run.dir={tmp_path / 'job1'}"]) == 0
    half = straight / "last-5.pt"
    assert checkpoint.load(half, "agent", "tgcp")["training"]["step"] == 5
    assert main(["train", *common, f"train.resume={half}", f"train.out={resumed}",
                 f"hydra.run.dir={tmp_path / 'job2'}"]) == 0

    a, b = weights(straight / training.MODEL), weights(resumed / training.MODEL)
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} resumed tensors differ, e.g. {different[:3]}"
    # the curves too: the resumed run carries the first half's rows and continues them
    ra, rb = curve_rows(straight), curve_rows(resumed)
    assert [(r["step"], r["split"]) for r in ra] == [(r["step"], r["split"]) for r in rb]
    for x, y in zip(ra, rb, strict=True):
        assert {k: x[k] for k in (*TERMS, "lr")} == {k: y[k] for k in (*TERMS, "lr")}
    assert json.loads((resumed / training.RECIPE).read_text())["steps"] == 10
    # and the halfway model is not the final one (the test would be vacuous otherwise)
    assert any(not torch.equal(a[k], v) for k, v in weights(half).items())
    last = checkpoint.load(straight / training.LAST, "agent", "tgcp")
    trained_weights = last["state_dict"]
    if average:  # model.pt is the average, not the last step, and resumed with it
        mean = last["training"]["average"]
        assert all(torch.equal(a[k], mean[f"module.{k}"]) for k in a)
        assert int(mean["n_averaged"]) == 10
        assert any(not torch.equal(a[k], trained_weights[k]) for k in a)
        assert weights(resumed / training.LAST).keys() == a.keys()
    else:
        assert all(torch.equal(a[k], trained_weights[k]) for k in a)


def test_weights_average_ramps_its_decay_and_follows_integer_buffers() -> None:
    """The first update copies the model; update n + 1 moves the average toward it by
    1 - min(decay, (1 + n) / (10 + n)); a BatchNorm's float statistics are averaged, and
    its batch count is the model's."""
    model = torch.nn.Sequential(torch.nn.Linear(2, 1, bias=False), torch.nn.BatchNorm1d(1))
    mean = training.weights_average(model, decay=0.28)
    # copy 1; ramp 2/11: 1 + 1 * 9/11; ramp 3/12: + (4 - 20/11) * 3/4; capped at 0.28:
    # + (8 - 38/11) * 0.72
    for value, expect in ((1.0, 1.0), (2.0, 20 / 11), (4.0, 38 / 11), (8.0, 74 / 11)):
        with torch.no_grad():
            model[0].weight.fill_(value)
        model(torch.randn(4, 2))  # a training-mode pass moves the BatchNorm statistics
        mean.update_parameters(model)
        assert mean.module[0].weight[0, 0].item() == pytest.approx(expect)
    assert int(mean.module[1].num_batches_tracked) == int(model[1].num_batches_tracked) == 4
    assert not torch.equal(mean.module[1].running_mean, model[1].running_mean)


def test_a_read_ahead_thread_trains_the_same_weights(data, tmp_path, monkeypatch) -> None:
    """``train.prefetch`` changes where batches are read (between steps, or by a thread
    ahead), not which: both runs end on the same weights, crossing an epoch, and only the
    second reads through the thread, that many batches ahead."""
    depths: list[int] = []
    thread = training.prefetch

    def spy(source, depth=4):
        depths.append(depth)
        return thread(source, depth)

    monkeypatch.setattr(training, "prefetch", spy)
    common = [*NET, *FAST, f"train.data={data.train}", "train.batch_size=16", "train.epochs=2",
              "train.max_steps=10", "train.lr=3e-3", "train.warmup_steps=2"]
    for ahead in (0, 3):
        assert main(["train", *common, f"train.prefetch={ahead}",
                     f"train.out={tmp_path / str(ahead)}",
                     f"hydra.run.dir={tmp_path / f'job{ahead}'}"]) == 0
        assert set(depths) == ({ahead} if ahead else set()), depths
    a, b = weights(tmp_path / "0" / training.MODEL), weights(tmp_path / "3" / training.MODEL)
    assert all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(0)  # the trainer's seed: the weights both runs started from
    init = TgcpNet(SMALL).state_dict()
    assert any(not torch.equal(a[k], v) for k, v in init.items())


def test_train_errors_are_one_line(sandbox, capsys, data, trained, tmp_path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    net = [*NET, *FAST, "train.max_steps=1"]
    ok = [*net, f"train.data={data.train}", "train.batch_size=8"]
    cases = [
        (["train", *FAST], "train.data is not set"),
        (["train", *FAST, f"train.data={empty}"], f"no dataset at {empty}"),
        (["train", *FAST, "train.data=x", "train.batch_size=0"], "train.batch_size must be >= 1"),
        (["train", *FAST, "train.data=x", "train.prefetch=-1"], "train.prefetch must be >= 0"),
        (["train", *FAST, "train.data=x", "train.grad_clip=nan"],
         "train.grad_clip must be a finite number, got nan"),
        (["train", *FAST, "train.data=x", "train.lr=inf"],
         "train.lr must be a finite number, got inf"),
        (["train", *FAST, "train.data=x", "train.grad_clip=-1"], "train.grad_clip must be >= 0"),
        (["train", *FAST, "train.data=x", "train.ema_decay=1.5"],
         "train.ema_decay must be in (0, 1) or null, got 1.5"),
        (["train", *FAST, f"train.data={data.train}"], "agent.net expects 96x256"),
        (["train", *net, f"train.data={data.train}", "train.batch_size=1000"],
         "fewer than one batch"),
        (["train", *ok, f"train.resume={garbage}"], f"checkpoint {garbage} is corrupt"),
        (["train", *ok, f"train.resume={tmp_path / 'nope.pt'}"], "nope.pt not found"),
        (["train", *ok, f"train.resume={trained.model}"], "resume needs a last.pt"),
        (["train", *net, f"train.data={data.val}", "train.batch_size=8",
          f"train.resume={trained.out / training.LAST}"], "resume with the same dataset"),
        (["train", *ok, f"train.resume={trained.out / training.LAST}"],
         "resume with the same train.* and agent.* settings"),
        (["train", *NET, *FAST, f"train.data={data.train}", "train.batch_size=8",
          "train.epochs=4", "train.max_steps=60", "train.lr=3e-3", "train.warmup_steps=5",
          "train.ema_decay=0.9", f"train.resume={trained.out / training.LAST}"],
         "was trained with train.ema_decay=None, this run has 0.9"),
    ]
    for i, (argv, message) in enumerate(cases):
        err = one_line_error(capsys, [*argv, f"hydra.run.dir=job{i}"])
        assert message in err, (argv, err)
        # a failed job still leaves its record, with the same error
        record = json.loads((Path(f"job{i}") / "record.json").read_text())
        assert record["kind"] == "train" and record["status"] == "failed"
        assert message in record["error"] and err.endswith(f"job{i})")


def test_train_init_and_resume_errors_are_one_line(sandbox, capsys, data, trained,
                                                  tmp_path) -> None:
    ok = [*NET, *FAST, "train.max_steps=1", f"train.data={data.train}", "train.batch_size=8"]
    other = TgcpNetConfig(**{**asdict(SMALL), "feature_dim": 16})
    wrong = tmp_path / "other.pt"
    checkpoint.save(wrong, "agent", "tgcp", {"net": asdict(other), "waypoint_stride": 10,
                                             "ctrl_stride": 5}, TgcpNet(other).state_dict(), {})
    small = tmp_path / "small"
    assert main(["collect", *COLLECT[:2], "world.camera.height=32", "world.camera.width=64",
                 "progress=false", "collect.episodes=1", f"collect.out={small}",
                 f"hydra.run.dir={tmp_path / 'job-small'}"]) == 0
    cases = [
        ([*ok, f"train.init={trained.model}", f"train.resume={trained.out / training.LAST}"],
         "train.resume and train.init are exclusive"),
        ([*ok, f"train.init={wrong}"], "start from a model.pt of the same plugin and sizes"),
        ([*ok[:-2], f"train.data=[{data.train},{small}]", "train.batch_size=8"],
         f"dataset {small} does not match {data.train}"),
    ]
    for i, (argv, message) in enumerate(cases):
        err = one_line_error(capsys, ["train", *argv, f"hydra.run.dir=job{i}"])
        assert message in err, (argv, err)


def test_fine_tuning_on_a_union_of_datasets(data, trained, tmp_path) -> None:
    """train.init starts from the weights (step 0 loss as the trained model's, not a fresh
    one's); a list train.data trains on every part, recorded with their hashes."""
    out = tmp_path / "out"
    assert main(["train", *NET, *FAST, f"train.data=[{data.train},{data.val}]",
                 f"train.init={trained.model}", "train.batch_size=8", "train.max_steps=2",
                 "train.lr=1e-9", "train.warmup_steps=0", "train.log_every=1",
                 f"train.out={out}", f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    recipe = json.loads((out / training.RECIPE).read_text())
    parts = recipe["dataset"]["parts"]
    assert [p["content_hash"] for p in parts] == [Dataset(data.train).content_hash,
                                                   Dataset(data.val).content_hash]
    assert recipe["dataset"]["samples"] == len(Dataset(data.train)) + len(Dataset(data.val))
    assert recipe["init"]["digest"] == checkpoint.digest(trained.model)
    # at lr 1e-9 the weights stay the trained ones (BatchNorm statistics still move)
    tuned, start = weights(out / training.MODEL), weights(trained.model)
    learnt = [k for k in start if "running" not in k and "num_batches" not in k]
    assert all(torch.allclose(tuned[k], start[k], atol=1e-6) for k in learnt)


def test_dataset_streams_only_the_selected_slots(data) -> None:
    ds = Dataset(data.train)
    selection = [np.array([0, 5, 7]), np.array([2])]
    got = [(s["episode"], s["slot"]) for s in ds.samples(selection=selection)]
    assert got == [(0, 0), (0, 5), (0, 7), (1, 2)]
    shuffled = [(s["episode"], s["slot"]) for s in ds.samples(shuffle=True, selection=selection)]
    assert sorted(shuffled) == got


def test_install_writes_the_acting_checkpoint_and_the_whole_recipe(data, trained,
                                                                    tmp_path) -> None:
    """train.install: DEST.pt keeps what the agent acts on (the auxiliary scene-fact head is
    left out), DEST.json the recipe with each dataset's manifest summary and, nested, the
    recipe of the train.init model; the installed checkpoint drives."""
    out, dest = tmp_path / "out", tmp_path / "shipped" / "tiny.pt"
    assert main(["train", *NET, *FAST, "agent.net.affordances=[light_stop]",
                 f"train.data=[{data.train},{data.val}]", f"train.val_data={data.val}",
                 "train.batch_size=8", "train.max_steps=2", f"train.out={out}",
                 f"train.install={dest}", f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    trained_blob = checkpoint.load(out / training.MODEL, "agent", "tgcp")
    installed = checkpoint.load(dest, "agent", "tgcp")
    assert any(k.startswith("affordance_head.") for k in trained_blob["state_dict"])
    assert installed["state_dict"].keys() == {k for k in trained_blob["state_dict"]
                                              if not k.startswith("affordance_head.")}
    assert all(torch.equal(installed["state_dict"][k], v)
               for k, v in trained_blob["state_dict"].items() if k in installed["state_dict"])
    assert "affordances" not in installed["meta"]["net"]
    assert "affordance_scales" not in installed["meta"]
    recipe = json.loads(dest.with_suffix(".json").read_text())
    assert [recipe["collect"][k]["content_hash"] for k in ("train0", "train1", "val")] == [
        Dataset(data.train).content_hash, Dataset(data.val).content_hash,
        Dataset(data.val).content_hash]
    assert recipe["command"].startswith("tocd-bench train ") and "train.install=" in \
        recipe["command"]
    record = json.loads((tmp_path / "job" / "record.json").read_text())
    assert record["status"] == "ok" and record["installed"] == str(dest)

    tuned = tmp_path / "tuned.pt"
    assert main(["train", *NET, *FAST, f"train.data={data.train}", "train.batch_size=8",
                 "train.max_steps=1", f"train.init={trained.model}",
                 f"train.out={tmp_path / 'tuned'}", f"train.install={tuned}",
                 f"hydra.run.dir={tmp_path / 'job2'}"]) == 0
    chain = json.loads(tuned.with_suffix(".json").read_text())
    assert chain["init"]["digest"] == checkpoint.digest(trained.model)
    assert chain["init"]["recipe"]["collect"]["train"]["content_hash"] == \
        Dataset(data.train).content_hash
