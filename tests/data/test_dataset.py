"""`tocd-bench collect` and the dataset format: counts, streaming, labels, hashes, errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from tocd_bench.cli import collect as collect_command
from tocd_bench.data.dataset import MANIFEST, Dataset, DatasetError, future_actions

# 2 episodes x 60 slots; perturbation forced so that every episode has windows
TINY = ["collect.episodes=2", "collect.max_slots=60", "collect.future_slots=25",
        "collect.perturb.episode_prob=1.0", "collect.perturb.rate=4.0",
        "collect.perturb.warmup=5", "progress=false"]


def _collect(args: list[str]) -> None:
    app = typer.Typer()
    collect_command.register(app)
    app.command("other")(lambda: None)  # two commands: typer keeps the command name
    result = CliRunner().invoke(app, ["collect", *args])
    if result.exception is not None:
        raise result.exception


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    _collect([*TINY, f"hydra.run.dir={out}"])
    return out


def test_manifest_counts_match_the_shards(tiny) -> None:
    m = json.loads((tiny / MANIFEST).read_text())
    assert m["counts"]["episodes"] == len(m["shards"]) == 2
    assert m["counts"]["slots"] == sum(s["slots"] for s in m["shards"]) == 120
    assert sum(v["slots"] for v in m["counts"]["per_town"].values()) == 120
    assert sum(v["slots"] for v in m["counts"]["per_weather"].values()) == 120
    assert set(m["counts"]["per_town"]) == {"train_town01", "train_town02"}
    for s in m["shards"]:
        with np.load(tiny / s["file"]) as z:
            assert len(z["png_offsets"]) - 1 == len(z["action"]) == s["slots"]
            assert int(z["perturbed"].sum()) == s["perturbed_slots"]
    record = json.loads((tiny / "record.json").read_text())
    assert record["kind"] == "collect" and record["status"] == "ok"
    assert record["dataset"]["content_hash"] == m["content_hash"]
    assert m["recipe"]["seed"] == 0 and m["config"]["collect"]["episodes"] == 2


def test_samples_stream_with_shapes_and_dtypes(tiny) -> None:
    from tocd_bench_plugins.agents.expert import AFFORDANCES

    ds = Dataset(tiny)
    first = next(ds.samples())
    assert first["image"].shape == (*ds.image_shape[:2], 3) and first["image"].dtype == np.uint8
    expected = {"speed": ((), np.float32), "command": ((), np.int8),
                "target_point": ((2,), np.float32), "timestamp": ((), np.int32),
                "action": ((3,), np.float32), "executed": ((3,), np.float32),
                "perturbed": ((), np.bool_), "target_speed": ((), np.float32),
                "waypoints": ((40, 2), np.float32), "plan_speeds": ((40,), np.float32),
                "future_actions": ((25, 3), np.float32), "future_mask": ((25,), np.bool_),
                "affordances": ((len(AFFORDANCES),), np.float32)}
    for key, (shape, dtype) in expected.items():
        assert np.shape(first[key]) == shape and np.asarray(first[key]).dtype == dtype, key
    assert first["town"] == "train_town01" and first["episode"] == 0 and first["slot"] == 0
    batches = list(ds.batches(32, shuffle=True, seed=1))
    assert [len(b["action"]) for b in batches] == [32, 32, 32, 24]
    assert batches[0]["image"].shape == (32, *ds.image_shape)
    seen = sorted((int(e), int(s)) for b in batches
                  for e, s in zip(b["episode"], b["slot"], strict=True))
    assert seen == sorted((e, s) for e in range(2) for s in range(60))  # each slot once


def test_the_expert_scene_facts_are_recorded_with_their_names(tiny) -> None:
    from tocd_bench_plugins.agents.expert import AFFORDANCES, ExpertConfig

    ds = Dataset(tiny)
    assert ds.affordances == list(AFFORDANCES)
    horizon = ExpertConfig(name="expert").horizon
    facts = ds.read_facts(["speed"], AFFORDANCES)
    shards = [ds.load_shard(i) for i in range(len(ds.shards))]
    np.testing.assert_array_equal(np.stack([facts[k] for k in AFFORDANCES], 1),
                                  np.concatenate([s["affordances"] for s in shards]))
    assert len(facts["speed"]) == len(ds)
    first = ds.read_facts(["speed"], ["light_stop"], every=len(ds.shards))
    np.testing.assert_array_equal(first["light_stop"], shards[0]["affordances"][:, 1])
    assert set(np.unique(facts["light_stop"])) <= {0.0, 1.0}
    assert facts["light_distance"].min() >= -1.0 and facts["light_distance"].max() <= horizon
    assert facts["lead_gap"].max() <= horizon and facts["lead_speed"].min() >= 0.0
    # no light ahead means nothing to stop for
    assert not facts["light_stop"][facts["light_distance"] == horizon].any()


def test_a_set_without_scene_facts_mixes_with_one_that_has_them(tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import DatasetWriter, open_datasets

    ds = Dataset(tiny)
    old = DatasetWriter(tmp_path / "old", ds.image_shape, 40, 25)  # as collected before
    sample = next(ds.samples())
    arrays = {k: np.asarray(sample[k])[None] for k in ds.fields
              if k not in ("future_actions", "future_mask", "affordances")}
    old.add_episode({"town": "t", "route": 0, "weather": "w", "episode": 0}, arrays,
                    [sample["image"]])
    old.finish({}, {})
    assert Dataset(tmp_path / "old").affordances == []
    with pytest.raises(DatasetError, match=r"has no scene facts \['light_stop'\]: collect"):
        Dataset(tmp_path / "old").read_facts(["speed"], ["light_stop"])
    both = open_datasets([tiny, tmp_path / "old"])
    assert both.affordances == [] and "affordances" not in both.fields
    assert len(list(both.samples())) == len(ds) + 1
    assert "affordances" not in next(both.batches(4))
    assert open_datasets([tiny, tiny]).affordances == ds.affordances


def test_an_empty_episode_is_refused_and_writes_no_shard(tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import DatasetWriter

    ds = Dataset(tiny)
    writer = DatasetWriter(tmp_path / "w", ds.image_shape, 40, 25, affordances=ds.affordances)
    sample = next(ds.samples())
    arrays = {k: np.asarray(sample[k])[None][:0] for k in ds.fields
              if k not in ("future_actions", "future_mask")}
    with pytest.raises(ValueError, match="an episode needs at least one slot"):
        writer.add_episode({"town": "t", "route": 0, "weather": "w", "episode": 0}, arrays, [])
    assert writer.shards == [] and not list((tmp_path / "w").glob("*.npz"))


def test_sets_with_different_scene_facts_mix_with_the_ones_they_share(tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import DatasetWriter, open_datasets

    ds = Dataset(tiny)
    first, third = ds.affordances[0], ds.affordances[2]
    # an older set that records two of the facts, in another order
    old = DatasetWriter(tmp_path / "old", ds.image_shape, 40, 25, affordances=[third, first])
    sample = next(ds.samples())
    arrays = {k: np.asarray(sample[k])[None] for k in ds.fields if k != "affordances"}
    stored = np.array([[7.0, 3.0]], dtype=np.float32)  # third = 7, first = 3
    old.add_episode({"town": "t", "route": 0, "weather": "w", "episode": 0},
                    {**arrays, "affordances": stored}, [sample["image"]])
    old.finish({}, {})
    both = open_datasets([tiny, tmp_path / "old"])
    assert both.affordances == [first, third]
    assert both.fields["affordances"].shape == (2,)
    own = [ds.load_shard(i)["affordances"][:, [0, 2]] for i in range(len(ds.paths))]
    read = [both.load_shard(i)["affordances"] for i in range(len(both.paths))]
    np.testing.assert_array_equal(np.concatenate(read[:-1]), np.concatenate(own))
    np.testing.assert_array_equal(read[-1], [[3.0, 7.0]])
    np.testing.assert_array_equal(both.read_fields(len(both.paths) - 1, ["affordances"])
                                  ["affordances"], [[3.0, 7.0]])
    facts = both.read_facts(["speed"], [third])
    assert facts[third][-1] == 7.0 and len(facts[third]) == len(ds) + 1
    assert next(both.batches(4))["affordances"].shape == (4, 2)


def test_future_actions_are_the_labels_shifted_with_an_end_mask(tiny) -> None:
    shard = Dataset(tiny).load_shard(0)
    a, fut, mask = shard["action"], shard["future_actions"], shard["future_mask"]
    n, k = len(a), fut.shape[1]
    for t in (0, 17, n - 10, n - 1):
        for j in range(k):
            if t + 1 + j < n:
                assert mask[t, j] and np.array_equal(fut[t, j], a[t + 1 + j])
            else:
                assert not mask[t, j] and not fut[t, j].any()
    f, m = future_actions(np.arange(6, dtype=np.float32).reshape(2, 3), 3)
    assert m.tolist() == [[True, False, False], [False, False, False]]


def test_perturbation_flags_and_labels(tiny) -> None:
    shard = Dataset(tiny).load_shard(0)
    noisy = shard["perturbed"]
    assert 0 < noisy.sum() < len(noisy)
    label, executed = shard["action"], shard["executed"]
    assert np.array_equal(label[~noisy], executed[~noisy])
    # brake windows: the expert's steer, full brake; steering windows: the expert's
    # throttle and brake, its steer plus the window's offset (>= 0.2 unless clipped)
    braking = noisy & (executed[:, 2] == 1.0) & (executed[:, 0] == label[:, 0])
    steering = noisy & ~braking
    assert np.array_equal(executed[braking, 1], np.zeros(braking.sum()))
    free = steering & (np.abs(executed[:, 0]) < 1.0)
    assert free.any() and (np.abs(executed[free, 0] - label[free, 0]) >= 0.2 - 1e-6).all()
    assert np.array_equal(label[steering, 1:], executed[steering, 1:])


def test_brake_windows_leave_the_car_standing_where_the_expert_would_go(tmp_path) -> None:
    _collect([*TINY, "collect.episodes=1", "collect.max_slots=120",
              "collect.perturb.brake_share=1.0", "collect.perturb.brake_duration=[40,40]",
              f"collect.out={tmp_path / 'brake'}", f"hydra.run.dir={tmp_path / 'job'}"])
    shard = Dataset(tmp_path / "brake").load_shard(0)
    noisy = shard["perturbed"]
    assert noisy.any() and (shard["executed"][noisy, 2] == 1.0).all()
    standing_go = noisy & (shard["speed"] < 0.2) & (shard["action"][:, 1] > 0.5)
    assert standing_go.sum() >= 5


def test_same_config_and_seed_same_hash(tiny, tmp_path) -> None:
    _collect([*TINY, f"collect.out={tmp_path / 'again'}", f"hydra.run.dir={tmp_path / 'job'}"])
    assert Dataset(tmp_path / "again").content_hash == Dataset(tiny).content_hash


def test_a_slot_stride_keeps_every_kth_slot_with_labels_from_the_whole_episode(
        tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import open_datasets, reencode

    _collect([*TINY, "collect.slot_stride=3", f"collect.out={tmp_path / 'thin'}",
              f"hydra.run.dir={tmp_path / 'job'}"])
    full, thin = Dataset(tiny), Dataset(tmp_path / "thin")
    assert thin.manifest["slot_stride"] == 3 and full.manifest["slot_stride"] == 1
    assert len(thin) == 2 * 20 and [s["slots"] for s in thin.shards] == [20, 20]
    every_third = [s for s in full.samples() if s["slot"] % 3 == 0]
    got = list(thin.samples())
    assert len(got) == len(every_third)
    for a, b in zip(every_third, got, strict=True):
        # the future actions are the next slots', not the next rows'
        assert all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a), a["slot"]
    mixed = open_datasets([tiny, tmp_path / "thin"])
    assert "slot_stride" not in mixed.manifest and len(list(mixed.samples())) == 120 + 40
    with pytest.raises(ValueError, match="mixes slot strides"):
        reencode(mixed, tmp_path / "mixed", "raw")
    reencode(thin, tmp_path / "raw", "raw")
    back = reencode(tmp_path / "raw", tmp_path / "png", "png")
    assert back["content_hash"] == thin.content_hash and back["slot_stride"] == 3
    with pytest.raises(Exception, match="collect.slot_stride must be >= 1"):
        _collect([*TINY, "collect.slot_stride=0", f"collect.out={tmp_path / 'c'}",
                  f"hydra.run.dir={tmp_path / 'job2'}"])


def test_corrupt_or_missing_shard_gives_one_line(tiny, tmp_path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(tiny, bad)
    shard = bad / "shard-00001.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError) as err:
        Dataset(bad)
    assert "shard-00001.npz" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(DatasetError, match="shard-00000.npz.*missing"):
        (bad / "shard-00000.npz").unlink()
        Dataset(bad)
    (bad / MANIFEST).unlink()
    with pytest.raises(DatasetError, match="manifest.json is missing"):
        Dataset(bad)


def test_raw_frames_stream_the_same_samples_and_mix_with_png(tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import open_datasets, reencode

    png = Dataset(tiny)
    m = reencode(tiny, tmp_path / "raw", "raw")
    raw = Dataset(tmp_path / "raw")
    assert raw.image_encoding == "raw" and m["image"]["encoding"] == "raw"
    assert m["recipe"]["reencoded_from"] == png.content_hash != raw.content_hash
    assert m["counts"]["image_bytes"] == len(png) * int(np.prod(png.image_shape))
    with np.load(tmp_path / "raw" / "shard-00000.npz") as z:
        assert "png" not in z.files and z["frames"].shape == (60, *png.image_shape)
    for a, b in zip(png.samples(), raw.samples(), strict=True):
        assert a.keys() == b.keys()
        assert all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)
    both = open_datasets([tmp_path / "raw", tiny])
    images = [s["image"] for s in both.samples()]
    assert len(images) == 2 * len(png)
    assert np.array_equal(images[0], images[len(png)])  # the same first frame, read both ways
    back = reencode(tmp_path / "raw", tmp_path / "back", "png")
    assert back["content_hash"] == png.content_hash  # PNG again: the collected bytes
    part = reencode(png, tmp_path / "part", "png", shards=[1])
    assert part["recipe"]["reencoded_shards"] == [1]
    assert [s["sha256"] for s in part["shards"]] == [png.shards[1]["sha256"]]  # shard 1 alone


def test_bad_raw_frames_and_encodings_give_one_line(tiny, tmp_path) -> None:
    from tocd_bench.data.dataset import DatasetWriter, reencode

    reencode(tiny, tmp_path / "raw", "raw")
    manifest = json.loads((tmp_path / "raw" / MANIFEST).read_text())
    manifest["image"]["shape"] = [8, 8, 3]  # frames no longer match
    (tmp_path / "raw" / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"shard-00000.npz: frames do not match"):
        Dataset(tmp_path / "raw").load_shard(0)
    manifest["image"]["encoding"] = "webp"
    (tmp_path / "raw" / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="image encoding 'webp' is not one of png, raw"):
        Dataset(tmp_path / "raw")
    with pytest.raises(ValueError, match="image encoding 'webp'"):
        DatasetWriter(tmp_path / "w", (8, 8, 3), 40, 25, image_encoding="webp")
    with pytest.raises(Exception, match="collect.image_encoding must be one of png, raw"):
        _collect([*TINY, "collect.image_encoding=webp", f"collect.out={tmp_path / 'c'}",
                  f"hydra.run.dir={tmp_path / 'job'}"])


def test_refuses_to_write_over_a_dataset(tiny, tmp_path) -> None:
    with pytest.raises(Exception, match="already holds a dataset"):
        _collect([*TINY, "collect.episodes=1", f"collect.out={tiny}",
                  f"hydra.run.dir={tmp_path}"])


def test_episode_plan_spreads_towns_weathers_and_routes() -> None:
    from omegaconf import OmegaConf

    from tocd_bench.config.schema import CollectConfig
    from tocd_bench.contract import registry
    from tocd_bench.data.collect import episode_plan

    registry.discover([])
    world = registry.create("world", OmegaConf.create({"name": "pymunk_town"}))
    plan = episode_plan(world, CollectConfig(episodes=16))
    assert {(e["town"], e["weather"]) for e in plan} == {
        (t, w) for t in world.towns("train") for w in world.weathers()}
    assert {e["weather"] for e in plan[:4]} == set(world.weathers())
    assert all(0 <= e["route"] < 1000 for e in plan) and len({e["route"] for e in plan}) > 8
    assert plan == episode_plan(world, CollectConfig(episodes=16))
    with pytest.raises(ValueError, match=r"holds route 1000, which train_town01 lacks"):
        episode_plan(world, CollectConfig(routes=[990, 1001]))
