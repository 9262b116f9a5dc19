"""The shipped checkpoints: each loads and acts by default, within 20 MB, with the recipe
beside it that this repository's own commands reproduce (scripts/recipes/)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures.sandbox import REPO

pytest.importorskip("torch")

from tocd_bench_plugins.agents._tcp.training import TgcpTraining  # noqa: E402
from tocd_bench_plugins.agents.tgcp import TgcpAgent, TgcpConfig  # noqa: E402
from tocd_bench_plugins.agents.tgcp.agent import SHIPPED  # noqa: E402
from tocd_bench_plugins.codecs.jscc_ae import JsccAeCodec, JsccAeConfig  # noqa: E402
from tocd_bench_plugins.codecs.jscc_vae import JsccVaeCodec, JsccVaeConfig  # noqa: E402
from tocd_bench_plugins.worlds.pymunk_town import PymunkTown, PymunkTownConfig  # noqa: E402

from tocd_bench.contract import Action, Delay, EdgeObservation, Measurements, Payload  # noqa: E402
from tocd_bench.train import checkpoint  # noqa: E402

CODECS = {"jscc_ae": (JsccAeCodec, JsccAeConfig), "jscc_vae": (JsccVaeCodec, JsccVaeConfig)}


def test_shipped_tgcp_acts_and_its_recipe_chains_the_training_stages() -> None:
    """The default agent=tgcp loads the shipped file: the default network, no auxiliary head
    (left out at install), and a recipe whose every stage is a ``tocd-bench train`` with its
    datasets by content hash, fine-tuned from the stage before: BC, DAgger 1, DAgger 2."""
    assert SHIPPED.stat().st_size <= 20 * 1024 * 1024, "shipped checkpoint over 20 MB"
    agent = TgcpAgent(TgcpConfig())
    assert agent.checkpoint_path == SHIPPED
    agent.bind_world(PymunkTown(PymunkTownConfig(name="pymunk_town")))
    agent.reset(None)
    assert agent.version() != f"{agent.version().split('+')[0]}+none"
    cfg = agent._net.cfg
    frame = np.zeros((cfg.image_height, cfg.image_width, 3), np.uint8)
    m = Measurements(speed=0.0, command=4, target_point=np.array([10.0, 0.0], np.float32),
                     timestamp=0)
    assert isinstance(agent.act(EdgeObservation(0, m, Delay(), image=frame)), Action)

    blob = checkpoint.load(SHIPPED, "agent", "tgcp", TgcpTraining(TgcpConfig()).meta())
    assert not any(k.startswith("affordance_head.") for k in blob["state_dict"])
    recipe = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert recipe["script"] == "scripts/recipes/train_tgcp.sh"
    assert (REPO / recipe["script"]).is_file()
    assert recipe["dataset"] == blob["recipe"]["dataset"]
    steps, stage = [], recipe
    while stage is not None:
        assert stage["command"].startswith("tocd-bench train agent=tgcp")
        assert len(stage["dataset"]["content_hash"]) == 64
        assert stage["git_commit"] and "seed" in stage
        parts = stage["dataset"].get("parts") or [stage["dataset"]]
        train = [v["content_hash"] for k, v in stage["collect"].items() if k != "val"]
        assert train == [p["content_hash"] for p in parts]
        assert stage["collect"]["val"]["content_hash"] == stage["val_dataset"]["content_hash"]
        steps.append(stage["steps"])
        stage = (stage.get("init") or {}).get("recipe")
    assert steps == [2500, 3800, 7000]  # DAgger 2, DAgger 1, BC


@pytest.mark.parametrize("name", sorted(CODECS))
def test_shipped_jscc_checkpoint_codes_a_camera_frame(name) -> None:
    cls, config = CODECS[name]
    codec = cls(config(name=name))
    path = codec.checkpoint_path
    assert path.is_file(), f"no shipped checkpoint {path}: run scripts/recipes/train_jscc.sh"
    assert path.stat().st_size <= 20 * 1024 * 1024
    assert codec.version().split("+")[1] != "none"
    frame = np.random.default_rng(0).integers(0, 256, (96, 256, 3), dtype=np.uint8)
    z = codec.encode(frame).symbols
    assert z.shape == (1024,)
    np.testing.assert_allclose((np.abs(z) ** 2).mean(), 1.0, rtol=1e-5)
    assert codec.decode(Payload(symbols=z), None).image.shape == frame.shape

    recipe = json.loads(path.with_suffix(".json").read_text())
    assert recipe["script"] == "scripts/recipes/train_jscc.sh"
    assert (REPO / recipe["script"]).is_file()
    assert recipe["command"].startswith(f"tocd-bench train codec={name}")
    assert recipe["collect"]["train"]["content_hash"] == recipe["dataset"]["content_hash"]
    assert checkpoint.load(path, "codec", name)["recipe"]["dataset"] == recipe["dataset"]
