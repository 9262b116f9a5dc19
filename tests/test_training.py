"""`tocd-bench train` and the TGCP agent: outputs, recipe, loss, exact resume, one-line
checkpoint errors, the waypoint controller and the branch fusion.

Everything trains a small TgcpNet on a tiny dataset of 48 x 96 frames collected here
(module fixtures), single-threaded, so that the whole file stays within seconds.
"""

from __future__ import annotations

import copy
import csv
import importlib.util
import json
import shutil
import subprocess
import sys
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from conftest import one_line_error

torch = pytest.importorskip("torch")

from tocd_bench_plugins.agents._tgcp_model import (  # noqa: E402
    TgcpNet,
    TgcpNetConfig,
    join_fact_heads,
)
from tocd_bench_plugins.agents.tgcp import (  # noqa: E402
    SHIPPED,
    BranchCommand,
    TgcpAgent,
    TgcpConfig,
    TgcpTraining,
    fold_batch_norm,
)
from tocd_bench_plugins.agents.tgcp import __version__ as tgcp_version  # noqa: E402

from tocd_bench import checkpoint, training  # noqa: E402
from tocd_bench.base import Action, Delay, EdgeObservation, Measurements  # noqa: E402
from tocd_bench.cli import main  # noqa: E402
from tocd_bench.config.schema import TrainConfig  # noqa: E402
from tocd_bench.dataset import Dataset  # noqa: E402

H, W = 48, 96  # [px] camera of the tiny datasets
CAMERA = [f"world.camera.height={H}", f"world.camera.width={W}"]
COLLECT = ["collect.max_slots=60", "collect.future_slots=25", *CAMERA, "progress=false"]
# n_waypoints * waypoint_stride (10) = 40 planned slots; n_future_ctrl * ctrl_stride (5) = 20 <= 25
NET = [f"agent.net.image_height={H}", f"agent.net.image_width={W}",
       "agent.net.channels=[8,16,16]", "agent.net.strides=[2,2,2]",
       "agent.net.measurement_dim=16", "agent.net.feature_dim=32", "agent.net.head_dim=16",
       "agent.net.n_waypoints=4", "agent.net.n_future_ctrl=4"]
SMALL = TgcpNetConfig(image_height=H, image_width=W, channels=(8, 16, 16), strides=(2, 2, 2),
                      measurement_dim=16, feature_dim=32, head_dim=16, n_waypoints=4,
                      n_future_ctrl=4)
FAST = ["train.threads=1", "progress=false"]
# the tiny driving protocol: one route, five slots
RUN = ["run", "agent=tgcp", "eval.towns=[test_town05]", "eval.routes=[0]",
       "eval.weathers=[ClearNoon]", "eval.repetitions=1", "loop.max_slots=5", "progress=false"]
TERMS = ("wp", "ctrl", "ctrl_future", "speed", "total")


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / training.CURVES_CSV, newline="") as f:
        return list(csv.DictReader(f))


def _state(path: Path) -> dict[str, torch.Tensor]:
    return checkpoint.load(path, "agent", "tgcp")["state_dict"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> SimpleNamespace:
    """Train: 2 episodes x 60 slots (seed 0); validation: 1 episode (seed 1)."""
    root = tmp_path_factory.mktemp("data")
    train, val = root / "train", root / "val"
    assert main(["collect", *COLLECT, "collect.episodes=2", f"collect.out={train}",
                 f"hydra.run.dir={root / 'job-train'}"]) == 0
    assert main(["collect", *COLLECT, "collect.episodes=1", "collect.seed=1",
                 f"collect.out={val}", f"hydra.run.dir={root / 'job-val'}"]) == 0
    return SimpleNamespace(train=train, val=val)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> SimpleNamespace:
    """60 steps (4 epochs of 15 batches of 8) at lr 3e-3, validated every 25 steps."""
    root = tmp_path_factory.mktemp("trained")
    out, job = root / "out", root / "job"
    assert main(["train", *NET, *FAST, f"train.data={data.train}", f"train.val_data={data.val}",
                 "train.batch_size=8", "train.epochs=4", "train.max_steps=60", "train.lr=3e-3",
                 "train.warmup_steps=5", "train.log_every=5", "train.val_every=25",
                 f"train.out={out}", f"hydra.run.dir={job}"]) == 0
    return SimpleNamespace(out=out, job=job, model=out / training.MODEL)


# ------------------------------------------------------------------ outputs


def test_train_writes_model_checkpoints_curves_recipe_and_record(data, trained) -> None:
    out = trained.out
    for name in (training.LAST, training.MODEL, training.RECIPE, training.CURVES_CSV,
                 training.CURVES_PNG):
        assert (out / name).is_file(), name
    assert (out / training.CURVES_PNG).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    rows = _rows(out)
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
    rows = _rows(trained.out)
    train_rows = [r for r in rows if r["split"] == "train"]
    total = [float(r["total"]) for r in train_rows]
    wp = [float(r["wp"]) for r in train_rows]
    # every logged value averages 5 steps; first three logs (steps 1-15) vs last three
    assert np.mean(total[:3]) > np.mean(total[-3:]) + 1.0, total
    assert np.mean(wp[-3:]) < 0.75 * np.mean(wp[:3]), wp
    val = [float(r["total"]) for r in rows if r["split"] == "val"]
    assert val[-1] < val[0], val


SLOW_BF16 = "ignore:train.precision=bf16 on a CPU without AVX-512"


@pytest.mark.filterwarnings(SLOW_BF16)
def test_bf16_autocast_trains_like_fp32_and_keeps_fp32_weights(data, trained,
                                                               tmp_path) -> None:
    """The `trained` run again with the forward passes under bf16 autocast: its first
    logged losses (steps 1-5, same seed and batches) track the fp32 run's, it learns, and
    what it saves is fp32 weights with the precision in the recipe."""
    out = tmp_path / "bf16"
    assert main(["train", *NET, *FAST, f"train.data={data.train}", f"train.val_data={data.val}",
                 "train.batch_size=8", "train.epochs=4", "train.max_steps=60", "train.lr=3e-3",
                 "train.warmup_steps=5", "train.log_every=5", "train.val_every=25",
                 "train.precision=bf16", f"train.out={out}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    fp32 = [r for r in _rows(trained.out) if r["split"] == "train"]
    bf16 = [r for r in _rows(out) if r["split"] == "train"]
    assert float(bf16[0]["wp"]) == pytest.approx(float(fp32[0]["wp"]), rel=0.05)
    assert float(bf16[0]["total"]) != float(fp32[0]["total"])  # it did run in bf16
    val = [float(r["total"]) for r in _rows(out) if r["split"] == "val"]
    assert val[-1] < val[0], val
    state = _state(out / training.MODEL)
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float32}
    recipe = json.loads((out / training.RECIPE).read_text())
    assert recipe["train_config"]["precision"] == "bf16"


@pytest.mark.filterwarnings(SLOW_BF16)
def test_bf16_forward_casts_back_to_fp32() -> None:
    """Under :func:`training.forward_precision`'s bf16 context a layer computes in bf16 and
    the model hands fp32 to the loss; the fp32 context leaves the forward pass as it is."""
    torch.manual_seed(0)
    x = torch.randn(4, 64)
    exact = torch.nn.Linear(64, 8)
    want = exact(x)
    rounded = torch.nn.Linear(64, 8)
    rounded.load_state_dict(exact.state_dict())
    with training.forward_precision(rounded, "bf16")():
        got = rounded(x)
    assert got.dtype == torch.float32
    assert not torch.equal(got, want) and torch.allclose(got, want, atol=0.1)
    with training.forward_precision(exact, "fp32")():
        assert torch.equal(exact(x), want)


@pytest.mark.parametrize("capability, slow", [("AVX2", True), ("DEFAULT", True),
                                              ("AVX512", False)])
def test_bf16_warns_on_a_cpu_without_bf16_kernels(monkeypatch, capability, slow) -> None:
    """bf16 autocast on a CPU whose torch capability has no native bf16 kernels warns that it
    runs slower than fp32, and says to use fp32; fp32 never warns."""
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        training.forward_precision(torch.nn.Linear(2, 1), "bf16")
        training.forward_precision(torch.nn.Linear(2, 1), "fp32")
    messages = [str(w.message) for w in caught]
    assert messages == ([f"train.precision=bf16 on a CPU without AVX-512 (torch capability "
                         f"{capability}) has no native bf16 kernels and runs several times "
                         f"slower than fp32: use train.precision=fp32 here"] if slow else [])


def test_learning_rate_schedule() -> None:
    tc = TrainConfig(lr=1e-3, warmup_steps=4, min_lr_ratio=0.1)
    lrs = [training.lr_at(s, 20, tc) for s in range(25)]
    assert lrs[:4] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])
    assert lrs[4] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:], strict=False))  # cosine decay
    assert lrs[20] == pytest.approx(1e-4) and lrs[24] == pytest.approx(1e-4)  # floor


