"""Joint training of JSCC-VIB and DTCP: the loss falls, both checkpoints install, and the
pair they make drives; a wrong pairing for training is one line."""

from __future__ import annotations

import json

import pytest
from fixtures.sandbox import REPO
from fixtures.tiny import CAMERA, COLLECT, FAST, H, W, curve_rows
from tocd_bench_plugins.codecs._jscc_net import index_bits

from tocd_bench.cli import main
from tocd_bench.data.dataset import Dataset
from tocd_bench.train import checkpoint

# the tiny world's 48 x 96 frames: the JSCC grid is 3 x 6, so TGCP's heads need 4 stages
PAIR = ["agent=dtcp", "codec=jscc_vib", "channel=awgn", f"codec.image_height={H}",
        f"codec.image_width={W}", "codec.channels=[4,8,8,8]", "codec.l_z=64",
        "codec.train_selected=[24,64]",
        f"agent.net.image_height={H}", f"agent.net.image_width={W}",
        "agent.net.channels=[8,16,16,16]", "agent.net.strides=[2,2,2,2]",
        "agent.net.measurement_dim=16", "agent.net.feature_dim=32", "agent.net.head_dim=16"]


def test_a_short_joint_training_lowers_the_loss_and_the_pair_drives(sandbox, data,
                                                                     tmp_path) -> None:
    out, agent_pt, codec_pt = tmp_path / "out", tmp_path / "dtcp.pt", tmp_path / "vib.pt"
    assert main(["train", *PAIR, *FAST, f"train.data={data.train}",
                 f"train.val_data={data.val}", "train.batch_size=8", "train.max_steps=60",
                 "train.epochs=4", "train.lr=3e-3", "train.warmup_steps=5",
                 "train.log_every=5", "train.val_every=30", f"train.out={out}",
                 f"train.install={agent_pt}", f"+train.install_companions.codec={codec_pt}",
                 f"hydra.run.dir={tmp_path / 'job'}"]) == 0
    rows = [r for r in curve_rows(out) if r["split"] == "train"]
    first, last = float(rows[0]["total"]), float(rows[-1]["total"])
    assert last < first, (first, last)
    assert "kl" in rows[-1]
    assert checkpoint.load(codec_pt, "codec", "jscc_vib")["meta"]["l_z"] == 64
    assert checkpoint.load(agent_pt, "agent", "dtcp")["meta"]["latent_grid"] == [3, 6]
    run = ["run", "agent=dtcp", "codec=jscc_vib", "channel=awgn", *CAMERA,
           f"agent.checkpoint={agent_pt}", f"codec.checkpoint={codec_pt}", "codec.l_z=64",
           "codec.selected=24", "delay.uplink=3", "eval.towns=[test_town05]",
           "eval.routes=[0]", "eval.weathers=[ClearNoon]", "eval.repetitions=1",
           "loop.max_slots=8", "progress=false", f"hydra.run.dir={tmp_path / 'drive'}"]
    assert main(run) == 0
    record = json.loads((tmp_path / "drive" / "record.json").read_text())
    assert record["status"] == "ok" and record["episodes"][0]["slots"] == 8
    link = record["episodes"][0]["link"]
    assert link["channel_uses_per_frame"] == 24  # the l strongest of 64 are sent
    assert link["side_bits_per_frame"] == index_bits(64, 24)  # reported, not sent
    # link level: what it can say of a latent (no image: no PSNR)
    assert main(["link", "codec=jscc_vib", "channel=awgn", *CAMERA, "codec.l_z=64",
                 "codec.selected=24", f"codec.checkpoint={codec_pt}", "frames.per_weather=2",
                 "frames.towns=[test_town05]", "frames.weathers=[ClearNoon]", "frames.every=5",
                 "progress=false", f"hydra.run.dir={tmp_path / 'link'}"]) == 0
    (row,) = json.loads((tmp_path / "link" / "record.json").read_text())["episodes"]
    assert row["psnr"] is None and row["ratio"] == 24 / (H * W * 3)
    assert row["side_bits_per_frame"] == index_bits(64, 24) and row["frame_failure_rate"] == 0
    # DAgger: the pair drives every window over its link while the expert labels
    assert main(["collect", *COLLECT, "collect.episodes=1", "collect.max_slots=12",
                 "collect.perturb.episode_prob=0", "collect.dagger.beta=0",
                 f"collect.dagger.driver={{name:dtcp,checkpoint:'{agent_pt}'}}",
                 f"collect.dagger.codec={{name:jscc_vib,checkpoint:'{codec_pt}',l_z:64,"
                 f"selected:24}}", "collect.dagger.channel={name:awgn,snr_db:10}",
                 f"collect.out={tmp_path / 'dagger'}",
                 f"hydra.run.dir={tmp_path / 'dagger-job'}"]) == 0
    shard = Dataset(tmp_path / "dagger").load_shard(0)
    assert shard["perturbed"].all() and len(shard["speed"]) == 12  # the pair's commands
    # it drove from latents: without one DTCP holds the brake (steer 0, throttle 0, brake 1)
    assert not (shard["executed"] == (0.0, 0.0, 1.0)).all()
    plugins = json.loads((tmp_path / "dagger" / "manifest.json").read_text())["recipe"][
        "versions"]["plugins"]
    assert (plugins["driver"]["name"], plugins["driver_codec"]["name"],
            plugins["driver_channel"]["name"]) == ("dtcp", "jscc_vib", "awgn")


