"""Behaviour cloning of TGCP on a collected expert dataset: labels, sampling, TCP's loss."""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from tocd_bench.contract import Trainable

from .config import TgcpConfig

if TYPE_CHECKING:
    from tocd_bench.data.dataset import Dataset


AUXILIARY = ("affordances", "affordance_source")  # the scene-fact head's net settings


def _meta(cfg: TgcpConfig) -> dict[str, Any]:
    """What a checkpoint's weights mean: the network sizes and the label spacing; the
    auxiliary head's facts and scales only when it has one."""
    net = {k: v for k, v in asdict(cfg.net).items()
           if cfg.net.affordances or k not in AUXILIARY}
    meta: dict[str, Any] = {"net": net, "waypoint_stride": cfg.waypoint_stride,
                            "ctrl_stride": cfg.ctrl_stride}
    if cfg.net.affordances:
        meta["affordance_scales"] = {a: cfg.affordance_scales[a] for a in cfg.net.affordances}
    return meta


class TgcpTraining(Trainable):
    """Behaviour cloning of TgcpNet on an expert dataset (:mod:`tocd_bench.data.dataset`).

    Labels per slot t: waypoints = the expert's planned positions at t + k *
    ``waypoint_stride`` (k = 1..n_waypoints); action = (steer, throttle - brake); future
    actions the expert's at t + k * ``ctrl_stride`` (k = 1..n_future_ctrl), masked past
    the episode's end; speed = the measured speed; with ``net.affordances``, those of the
    labeller's scene facts, each divided by its ``affordance_scales`` entry.
    """

    select_fields = ("speed", "waypoints")

    def __init__(self, cfg: TgcpConfig) -> None:
        self.cfg = cfg
        cfg.net.validate()
        if not 0.0 < cfg.standstill_keep <= 1.0:
            raise ValueError(f"agent.standstill_keep must be in (0, 1], got "
                             f"{cfg.standstill_keep}")
        unscaled = [a for a in cfg.net.affordances if a not in cfg.affordance_scales]
        if unscaled:
            raise ValueError(f"agent.net.affordances names {unscaled} without a scale: add "
                             f"them to agent.affordance_scales (has "
                             f"{sorted(cfg.affordance_scales)})")
        self._affordance_columns: list[int] | None = None  # of the dataset's, set by check

    @staticmethod
    def staying(fields: dict[str, np.ndarray]) -> np.ndarray:
        """``[n]`` bool: the car stands (< 0.2 m/s) and the expert plans to stay (< 0.3 m in
        2 s), from the ``speed`` and ``waypoints`` fields."""
        plan_end = fields["waypoints"][:, -1]
        return (fields["speed"] < 0.2) & (np.hypot(plan_end[:, 0], plan_end[:, 1]) < 0.3)

    def select(self, fields: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """Keep every slot but a ``standstill_keep`` share of the :meth:`staying` ones: ~32 %
        of the expert's slots (red lights, queues), which otherwise teach "standing means
        staying"."""
        staying = self.staying(fields)
        return ~staying | (rng.random(len(staying)) < self.cfg.standstill_keep)

    def model(self) -> Any:
        from .network import TgcpNet

        return TgcpNet(self.cfg.net)

    def meta(self) -> dict[str, Any]:
        return _meta(self.cfg)

    def acting(self, meta: dict[str, Any], state: dict[str, Any]
               ) -> tuple[dict[str, Any], dict[str, Any]]:
        """What an installed checkpoint keeps: the auxiliary scene-fact head is a training
        target that nothing drives on, so its weights, facts and scales are left out."""
        net = {k: v for k, v in meta["net"].items()
               if k not in AUXILIARY}
        acting = {k: v for k, v in meta.items() if k != "affordance_scales"}
        return ({**acting, "net": net},
                {k: v for k, v in state.items() if not k.startswith("affordance_head.")})

    def check(self, dataset: Dataset) -> None:
        net, cfg = self.cfg.net, self.cfg
        want = (net.image_height, net.image_width, 3)
        if tuple(dataset.image_shape) != want:
            raise ValueError(f"dataset {dataset.folder} has {dataset.image_shape[0]}x"
                             f"{dataset.image_shape[1]} frames, agent.net expects "
                             f"{want[0]}x{want[1]}: set agent.net.image_height/image_width")
        plan = dataset.fields["waypoints"].shape[0]
        future = dataset.fields["future_actions"].shape[0]
        if net.n_waypoints * cfg.waypoint_stride > plan:
            raise ValueError(f"dataset {dataset.folder} plans {plan} slots, fewer than "
                             f"n_waypoints * waypoint_stride = "
                             f"{net.n_waypoints * cfg.waypoint_stride}")
        if cfg.dataset_needs()["future_slots"] > future:
            raise ValueError(f"dataset {dataset.folder} records {future} future actions, "
                             f"fewer than n_future_ctrl * ctrl_stride = "
                             f"{cfg.dataset_needs()['future_slots']}")
        if net.affordances:
            missing = [a for a in net.affordances if a not in dataset.affordances]
            if missing:
                raise ValueError(f"dataset {dataset.folder} has no scene facts {missing} (it "
                                 f"has {dataset.affordances or 'none'}): collect it again "
                                 "with the expert labelling, or set agent.net.affordances=[]")
            columns = [dataset.affordances.index(a) for a in net.affordances]
            if self._affordance_columns not in (None, columns):
                raise ValueError(f"dataset {dataset.folder} orders its scene facts "
                                 f"{dataset.affordances}, unlike the training set")
            self._affordance_columns = columns

    def targets(self, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        """Dataset batch -> model inputs and TCP targets (torch tensors)."""
        import torch

        net, cfg = self.cfg.net, self.cfg
        wp_idx = np.arange(1, net.n_waypoints + 1) * cfg.waypoint_stride - 1
        fc_idx = np.arange(1, net.n_future_ctrl + 1) * cfg.ctrl_stride - 1

        def steer_accel(a: np.ndarray) -> np.ndarray:
            return np.stack([a[..., 0], a[..., 1] - a[..., 2]], -1).astype(np.float32)

        targets = {
            "image": torch.from_numpy(batch["image"]).permute(0, 3, 1, 2),  # [B, 3, H, W]
            "speed": torch.from_numpy(batch["speed"].astype(np.float32)),
            "command": torch.from_numpy(batch["command"].astype(np.int64)),
            "target_point": torch.from_numpy(batch["target_point"].astype(np.float32)),
            "waypoints": torch.from_numpy(batch["waypoints"][:, wp_idx]),
            "action": torch.from_numpy(steer_accel(batch["action"])),
            "future_actions": torch.from_numpy(steer_accel(batch["future_actions"][:, fc_idx])),
            "future_mask": torch.from_numpy(batch["future_mask"][:, fc_idx]),
        }
        if net.affordances:
            if self._affordance_columns is None:
                raise ValueError("agent.net.affordances needs the dataset's scene fact names: "
                                 "call check(dataset) first")
            scale = np.array([cfg.affordance_scales[a] for a in net.affordances], np.float32)
            facts = np.minimum(batch["affordances"][:, self._affordance_columns], scale) / scale
            targets["affordances"] = torch.from_numpy(facts.astype(np.float32))
        return targets

    def loss(self, model: Any, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        """TCP's loss (:func:`~.network.tgcp_loss`)."""
        from .network import tgcp_loss

        t = self.targets(batch)
        return tgcp_loss(model(t["image"], t["speed"], t["command"], t["target_point"]), t,
                         self.cfg.loss)