# ------------------------------------------------------------------ resume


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

    a, b = _state(straight / training.MODEL), _state(resumed / training.MODEL)
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} resumed tensors differ, e.g. {different[:3]}"
    # the curves too: the resumed run carries the first half's rows and continues them
    ra, rb = _rows(straight), _rows(resumed)
    assert [(r["step"], r["split"]) for r in ra] == [(r["step"], r["split"]) for r in rb]
    for x, y in zip(ra, rb, strict=True):
        assert {k: x[k] for k in (*TERMS, "lr")} == {k: y[k] for k in (*TERMS, "lr")}
    assert json.loads((resumed / training.RECIPE).read_text())["steps"] == 10
    # and the halfway model is not the final one (the test would be vacuous otherwise)
    assert any(not torch.equal(a[k], v) for k, v in _state(half).items())
    last = checkpoint.load(straight / training.LAST, "agent", "tgcp")
    trained_weights = last["state_dict"]
    if average:  # model.pt is the average, not the last step, and resumed with it
        mean = last["training"]["average"]
        assert all(torch.equal(a[k], mean[f"module.{k}"]) for k in a)
        assert int(mean["n_averaged"]) == 10
        assert any(not torch.equal(a[k], trained_weights[k]) for k in a)
        assert _state(resumed / training.LAST).keys() == a.keys()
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
    a, b = _state(tmp_path / "0" / training.MODEL), _state(tmp_path / "3" / training.MODEL)
    assert all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(0)  # the trainer's seed: the weights both runs started from
    init = TgcpNet(SMALL).state_dict()
    assert any(not torch.equal(a[k], v) for k, v in init.items())


# ------------------------------------------------------------------ train errors


@pytest.mark.filterwarnings(SLOW_BF16)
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
        (["train", *FAST, "train.data=x", "train.precision=fp16"],
         "train.precision must be one of fp32, bf16, got 'fp16'"),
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
          "train.precision=bf16", f"train.resume={trained.out / training.LAST}"],
         "was trained with train.precision='fp32', this run has 'bf16'"),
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