def test_dtcp_trains_only_with_its_codec_over_a_noisy_channel(sandbox, capsys, data,
                                                              tmp_path) -> None:
    from conftest import one_line_error

    base = ["train", *FAST, f"train.data={data.train}", "train.max_steps=1"]
    err = one_line_error(capsys, [*base, *[a for a in PAIR if not a.startswith("codec")],
                                  "codec=jscc_ae", "train.target=agent",
                                  f"hydra.run.dir={tmp_path / 'a'}"])
    assert ("agent dtcp trains jointly with a codec that delivers a latent and trains with "
            "its agent: add codec=jscc_vib (not 'jscc_ae')") in err
    err = one_line_error(capsys, [*base, *[a for a in PAIR if a != "channel=awgn"],
                                  "channel=ideal", f"hydra.run.dir={tmp_path / 'b'}"])
    assert "codec jscc_vib trains over a noisy channel with an snr_db, not 'ideal'" in err
    shipped_ae = REPO / "plugins/codecs/checkpoints/jscc_ae.pt"  # 96x256 sizes, not PAIR's
    err = one_line_error(capsys, [*base, *PAIR, f"codec.init={shipped_ae}",
                                  f"hydra.run.dir={tmp_path / 'c'}"])
    assert f"codec.init={shipped_ae} does not fit" in err


def test_the_loss_adds_beta_times_the_vibs_kl(data) -> None:
    import torch
    from tocd_bench_plugins.agents._tcp.config import TgcpNetConfig
    from tocd_bench_plugins.agents.dtcp.config import DtcpConfig
    from tocd_bench_plugins.agents.dtcp.training import DtcpTraining
    from tocd_bench_plugins.channels.awgn import AwgnChannel, AwgnConfig
    from tocd_bench_plugins.codecs.jscc_vib import JsccVibCodec, JsccVibConfig

    from tocd_bench.data.dataset import Dataset

    net = TgcpNetConfig(image_height=H, image_width=W, channels=(8, 16, 16, 16),
                        strides=(2, 2, 2, 2), measurement_dim=16, feature_dim=32, head_dim=16)
    batch = next(Dataset(data.train).batches(4))
    totals = {}
    for beta in (0.0, 1.0):
        codec = JsccVibCodec(JsccVibConfig(name="jscc_vib", image_height=H, image_width=W,
                                           channels=[4, 8, 8, 8], l_z=64, beta=beta))
        training = DtcpTraining(DtcpConfig(name="dtcp", net=net), codec.latent_training(
            {"channel": AwgnChannel(AwgnConfig(name="awgn"))}))
        torch.manual_seed(0)
        model = training.model()
        torch.manual_seed(1)
        totals[beta] = training.loss(model, batch)
    assert float(totals[0.0]["kl"].detach()) > 0
    assert float((totals[1.0]["total"] - totals[0.0]["total"]).detach()) == pytest.approx(
        float(totals[0.0]["kl"]), rel=1e-4)


def test_a_wrong_checkpoint_is_one_line(sandbox, capsys, tmp_path) -> None:
    from conftest import one_line_error

    tgcp = "plugins/agents/tgcp/checkpoints/tgcp.pt"
    err = one_line_error(capsys, ["run", "+preset=dtcp1", f"agent.checkpoint={REPO / tgcp}",
                                  "eval.towns=[test_town05]", "eval.routes=[0]",
                                  "eval.weathers=[ClearNoon]", "eval.repetitions=1",
                                  "loop.max_slots=2", "progress=false",
                                  f"hydra.run.dir={tmp_path}"])
    assert "tgcp" in err and "dtcp" in err, err