def test_scene_fact_head_trains_on_the_experts_facts_and_its_checkpoint_drives(
        sandbox, capsys, data, tmp_path) -> None:
    """agent.net.affordances adds a head trained on the dataset's scene facts (scaled by
    agent.affordance_scales), here also fed to the decoders (agent.net.affordance_inputs);
    its checkpoint records the names, scales and inputs, and drives."""
    facts = ["agent.net.affordances=[light_stop,lead_gap]", "agent.net.affordance_inputs=true"]
    out = tmp_path / "out"
    assert main(["train", *NET, *FAST, *facts, f"train.data={data.train}",
                 f"train.val_data={data.val}", "train.batch_size=8", "train.max_steps=6",
                 "train.log_every=3", "train.val_every=6", f"train.out={out}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    rows = _rows(out)
    assert {r["split"] for r in rows} == {"train", "val"}
    assert all(np.isfinite(float(r["affordance"])) for r in rows)
    meta = checkpoint.load(out / training.MODEL, "agent", "tgcp")["meta"]
    assert meta["net"]["affordances"] == ["light_stop", "lead_gap"]
    assert meta["affordance_scales"] == {"light_stop": 1.0, "lead_gap": 50.0}
    assert meta["net"]["affordance_inputs"] is True

    cfg = TgcpConfig(net=replace(SMALL, affordances=("light_stop", "lead_gap")))
    trainable = TgcpTraining(cfg)
    train = Dataset(data.train)
    trainable.check(train)
    batch = next(train.batches(8))
    names = train.affordances
    expected = batch["affordances"][:, [names.index("light_stop"), names.index("lead_gap")]]
    got = trainable.targets(batch)["affordances"].numpy()
    np.testing.assert_allclose(got, expected / np.array([1.0, 50.0]), rtol=1e-6)
    # a smaller scale clips the fact there: a gap of 30 m or the 50 m horizon reads 1
    near = TgcpTraining(replace(cfg, affordance_scales={**cfg.affordance_scales, "lead_gap": 10.0}))
    near.check(train)
    clipped = near.targets(batch)["affordances"].numpy()[:, 1]
    np.testing.assert_allclose(clipped, np.minimum(expected[:, 1], 10.0) / 10.0, rtol=1e-6)
    assert (expected[:, 1] > 10.0).any() and clipped.max() <= 1.0

    assert main([*RUN, *CAMERA, f"agent.checkpoint={out / training.MODEL}",
                 f"hydra.run.dir={tmp_path / 'drive'}"]) == 0

    ok = [*NET, *FAST, "train.max_steps=1", f"train.data={data.train}", "train.batch_size=8"]
    cases = [
        (["agent.net.affordances=[colour]"], "agent.net.affordances names ['colour'] without "
                                             "a scale"),
        (["agent.net.affordances=[colour]", "+agent.affordance_scales.colour=1.0"],
         f"dataset {data.train} has no scene facts ['colour']"),
        (["agent.net.affordance_inputs=true"], "affordance_inputs needs a head"),
    ]
    for i, (argv, message) in enumerate(cases):
        err = one_line_error(capsys, ["train", *ok, *argv, f"hydra.run.dir={tmp_path}/e{i}"])
        assert message in err, (argv, err)


def test_a_head_trained_alone_on_a_frozen_checkpoint_guards_its_driving(
        sandbox, capsys, data, trained, tmp_path) -> None:
    """agent.train_head_only trains a scene-fact head on train.init's weights, which lack
    it and stay as they were; the checkpoint then drives with the light guard on."""
    head = ["agent.train_head_only=true",
            "agent.net.affordances=[light_distance,light_stop,lead_gap]",
            "agent.net.affordance_source=map", "agent.affordance_scales.light_distance=30"]
    out = tmp_path / "out"
    assert main(["train", *NET, *FAST, *head, f"train.data={data.train}",
                 f"train.init={trained.model}", "train.batch_size=8", "train.max_steps=8",
                 "train.lr=3e-3", "train.log_every=4", f"train.out={out}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    start, got = _state(trained.model), _state(out / training.MODEL)
    assert all(torch.equal(start[k], got[k]) for k in start)
    assert {k for k in got if k not in start} == {k for k in got
                                                  if k.startswith("affordance_head.")}
    losses = [float(r["affordance"]) for r in _rows(out) if r["split"] == "train"]
    assert losses[-1] < losses[0]
    # from a checkpoint with the same head, that head goes on from where it stopped
    again = tmp_path / "again"
    assert main(["train", *NET, *FAST, *head, f"train.data={data.train}",
                 f"train.init={out / training.MODEL}", "train.batch_size=8", "train.max_steps=1",
                 "train.lr=1e-9", "train.warmup_steps=0", "train.log_every=1",
                 f"train.out={again}", f"hydra.run.dir={tmp_path / 'job2'}"]) == 0
    assert float(_rows(again)[0]["affordance"]) < losses[0]
    before, after = _state(out / training.MODEL), _state(again / training.MODEL)
    assert all(torch.allclose(v, after[k], atol=1e-6) for k, v in before.items())
    meta = checkpoint.load(out / training.MODEL, "agent", "tgcp")["meta"]
    assert meta["net"]["affordance_source"] == "map"
    assert meta["affordance_scales"] == {"light_distance": 30.0, "light_stop": 1.0,
                                         "lead_gap": 50.0}

    agent = TgcpAgent(TgcpConfig(checkpoint=str(out / training.MODEL)))
    agent.act(_obs(np.random.default_rng(0), 2.0, 4))
    facts = agent.last_output["facts"]
    # the light guard is on by default; the gap guard off, with lead_gap in the same head
    assert set(facts) == {"light_stop", "light_distance"}
    assert all(np.isfinite(v) for v in facts.values())
    # a guard that always fires overrides the fused command; switched off, the trunk drives
    # alone and the head is not even run
    rng = np.random.default_rng(1)
    frames = [_obs(rng, float(rng.uniform(0.0, 8.0)), 1 + i % 4) for i in range(8)]
    always = TgcpAgent(TgcpConfig(checkpoint=str(out / training.MODEL), guard_stop_p=-1.0,
                                  guard_margin=1e6))
    gap = TgcpAgent(TgcpConfig(checkpoint=str(out / training.MODEL), guard_light=False,
                               guard_gap=True, guard_gap_margin=1e6))
    off = TgcpAgent(TgcpConfig(checkpoint=str(out / training.MODEL), guard_light=False))
    trunk = TgcpAgent(TgcpConfig(checkpoint=str(trained.model)))
    for obs in frames:
        action = always.act(obs)
        assert always.last_output["guard"] == "light"
        assert (action.throttle, action.brake) == (0.0, 1.0)
        assert action.steer == pytest.approx(always.fuse(always.last_output["traj"],
                                                         always.last_output["ctrl"]).steer)
        action = gap.act(obs)
        assert (gap.last_output["guard"], set(gap.last_output["facts"])) == ("gap", {"lead_gap"})
        assert (action.throttle, action.brake) == (0.0, 1.0)
        assert off.act(obs) == trunk.act(obs)
        assert "facts" not in off.last_output
    assert off._net.affordance_head is None
    assert main([*RUN, *CAMERA, f"agent.checkpoint={out / training.MODEL}",
                 f"hydra.run.dir={tmp_path / 'drive'}"]) == 0

    cases = [
        ([*RUN, *CAMERA, f"agent.checkpoint={trained.model}", "agent.guard_light=true"],
         f"checkpoint {trained.model} has no scene-fact head predicting "
         "['light_stop', 'light_distance']"),
        ([*RUN, *CAMERA, f"agent.checkpoint={trained.model}", "agent.guard_gap=true"],
         f"checkpoint {trained.model} has no scene-fact head predicting ['lead_gap']"),
        ([*RUN, *CAMERA, f"agent.checkpoint={out / training.MODEL}", "agent.guard_decel=0"],
         "agent.guard_decel and guard_gap_decel must be > 0"),
        ([*RUN, *CAMERA, f"agent.checkpoint={out / training.MODEL}", "agent.green_start=true"],
         "agent.green_start drives off on the light and gap guards' facts, and with "
         f"checkpoint {out / training.MODEL} the guards read ['light_distance', 'light_stop']"),
        ([*RUN, *CAMERA, "agent.go_after=0"], "agent.go_after must be >= 1 slot"),
        (["train", *NET, *FAST, "agent.train_head_only=true", f"train.data={data.train}",
          f"train.init={trained.model}", "train.max_steps=1"],
         "agent.train_head_only trains a scene-fact head"),
        (["train", *NET, "agent.net.feature_dim=24", *FAST, "agent.train_head_only=true",
          "agent.net.affordances=[light_stop]", "agent.net.affordance_source=map",
          f"train.data={data.train}", f"train.init={out / training.MODEL}",
          "train.max_steps=1"],
         f"checkpoint {out / training.MODEL} was made with net="),
    ]
    for i, (argv, message) in enumerate(cases):
        err = one_line_error(capsys, [*argv, f"hydra.run.dir={tmp_path}/e{i}"])
        assert message in err, (argv, err)


def _script(name: str) -> Any:
    """scripts/NAME.py as a module (scripts/ is no package)."""
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_heads_trained_alone_on_one_trunk_join_into_a_checkpoint_with_both_guards(
        data, trained, tmp_path) -> None:
    """Two heads trained on the same frozen checkpoint join into one network: the first
    head's light facts and the second's lead_gap, each as its part computed it, and the
    trunk's driving unchanged; the joined checkpoint turns the gap guard on by itself."""
    facts = "agent.net.affordances=[light_distance,light_stop,lead_gap]"
    runs = []
    for i, extra in enumerate((["train.seed=0"], ["train.seed=1", "agent.far_keep=0.5"])):
        runs.append(tmp_path / f"head{i}")
        assert main(["train", *NET, *FAST, "agent.train_head_only=true", facts,
                     "agent.net.affordance_source=map", f"train.data={data.train}",
                     f"train.init={trained.model}", "train.batch_size=8", "train.max_steps=4",
                     "train.lr=3e-3", "train.log_every=2", *extra, f"train.out={runs[i]}",
                     f"hydra.run.dir={tmp_path / f'job{i}'}"]) == 0
    light, gap = (str(r / training.MODEL) for r in runs)
    # the recipe's two scripts: join, then install with each head's datasets
    joined = tmp_path / "joined"
    script = Path(__file__).resolve().parents[1] / "scripts"
    subprocess.run([sys.executable, script / "join_fact_heads.py", joined,
                    f"{runs[0]}:light_distance,light_stop", f"{runs[1]}:lead_gap"], check=True)
    model = joined / training.MODEL
    # the recipe's last stage: the go at the line, calibrated, into the checkpoint
    before = _state(model)
    calibrate = _script("calibrate_go")
    calibrate.write_calibration(str(model), 0.71, [str(data.val)], "calibrate_go.py ...")
    assert _state(model).keys() == before.keys()
    assert all(torch.equal(_state(model)[k], v) for k, v in before.items())
    subprocess.run([sys.executable, script / "install_checkpoint.py", joined,
                    tmp_path / "installed.pt", "test.sh"], check=True)
    installed = json.loads((tmp_path / "installed.json").read_text())
    assert installed["calibration"]["go_stop_p"] == 0.71
    assert installed["calibration"]["data"][str(data.val)]["content_hash"] == \
        Dataset(data.val).content_hash
    for path in (model, tmp_path / "installed.pt"):
        calibrated = TgcpAgent(TgcpConfig(checkpoint=str(path)))
        calibrated._load()
        assert calibrated.go_stop_p == 0.71
        overridden = TgcpAgent(TgcpConfig(checkpoint=str(path), go_stop_p=0.6))
        overridden._load()
        assert overridden.go_stop_p == 0.6
    # a later join that keeps the light head keeps its go level
    rejoined = tmp_path / "rejoined"
    subprocess.run([sys.executable, script / "join_fact_heads.py", rejoined,
                    f"{joined}:light_distance,light_stop", f"{runs[1]}:lead_gap"], check=True)
    blob = checkpoint.load(rejoined / training.MODEL, "agent", "tgcp")
    assert blob["meta"]["go_stop_p"] == 0.71 == blob["recipe"]["calibration"]["go_stop_p"]
    gap_only = tmp_path / "gap_only"
    subprocess.run([sys.executable, script / "join_fact_heads.py", gap_only,
                    f"{joined}:lead_gap"], check=True)
    assert "go_stop_p" not in checkpoint.load(gap_only / training.MODEL, "agent", "tgcp")["meta"]
    for head in installed["heads"]:
        assert head["recipe"]["collect"]["train"]["content_hash"] == \
            Dataset(data.train).content_hash
        assert head["recipe"]["init"]["recipe"]["dataset"]["content_hash"] == \
            Dataset(data.train).content_hash
    bad = subprocess.run([sys.executable, script / "join_fact_heads.py", tmp_path / "bad",
                          f"{runs[0]}:lead_gap", f"{tmp_path}:lead_gap"], capture_output=True,
                         text=True)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        f"error: checkpoint {tmp_path / training.MODEL} not found"]
    blob = checkpoint.load(model, "agent", "tgcp")
    assert list(blob["meta"]["net"]["affordances"]) == ["light_distance", "light_stop", "lead_gap"]
    assert list(blob["meta"]["net"]["affordance_heads"]) == [2, 1]
    assert [h["checkpoint"] for h in blob["recipe"]["heads"]] == [light, gap]
    assert blob["recipe"]["heads"][1]["recipe"]["config"]["agent"]["far_keep"] == 0.5

    def net(path) -> Any:
        return checkpoint.load_model(path, "agent", "tgcp",
                                     lambda m: TgcpNet(TgcpNetConfig(**m["net"]))).eval()

    rng = np.random.default_rng(0)
    x = (torch.from_numpy(rng.integers(0, 256, (3, 3, H, W), dtype=np.uint8)),
         torch.tensor([0.0, 3.0, 7.0]), torch.tensor([1, 3, 4]), torch.randn(3, 2) * 10)
    with torch.no_grad():
        a, b, j, trunk = net(light)(*x), net(gap)(*x), net(model)(*x), net(trained.model)(*x)
    assert not torch.allclose(a["affordances"][:, 2], b["affordances"][:, 2])
    torch.testing.assert_close(j["affordances"], torch.cat([a["affordances"][:, :2],
                                                            b["affordances"][:, 2:]], 1))
    for key in ("waypoints", "alpha", "beta", "speed"):
        torch.testing.assert_close(j[key], trunk[key])

    agent = TgcpAgent(TgcpConfig(checkpoint=str(model)))
    agent.act(_obs(rng, 2.0, 4))
    assert set(agent.last_output["facts"]) == {"light_stop", "light_distance", "lead_gap"}
    # with both guards the green start is on; where it drives (its rule is tested alone
    # below), the network's pedals give way to its throttle, and a guard still brakes first
    assert agent._green
    quiet = TgcpAgent(TgcpConfig(checkpoint=str(model), guard_stop_p=1e6, guard_gap=False))
    braking = TgcpAgent(TgcpConfig(checkpoint=str(model), guard_stop_p=-1.0, guard_margin=1e6))
    for starter in (quiet, braking):
        starter._load()
        starter._green, starter.starts_at_green = True, lambda facts, speed: True
    for obs in [_obs(rng, 0.0, 4) for _ in range(3)]:
        action = quiet.act(obs)
        net_action = quiet.fuse(quiet.last_output["traj"], quiet.last_output["ctrl"])
        assert quiet.last_output["green_start"] and "guard" not in quiet.last_output
        assert action == Action(steer=net_action.steer, throttle=max(net_action.throttle, 0.5))
        assert braking.act(obs) == Action(steer=net_action.steer, brake=1.0)
        assert "green_start" not in braking.last_output
    # a lead_gap shared with the light facts in one head does not turn the gap guard on
    single = TgcpAgent(TgcpConfig(checkpoint=gap))
    single.act(_obs(rng, 2.0, 4))
    assert set(single.last_output["facts"]) == {"light_stop", "light_distance"}
    # scripts/probe_light.py reads a joined checkpoint's light_stop head on every slot
    probe = _script("probe_light")
    read = probe.read(net(model), Dataset(data.val), 1)
    slots = sum(s["slots"] for s in Dataset(data.val).shards)
    assert read["head"].shape == read["distance"].shape == (slots,)
    assert read["x"].shape == (slots, 2 * SMALL.feature_dim)
    # the light_stop column, which the joined network takes from the light head's part
    np.testing.assert_allclose(read["head"], probe.read(net(light), Dataset(data.val), 1)["head"],
                               rtol=1e-5, atol=1e-6)

    shifted = net(gap)
    with torch.no_grad():
        shifted.encoder.net[0].weight.add_(1.0)
    with pytest.raises(ValueError, match="part 1 has another trunk than part 0"):
        join_fact_heads([(net(light), ("light_stop",)), (shifted, ("lead_gap",))])
    with pytest.raises(ValueError, match="part 1 must have scene-fact heads"):
        join_fact_heads([(net(light), ("light_stop",)), (net(trained.model), ("lead_gap",))])
    with pytest.raises(ValueError, match="the parts name a fact twice"):
        join_fact_heads([(net(light), ("lead_gap",)), (net(gap), ("lead_gap",))])
    with pytest.raises(ValueError, match=r"part 0 names \['colour'\]"):
        join_fact_heads([(net(light), ("colour",))])

    # a third head, trained on the joined checkpoint (its heads left out), joins with a
    # choice of the joined heads' facts; each head's rows as its part computed them
    third = tmp_path / "third"
    assert main(["train", *NET, *FAST, "agent.train_head_only=true",
                 "agent.net.affordances=[yield_gap]", "agent.net.affordance_source=map",
                 f"train.data={data.train}", f"train.init={model}", "train.batch_size=8",
                 "train.max_steps=2", "train.log_every=1", f"train.out={third}",
                 f"hydra.run.dir={tmp_path / 'job3'}"]) == 0
    start, got = _state(model), _state(third / training.MODEL)
    assert all(torch.equal(v, got[k]) for k, v in start.items()
               if not k.startswith("affordance_head."))
    subprocess.run([sys.executable, script / "join_fact_heads.py", tmp_path / "three",
                    f"{joined}:light_stop,lead_gap", f"{third}:yield_gap"], check=True)
    subprocess.run([sys.executable, script / "install_checkpoint.py", tmp_path / "three",
                    tmp_path / "three.pt", "test.sh"], check=True)
    nested = json.loads((tmp_path / "three.json").read_text())["heads"][0]["recipe"]["heads"]
    assert [h["recipe"]["collect"]["train"]["content_hash"] for h in nested] == \
        [Dataset(data.train).content_hash] * 2  # a joined part's heads keep their datasets
    three = net(tmp_path / "three" / training.MODEL)
    assert (three.cfg.affordances, three.cfg.affordance_heads) == (
        ("light_stop", "lead_gap", "yield_gap"), (1, 1, 1))
    with torch.no_grad():
        t, y = three(*x), net(third / training.MODEL)(*x)
    torch.testing.assert_close(t["affordances"], torch.cat(
        [j["affordances"][:, 1:], y["affordances"]], 1))
    # its own head for yield_gap turns the yield guard on (the light guard, without
    # light_distance, stays off)
    yielding = TgcpAgent(TgcpConfig(checkpoint=str(tmp_path / "three" / training.MODEL)))
    yielding.act(_obs(rng, 2.0, 4))
    assert set(yielding.last_output["facts"]) == {"lead_gap", "yield_gap"}


@pytest.mark.parametrize(("stop", "distance", "speed", "brakes"), [
    (0.9, 2.0, 0.0, True),    # waiting at the line
    (0.1, 2.0, 0.0, False),   # it turned green
    (0.9, 12.0, 6.0, False),  # reach 3 + 36 / 6 = 9 m at 6 m/s
    (0.9, 8.0, 6.0, True),
    (0.9, 8.0, 2.0, False),   # reach 3.7 m at 2 m/s
])
def test_guard_brakes_for_a_stop_line_in_reach(stop, distance, speed, brakes) -> None:
    """light_stop > 0.5 and the line within 3 m + v^2 / (2 * 3 m/s^2)."""
    facts = {"light_stop": stop, "light_distance": distance}
    assert _agent().guard_brakes(facts, speed) == ("light" if brakes else None)


@pytest.mark.parametrize(("gap", "speed", "rule"), [
    (1.8, 0.0, "gap"),    # standing close behind a car
    (2.2, 0.0, None),     # reach 2 m at a standstill
    (2.05, 1.0, "gap"),   # reach 2 + 1 / 12 m at 1 m/s
    (4.5, 6.0, "gap"),    # 2 + 36 / 12 = 5 m at 6 m/s
    (5.5, 6.0, None),
])
def test_guard_brakes_for_a_lead_car_or_a_pedestrian_in_reach(gap, speed, rule) -> None:
    """lead_gap (or ped_gap) within 2 m + v^2 / (2 * 6 m/s^2); the light rule needs its
    own facts."""
    assert _agent().guard_brakes({"lead_gap": gap}, speed) == rule
    facts = {"light_stop": 0.1, "light_distance": 2.0, "lead_gap": gap}
    assert _agent().guard_brakes(facts, speed) == rule
    walker = {"lead_gap": 50.0, "ped_gap": gap}
    assert _agent().guard_brakes(walker, speed) == (rule and "ped")


@pytest.mark.parametrize(("gap", "speed", "rule"), [
    (2.9, 0.0, "yield"),  # the light's reach, 3 m at a standstill: the expert waits 3 m short
    (3.1, 0.0, None),
    (8.9, 6.0, "yield"),  # 3 + 36 / 6 = 9 m at 6 m/s
    (9.1, 6.0, None),
])
def test_guard_yields_to_an_actor_in_reach(gap, speed, rule) -> None:
    """yield_gap within the light guard's 3 m + v^2 / (2 * 3 m/s^2), whatever the lead car
    does."""
    assert _agent().guard_brakes({"lead_gap": 50.0, "yield_gap": gap}, speed) == rule


@pytest.mark.parametrize(("gap", "speed", "rule"), [
    (3.1, 1.0, "road"),   # 3 + 1 / 6 m at 1 m/s
    (3.3, 1.0, None),
    (8.9, 6.0, "road"),   # 3 + 36 / 6 = 9 m at 6 m/s, where ped_gap's 5 m is too late
    (9.1, 6.0, None),
    (0.5, 0.0, None),     # standing: a walker beside the path waits for the car
    (0.5, 0.9, None),     # and the car creeps past it
])
def test_guard_brakes_for_a_walker_on_the_road_in_a_planned_stops_reach(gap, speed,
                                                                        rule) -> None:
    """ped_road within 3 m + v^2 / (2 * 3 m/s^2), from 1 m/s up."""
    assert _agent().guard_brakes({"lead_gap": 50.0, "ped_road": gap}, speed) == rule


def test_road_walker_guard_is_on_with_a_separate_ped_road_head() -> None:
    facts = ("light_distance", "light_stop", "lead_gap", "ped_road")

    def read(separate: bool, **kw) -> dict[str, tuple[int, float]]:
        agent = _agent(**kw)
        agent._meta["affordance_scales"] = {"light_distance": 30.0, "light_stop": 1.0,
                                            "lead_gap": 10.0, "ped_road": 20.0}
        return agent._guard_facts(facts, separate)

    assert read(True)["ped_road"] == (3, 20.0)
    assert "ped_road" not in read(False)  # one shared head
    assert "ped_road" not in read(True, guard_ped_road=False)
    with pytest.raises(ValueError, match=r"no scene-fact head predicting \['ped_road'\]"):
        _agent(guard_ped_road=True)._guard_facts(facts[:3], separate=True)


AT_GREEN = {"light_stop": 0.2, "light_distance": 1.5, "lead_gap": 8.0}


def test_green_start_drives_off_after_standing_at_a_green_line() -> None:
    """go_after slots standing at a line that reads as a go, then on until go_speed."""
    agent = _agent(go_after=3)
    assert [agent.starts_at_green(AT_GREEN, 0.0) for _ in range(4)] == [False, False, True,
                                                                        True]
    assert agent.starts_at_green(AT_GREEN, 1.9)  # rolling off: on until 2 m/s
    assert not agent.starts_at_green(AT_GREEN, 2.1)
    assert not agent.starts_at_green(AT_GREEN, 0.0)  # the count starts again


@pytest.mark.parametrize(("change", "speed"), [
    ({"light_stop": 0.6}, 0.0),      # the head reads a stop: the light guard's business
    ({"light_distance": 3.5}, 0.0),  # not at the line (beyond guard_margin, 3 m)
    ({"lead_gap": 4.5}, 0.0),        # a car within go_gap (5 m), as in a queue
    ({}, 0.2),                       # not standing
])
def test_green_start_waits_unless_standing_at_a_clear_green_line(change, speed) -> None:
    agent = _agent(go_after=3)
    facts = {**AT_GREEN, **change}
    assert not any([agent.starts_at_green(AT_GREEN, 0.0), agent.starts_at_green(AT_GREEN, 0.0),
                    agent.starts_at_green(facts, speed), agent.starts_at_green(AT_GREEN, 0.0),
                    agent.starts_at_green(AT_GREEN, 0.0)])
    assert agent.starts_at_green(AT_GREEN, 0.0)


def test_green_start_stops_when_the_light_or_a_car_says_stop() -> None:
    agent = _agent(go_after=1)
    assert agent.starts_at_green(AT_GREEN, 0.0)
    assert not agent.starts_at_green({**AT_GREEN, "light_stop": 0.9}, 0.5)
    assert agent.starts_at_green(AT_GREEN, 0.0)
    assert not agent.starts_at_green({**AT_GREEN, "lead_gap": 3.0}, 0.5)


def test_go_stop_p_sets_the_go_at_the_line_and_not_on_the_approach() -> None:
    """A head that reads 0.6 at a green line: the default (guard_stop_p, 0.5) holds the
    car there; go_stop_p=0.9 lets the guard go and the green start drive off, while the
    approach and a red reading (1.2) still brake."""
    held, calibrated = _agent(go_after=2), _agent(go_after=2, go_stop_p=0.9)
    green = {**AT_GREEN, "light_stop": 0.6}
    assert held.go_stop_p == 0.5 and calibrated.go_stop_p == 0.9
    assert held.guard_brakes(green, 0.0, at_line=True) == "light"
    assert calibrated.guard_brakes(green, 0.0, at_line=True) is None
    assert calibrated.guard_brakes(green, 0.0) == "light"  # not at the line: guard_stop_p
    assert calibrated.guard_brakes({**green, "light_stop": 1.2}, 0.0, at_line=True) == "light"
    assert not any(held.starts_at_green(green, 0.0) for _ in range(3))
    assert [calibrated.starts_at_green(green, 0.0) for _ in range(2)] == [False, True]
    assert not calibrated.starts_at_green({**green, "light_stop": 1.2}, 0.5)


def test_calibrate_go_splits_the_readings_at_the_fewest_balanced_errors() -> None:
    """The threshold between a green's and a red's readings at the line, each kind's error
    rate weighted equally (a clean split: the midpoint of the nearest two)."""
    threshold = _script("calibrate_go").balanced_threshold
    assert threshold(np.array([0.5, 0.6, 0.7]), np.array([1.1, 1.2, 1.3])) == \
        pytest.approx((0.9, 0.0, 0.0))
    # one red read at 0.55 among many: better to miss it than hold every green
    p, go_err, stop_err = threshold(np.array([0.5, 0.6, 0.7, 0.65]),
                                    np.array([0.55, 1.1, 1.2, 1.3, 1.25, 1.15]))
    assert p == pytest.approx(0.9) and (go_err, stop_err) == (0.0, pytest.approx(1 / 6))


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
    tuned, start = _state(out / training.MODEL), _state(trained.model)
    weights = [k for k in start if "running" not in k and "num_batches" not in k]
    assert all(torch.allclose(tuned[k], start[k], atol=1e-6) for k in weights)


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
    ]
    for i, (extra, message) in enumerate(cases):
        err = one_line_error(capsys, [*base, *extra, f"collect.out={tmp_path / str(i)}",
                                      f"hydra.run.dir=job{i}"])
        assert message in err, (extra, err)


# ------------------------------------------------------------------ run: checkpoint errors


def test_a_trained_checkpoint_drives(sandbox, trained, tmp_path) -> None:
    assert main([*RUN, *CAMERA, f"agent.checkpoint={trained.model}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    record = json.loads((tmp_path / "job" / "record.json").read_text())
    assert record["status"] == "ok" and record["episodes"][0]["slots"] == 5
    version = record["versions"]["plugins"]["agent"]["version"]
    assert version.startswith(f"{tgcp_version}+") and not version.endswith("+none")  # its hash


def test_run_checkpoint_errors_are_one_line(sandbox, capsys, trained, tmp_path) -> None:
    missing = tmp_path / "missing.pt"
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(1).bytes(2048))
    codec = checkpoint.save(tmp_path / "codec.pt", "codec", "jpeg", {}, {}, {})
    default = TgcpConfig()
    meta = {"net": asdict(default.net), "waypoint_stride": 10, "ctrl_stride": 5}
    torch.manual_seed(0)
    mismatch = checkpoint.save(tmp_path / "mismatch.pt", "agent", "tgcp", meta,
                               TgcpNet(SMALL).state_dict(), {})
    no_meta = checkpoint.save(tmp_path / "no_meta.pt", "agent", "tgcp", {},
                              TgcpNet(SMALL).state_dict(), {})
    cases = [
        (missing, f"checkpoint {missing} not found"),
        (garbage, f"checkpoint {garbage} is corrupt or not a torch file"),
        (codec, f"checkpoint {codec} is for codec 'jpeg', not agent 'tgcp'"),
        (mismatch, f"checkpoint {mismatch} does not fit the model"),
        (no_meta, f"checkpoint {no_meta}: bad meta"),
        (trained.model, f"frame 96x256 but checkpoint {trained.model} was trained on 48x96"),
    ]
    for i, (path, message) in enumerate(cases):
        err = one_line_error(capsys, [*RUN, f"agent.checkpoint={path}",
                                      f"hydra.run.dir={tmp_path / f'job{i}'}"])
        assert message in err, err
        if path != mismatch:  # load_weights takes no hint (see checkpoint.load_weights)
            assert "tocd-bench train agent=tgcp" in err  # the way to a right one
        record = json.loads((tmp_path / f"job{i}" / "record.json").read_text())
        assert record["status"] == "failed" and message in record["error"]


def test_fusion_settings_errors_are_one_line(sandbox, capsys, tmp_path) -> None:
    cases = [("agent.lambda_c=0.3", "agent.lambda_c must be in [0.5, 1], got 0.3"),
             ("agent.action_estimate=median", "agent.action_estimate must be mean or mode")]
    for i, (override, message) in enumerate(cases):
        err = one_line_error(capsys, [*RUN, override, f"hydra.run.dir={tmp_path / f'job{i}'}"])
        assert message in err, err


# ------------------------------------------------------------------ agent


def _agent(**kw) -> TgcpAgent:
    agent = TgcpAgent(TgcpConfig(**kw))
    agent._meta = {"waypoint_stride": 10, "ctrl_stride": 5}
    return agent


STRAIGHT = np.array([[2.5, 0.0], [5.0, 0.0], [7.5, 0.0], [10.0, 0.0]])  # 5 m/s


def _curve(sign: float) -> np.ndarray:
    return STRAIGHT + np.array([[0.0, 0.2], [0.0, 0.8], [0.0, 1.8], [0.0, 3.2]]) * sign


@pytest.mark.parametrize(("waypoints", "speed", "expect"), [
    (STRAIGHT, 3.0, "go"),
    (_curve(+1.0), 3.0, "right"),
    (_curve(-1.0), 3.0, "left"),
    (np.zeros((4, 2)), 0.0, "stop"),  # standstill plan
    (np.zeros((4, 2)), 3.0, "stop"),
    (STRAIGHT, 8.0, "stop"),  # faster than brake_ratio (1.1) * 5 m/s
], ids=["straight", "right", "left", "standstill", "standstill-moving", "too-fast"])
def test_trajectory_controller(waypoints, speed, expect) -> None:
    agent = _agent()
    cmd = agent._trajectory_command(waypoints.astype(np.float32), speed)
    assert isinstance(cmd, BranchCommand)
    if expect == "stop":
        assert cmd.brake == 1.0 and cmd.throttle == 0.0 and agent._integral == 0.0
        return
    assert cmd.brake == 0.0 and 0.0 < cmd.throttle <= agent.cfg.max_throttle
    if expect == "go":
        assert cmd.steer == pytest.approx(0.0, abs=1e-9)
    elif expect == "right":
        assert 0.05 < cmd.steer <= 1.0
    else:
        assert -1.0 <= cmd.steer < -0.05


def test_trajectory_controller_tracks_speed() -> None:
    agent = _agent()
    slow = agent._trajectory_command(STRAIGHT, 4.5).throttle  # 0.5 m/s short
    agent._integral = 0.0
    slower = agent._trajectory_command(STRAIGHT, 4.0).throttle  # 1 m/s short
    assert 0.0 < slow < slower
    right = agent._trajectory_command(_curve(1.0), 3.0).steer
    sharper = agent._trajectory_command(_curve(2.0), 3.0).steer
    assert 0.0 < right < sharper  # more lateral offset, more steer


def _obs(rng: np.random.Generator, speed: float, command: int, image=True) -> EdgeObservation:
    m = Measurements(speed=speed, command=command,
                     target_point=rng.normal(0.0, 10.0, 2).astype(np.float32), timestamp=0)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8) if image else None
    return EdgeObservation(now=0, measurements=m, delay=Delay(), image=frame)


def test_act_fuses_the_branches_into_a_valid_action(trained) -> None:
    braked = 0
    for lambda_c in (0.5, 0.7, 1.0):
        agent = TgcpAgent(TgcpConfig(checkpoint=str(trained.model), lambda_c=lambda_c))
        rng = np.random.default_rng(0)
        for i in range(24):
            action = agent.act(_obs(rng, float(rng.uniform(0.0, 8.0)), 1 + i % 4))
            assert isinstance(action, Action)
            assert -1.0 <= action.steer <= 1.0
            assert 0.0 <= action.throttle <= agent.cfg.max_throttle
            assert 0.0 <= action.brake <= 1.0
            out = agent.last_output
            assert out["waypoints"].shape == (SMALL.n_waypoints, 2)
            assert out["turning"] == (abs(out["traj"].steer) > agent.cfg.turning_steer)
            trusted, other = ((out["traj"], out["ctrl"]) if out["turning"]
                              else (out["ctrl"], out["traj"]))
            blend = trusted.blend(other, lambda_c)  # the paper's fusion, then one pedal
            if blend.throttle > blend.brake:
                assert (action.throttle, action.brake) == (min(blend.throttle, 0.75), 0.0)
            else:
                braked += 1
                assert (action.throttle, action.brake) == (0.0, blend.brake)
            if lambda_c == 1.0:  # all weight on the trusted branch
                assert action.steer == pytest.approx(trusted.steer)
                assert action.throttle == pytest.approx(min(trusted.throttle, 0.75))
                assert action.brake == pytest.approx(trusted.brake)
        assert agent.act(_obs(rng, 3.0, 4, image=False)) == Action(brake=1.0)
    # both outcomes of the pedal choice were checked (a tiny model's split between them
    # varies with float rounding, so over all three weights)
    assert 0 < braked < 3 * 24


def test_the_optimised_network_acts_as_the_eager_one(trained) -> None:
    """By default the agent runs its network traced, frozen and optimised, on the current
    control step alone: the waypoints and branch commands of the eager network, and the
    current step of its full forward, to float rounding."""
    fast = TgcpAgent(TgcpConfig(checkpoint=str(trained.model)))
    eager = TgcpAgent(TgcpConfig(checkpoint=str(trained.model), optimize=False))
    rng = np.random.default_rng(3)
    for i in range(8):
        obs = _obs(rng, float(rng.uniform(0.0, 8.0)), 1 + i % 4)
        fast.act(obs)
        eager.act(obs)
        a, b = fast.last_output, eager.last_output
        np.testing.assert_allclose(a["waypoints"], b["waypoints"], atol=1e-4)
        for branch in ("traj", "ctrl"):
            np.testing.assert_allclose(list(asdict(a[branch]).values()),
                                       list(asdict(b[branch]).values()), atol=1e-4)
    assert isinstance(fast._acting, torch.jit.ScriptModule)
    net = eager._net
    x = _obs(rng, 3.0, 2)
    inputs = (torch.from_numpy(x.image).permute(2, 0, 1)[None], torch.tensor([3.0]),
              torch.tensor([2]), torch.from_numpy(x.measurements.target_point)[None])
    with torch.no_grad():
        full, now = net(*inputs), net(*inputs, future=False)
    assert now["alpha"].shape[1] == 1 and full["alpha"].shape[1] == 1 + SMALL.n_future_ctrl
    for key in ("waypoints", "speed"):
        torch.testing.assert_close(full[key], now[key], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(full["alpha"][:, :1], now["alpha"], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(full["beta"][:, :1], now["beta"], rtol=1e-6, atol=1e-6)


def test_blend_weights_and_clips() -> None:
    a, b = BranchCommand(1.0, 1.0, 0.0), BranchCommand(-1.0, 0.0, 1.0)
    assert a.blend(b, 0.75) == Action(steer=0.5, throttle=0.75, brake=0.25)
    assert BranchCommand(3.0, 2.0, -1.0).blend(a, 1.0) == Action(1.0, 1.0, 0.0)


def test_fold_batch_norm_keeps_the_outputs() -> None:
    torch.manual_seed(0)
    net = TgcpNet(SMALL)
    g = torch.Generator().manual_seed(1)

    def inputs(batch: int) -> tuple[torch.Tensor, ...]:
        return (torch.randint(0, 256, (batch, 3, H, W), dtype=torch.uint8, generator=g),
                8.0 * torch.rand(batch, generator=g), torch.randint(1, 5, (batch,), generator=g),
                10.0 * torch.randn(batch, 2, generator=g))

    with torch.no_grad():  # non-trivial BN statistics and affine parameters
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.momentum = 0.5
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
        for _ in range(3):
            net(*inputs(8))
    net.eval()
    reference = copy.deepcopy(net)
    fused = fold_batch_norm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    x = inputs(4)
    with torch.no_grad():
        want, got = reference(*x), fused(*x)
    for key in want:
        assert torch.allclose(want[key], got[key], atol=1e-4, rtol=1e-4), key


# ------------------------------------------------------------------ shipped checkpoint


def test_shipped_checkpoint_loads_with_its_recipe() -> None:
    assert SHIPPED.stat().st_size <= 20 * 1024 * 1024, "shipped checkpoint over 20 MB"
    agent = TgcpAgent(TgcpConfig())
    assert agent.checkpoint_path == SHIPPED
    agent._load()
    cfg = agent._net.cfg
    assert agent.version() != f"{agent.version().split('+')[0]}+none"
    frame = np.zeros((cfg.image_height, cfg.image_width, 3), np.uint8)
    m = Measurements(speed=0.0, command=4, target_point=np.array([10.0, 0.0], np.float32),
                     timestamp=0)
    assert isinstance(agent.act(EdgeObservation(0, m, Delay(), image=frame)), Action)

    beside = SHIPPED.with_suffix(".json")
    assert beside.is_file(), f"no recipe beside {SHIPPED}"
    shipped_recipe = json.loads(beside.read_text())
    assert shipped_recipe["script"] == "scripts/train_tgcp.sh"
    # the last DAgger round's own fact head for the light, a gap head trained on it frozen:
    # the trunk is what the default training config makes (same meta without the heads),
    # both guards on
    assert set(agent._guard) == {"light_stop", "light_distance", "lead_gap"}
    assert agent._green  # on the guards' facts, so on with both guards
    without_gap = TgcpAgent(TgcpConfig(guard_gap=False))
    without_gap._load()
    assert not without_gap._green
    assert shipped_recipe["command"].startswith("python scripts/join_fact_heads.py")
    # the go at the line, calibrated on the checkpoint's own driving of new seeds
    calibration = shipped_recipe["calibration"]
    assert agent.go_stop_p == calibration["go_stop_p"] != TgcpConfig().guard_stop_p
    assert {d["recipe"]["seed"] for d in calibration["data"].values()} == {12, 13}
    assert all(d["collect"]["dagger"]["driver"]["name"] == "tgcp"
               for d in calibration["data"].values())
    heads = shipped_recipe["heads"]
    assert [h["facts"] for h in heads] == [["light_distance", "light_stop"], ["lead_gap"]]
    trunk_head, gap_head = heads
    assert trunk_head["recipe"]["config"]["agent"]["train_head_only"] is False
    assert gap_head["recipe"]["config"]["agent"]["train_head_only"] is True
    assert gap_head["recipe"]["init"]["path"] == trunk_head["checkpoint"]
    scales = checkpoint.load(SHIPPED, "agent", "tgcp")["meta"]["affordance_scales"]
    guarded = TgcpConfig(net=cfg, affordance_scales={**TgcpConfig().affordance_scales, **scales})
    blob = checkpoint.load(SHIPPED, "agent", "tgcp", TgcpTraining(guarded).meta())
    trunk = TgcpTraining(TgcpConfig()).meta()["net"]
    assert all(checkpoint.plain(blob["meta"]["net"][k]) == checkpoint.plain(v)
               for k, v in trunk.items())
    for head, inside in zip(heads, blob["recipe"]["heads"], strict=True):
        assert head["recipe"]["dataset"] == inside["recipe"]["dataset"]
        # the chain: each stage's datasets by hash, and the stage it was fine-tuned from
        stage = head["recipe"]
        while stage is not None:
            assert len(stage["dataset"]["content_hash"]) == 64
            assert stage["git_commit"] and "seed" in stage
            assert stage["command"].startswith("tocd-bench train")
            parts = stage["dataset"].get("parts") or [stage["dataset"]]
            train = [v["content_hash"] for k, v in stage["collect"].items() if k != "val"]
            assert train == [p["content_hash"] for p in parts]
            assert (stage["collect"]["val"]["content_hash"]
                    == stage["val_dataset"]["content_hash"])
            stage = (stage.get("init") or {}).get("recipe")


def test_standstill_thinning_keeps_every_moving_slot_and_a_share_of_standing_ones() -> None:
    n = 4000
    rng = np.random.default_rng(0)
    speed = np.where(np.arange(n) < n // 2, 0.0, 5.0).astype(np.float32)
    waypoints = np.zeros((n, 40, 2), np.float32)
    waypoints[n // 4:, :, 0] = 3.0  # the second quarter stands but is told to go
    keep = TgcpTraining(TgcpConfig(standstill_keep=0.2)).select(
        {"speed": speed, "waypoints": waypoints}, rng)
    staying = np.arange(n) < n // 4
    assert keep[~staying].all()
    assert 0.15 < keep[staying].mean() < 0.25


def test_far_keep_keeps_every_slot_near_a_lead_car_and_a_share_of_the_rest(data) -> None:
    """With agent.far_keep < 1 the selection reads the labeller's lead_gap (agent.near_fact;
    its column from the dataset's fact names) and thins the slots with no car within
    near_gap."""
    assert "affordances" not in TgcpTraining(TgcpConfig()).select_fields
    training_ = TgcpTraining(TgcpConfig(net=SMALL, standstill_keep=1.0, far_keep=0.25,
                                        near_gap=6.0))
    assert "affordances" in training_.select_fields
    ds = Dataset(data.train)
    training_.check(ds)
    n = 4000
    facts = np.full((n, len(ds.affordances)), 50.0, np.float32)
    near = np.arange(n) % 4 == 0
    facts[near, ds.affordances.index("lead_gap")] = 2.0
    waypoints = np.zeros((n, 40, 2), np.float32)
    waypoints[:, :, 0] = 3.0  # all moving: only far_keep thins
    keep = training_.select({"speed": np.full(n, 5.0, np.float32), "waypoints": waypoints,
                             "affordances": facts}, np.random.default_rng(0))
    assert keep[near].all()
    assert 0.2 < keep[~near].mean() < 0.3
    # agent.near_fact picks another distance: a pedestrian's gap instead of the lead car's
    by_ped = TgcpTraining(TgcpConfig(net=SMALL, standstill_keep=1.0, far_keep=0.25,
                                     near_fact="ped_gap"))
    by_ped.check(ds)
    walkers = np.full_like(facts, 50.0)
    walkers[near, ds.affordances.index("ped_gap")] = 2.0
    keep = by_ped.select({"speed": np.full(n, 5.0, np.float32), "waypoints": waypoints,
                          "affordances": walkers}, np.random.default_rng(0))
    assert keep[near].all()
    assert 0.2 < keep[~near].mean() < 0.3
    with pytest.raises(ValueError, match=r"reads the scene fact colour \(agent.near_fact\)"):
        TgcpTraining(TgcpConfig(net=SMALL, far_keep=0.5, near_fact="colour")).check(ds)
    with pytest.raises(ValueError, match="agent.far_keep must be in"):
        TgcpTraining(TgcpConfig(far_keep=0.0))
    with pytest.raises(ValueError, match="far_keep needs the dataset's scene fact names"):
        TgcpTraining(TgcpConfig(net=SMALL, far_keep=0.5)).select(
            {"speed": np.zeros(1, np.float32), "waypoints": waypoints[:1],
             "affordances": facts[:1]}, np.random.default_rng(0))


def test_dataset_streams_only_the_selected_slots(data) -> None:
    ds = Dataset(data.train)
    selection = [np.array([0, 5, 7]), np.array([2])]
    got = [(s["episode"], s["slot"]) for s in ds.samples(selection=selection)]
    assert got == [(0, 0), (0, 5), (0, 7), (1, 2)]
    shuffled = [(s["episode"], s["slot"]) for s in ds.samples(shuffle=True, selection=selection)]
    assert sorted(shuffled) == got


def test_history_frames_are_the_earlier_slots_from_the_episode_start(data) -> None:
    ds = Dataset(data.train)
    frames = {(s["episode"], s["slot"]): s["image"] for s in ds.samples()}
    for s in ds.samples(shuffle=True, seed=3, history=(3, 10)):
        e, t = s["episode"], s["slot"]
        assert s["image_history"].shape == (2, H, W, 3)
        np.testing.assert_array_equal(s["image_history"][0], frames[e, max(t - 3, 0)])
        np.testing.assert_array_equal(s["image_history"][1], frames[e, max(t - 10, 0)])
    batch = next(ds.batches(4, history=(3,)))
    assert batch["image_history"].shape == (4, 1, H, W, 3)
    with pytest.raises(ValueError, match="history offsets must be >= 1"):
        next(ds.samples(history=(0,)))


def test_stacked_frames_train_and_the_agent_stacks_what_it_received(data, tmp_path) -> None:
    """A 2-frame network (stride 3) trains; the agent feeds it the frame received 3 slots
    before (its first frame at the start), in the channel layout training used."""
    out = tmp_path / "out"
    assert main(["train", *NET, "agent.net.frames=2", "agent.net.frame_stride=3", *FAST,
                 f"train.data={data.train}", "train.batch_size=8", "train.max_steps=6",
                 "train.log_every=3", f"train.out={out}", f"hydra.run.dir={tmp_path / 'job'}"
                 ]) == 0
    assert all(np.isfinite(float(r["total"])) for r in _rows(out))
    # eager: the hook sees the network's input (the optimised one runs as a traced graph)
    agent = TgcpAgent(TgcpConfig(checkpoint=str(out / training.MODEL), optimize=False))
    agent.reset(None)
    seen: list[np.ndarray] = []
    agent._net.register_forward_pre_hook(lambda net, args: seen.append(args[0][0].numpy()))
    rng = np.random.default_rng(0)
    received = []
    for _ in range(6):
        obs = _obs(rng, 2.0, 4)
        received.append(obs.image)
        assert isinstance(agent.act(obs), Action)
    assert len(seen) == 6  # the hook saw every slot's input
    for t, image in enumerate(seen):
        expect = np.concatenate([received[t], received[max(t - 3, 0)]], axis=-1)
        np.testing.assert_array_equal(image, expect.transpose(2, 0, 1))
    agent.reset(None)  # a new route: no frames from the last one
    obs = _obs(rng, 2.0, 4)
    agent.act(obs)
    np.testing.assert_array_equal(seen[-1], np.concatenate([obs.image] * 2, -1).transpose(2, 0, 1))

    trainable = TgcpTraining(TgcpConfig(net=replace(SMALL, frames=2, frame_stride=3)))
    assert trainable.history == (3,)
    batch = next(Dataset(data.train).batches(2, history=trainable.history))
    image = trainable.targets(batch)["image"]
    assert image.shape == (2, 6, H, W)
    expect = np.concatenate([batch["image"][1], batch["image_history"][1, 0]], axis=-1)
    np.testing.assert_array_equal(image[1].numpy(), expect.transpose(2, 0, 1))


def test_probe_light_rows_count_the_head_stops_where_the_expert_goes():
    """scripts/probe_light.py's table per distance bin: slots, the expert's stop share, the
    AUCs, and the share of go slots the head stops at (above the guard's guard_stop_p); NaN
    where a bin has no go slot, one class or no slot."""
    probe = _script("probe_light")
    assert probe.STOP_P == TgcpConfig().guard_stop_p == 0.5
    head = np.array([0.9, 0.6, 0.2, 0.4, 0.8, 0.9, 0.7])
    test = {"distance": np.array([1.0, 2.0, 3.0, 4.0, 7.0, 8.0, 15.0]),
            "stop": np.array([True, False, False, False, True, True, False]), "head": head}
    rows = {(lo, hi): rest for lo, hi, *rest in probe.bin_rows(test, -head)}
    assert list(rows) == [(0, 5), (5, 10), (10, 20), (20, 30), (30, 45)]
    assert rows[(0, 5)] == [4, 0.25, 0.0, 1.0, pytest.approx(1 / 3)]
    n, share, probe_auc, head_auc, false_stop = rows[(5, 10)]
    assert (n, share) == (2, 1.0) and np.isnan([probe_auc, head_auc, false_stop]).all()
    assert rows[(10, 20)][0] == 1 and rows[(10, 20)][4] == 1.0
    assert rows[(20, 30)][0] == 0 and np.isnan(rows[(20, 30)][1:]).all()
    no_head = probe.bin_rows({**test, "head": np.empty(0)}, -head)
    assert no_head[0][4] == 0.0 and np.isnan(no_head[0][5:]).all()


def test_conv_kernels_enter_a_checkpoints_meta_only_when_set(tmp_path) -> None:
    assert "kernels" not in TgcpTraining(TgcpConfig()).meta()["net"]  # older checkpoints load
    patchify = TgcpConfig(net=TgcpNetConfig(channels=(48, 64, 96, 128), strides=(4, 2, 2, 1),
                                            kernels=(4, 3, 3, 3)))
    torch.manual_seed(0)
    path = checkpoint.save(tmp_path / "patchify.pt", "agent", "tgcp",
                           TgcpTraining(patchify).meta(), TgcpNet(patchify.net).state_dict(), {})
    agent = TgcpAgent(TgcpConfig(checkpoint=str(path)))
    agent._load()
    assert agent._net.cfg.stage_kernels() == (4, 3, 3, 3)
    with pytest.raises(checkpoint.CheckpointError, match="kernels"):  # train.init's check
        checkpoint.load(path, "agent", "tgcp", TgcpTraining(TgcpConfig()).meta())
