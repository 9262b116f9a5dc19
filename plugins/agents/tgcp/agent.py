"""The TGCP agent: the network on the frame that arrived, TCP's controller, TCP's fusion."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tocd_bench.contract import Action, EdgeObservation, Plugin, Route, register_agent

from .._tcp.agent import TcpAgent
from .._tcp.config import TgcpConfig, TgcpNetConfig
from .._tcp.controller import BranchCommand, TrajectoryController, control_command, fuse

__version__ = "4"

SHIPPED = Path(__file__).resolve().parent / "checkpoints" / "tgcp.pt"
TRAIN_HINT = ("train one with `tocd-bench train agent=tgcp train.data=DATASET`, or set "
              "agent.checkpoint=PATH")


@register_agent("tgcp", config=TgcpConfig)
class TgcpAgent(TcpAgent):
    """Image agent of the paper's TGCP rows (TCP, Wu et al. 2022), learned end to end.

    At every slot it runs :class:`~.network.TgcpNet` on the frame that arrived (raw, or
    decoded by any image codec) and m_t, and fuses two commands (:mod:`.controller`):

    * **trajectory branch**: the decoded waypoints (one every ``waypoint_stride`` slots) go
      to the waypoint controller (pure pursuit for the steer, PI on the speed they imply,
      TCP's brake rules);
    * **control branch**: the mean of the current step's Beta distributions gives steer and
      acceleration (throttle if > 0, brake if < 0).

    TCP's fusion trusts the control branch when turning (the trajectory steer exceeds
    ``turning_steer``) and the trajectory branch otherwise, with weight ``lambda_c``. It is
    not delay-aware (the paper's TGCP row): it acts for the current slot on the frame it
    received, however old. Weights come from ``checkpoint`` (default: the shipped
    ``checkpoints/tgcp.pt``, recipe beside it); the network sizes are the checkpoint's.
    """

    consumes = frozenset({"image"})
    shipped, release = SHIPPED, __version__

    def _load(self) -> None:
        import torch

        from tocd_bench.train import checkpoint

        from .._tcp.network import TgcpNet, acting_net

        strides: dict[str, int] = {}

        def build(meta: dict[str, Any]) -> TgcpNet:
            strides.update(waypoint=int(meta["waypoint_stride"]), ctrl=int(meta["ctrl_stride"]))
            return TgcpNet(TgcpNetConfig(**meta["net"]))

        net = checkpoint.load_model(self.checkpoint_path, "agent", "tgcp", build,
                                    hint=TRAIN_HINT)
        net.affordance_head = None  # an auxiliary training target: nothing drives on it
        if self.cfg.threads is not None:
            torch.set_num_threads(int(self.cfg.threads))
        self._net = fold_batch_norm(net.eval())
        frame = torch.zeros((1, 3, net.cfg.image_height, net.cfg.image_width), dtype=torch.uint8)
        self._acting = acting_net(self._net, frame, optimize=self.cfg.optimize)
        cfg = self.cfg
        self._controller = TrajectoryController(
            self.require_vehicle(), self.tau, strides["waypoint"] * self.tau, cfg.speed,
            cfg.brake_speed, cfg.brake_ratio, cfg.max_throttle)

    def reset(self, route: Route) -> None:
        if self._net is None:
            self._load()
        self._controller.reset()

    def act(self, obs: EdgeObservation) -> Action:
        """One slot: the network on ``obs.image`` ``[H, W, 3]`` uint8 and m_t, then fusion."""
        import torch

        from .._tcp.network import beta_to_action

        if self._net is None:
            self._load()
        image = obs.image
        if image is None:
            return Action(brake=1.0)
        net_cfg = self._net.cfg
        if image.shape != (net_cfg.image_height, net_cfg.image_width, 3):
            raise ValueError(f"frame {image.shape[0]}x{image.shape[1]} but checkpoint "
                             f"{self.checkpoint_path} was trained on {net_cfg.image_height}x"
                             f"{net_cfg.image_width}: {TRAIN_HINT} on frames of this size")
        m = obs.measurements
        with torch.inference_mode():
            waypoints, alpha, beta = self._acting(
                torch.from_numpy(np.array(image)).permute(2, 0, 1)[None],  # a copy: writable
                torch.tensor([m.speed], dtype=torch.float32),
                torch.tensor([int(m.command)], dtype=torch.int64),
                torch.from_numpy(np.asarray(m.target_point, np.float32))[None])
            ctrl = beta_to_action(alpha[0, 0], beta[0, 0], self.cfg.action_estimate).numpy()
        waypoints = waypoints[0].numpy()
        traj = self._controller(waypoints, float(m.speed))
        control = control_command(float(ctrl[0]), float(ctrl[1]))
        turning = self.turning(traj)
        self.last_output = {"waypoints": waypoints, "traj": traj, "ctrl": control,
                            "turning": turning}
        return fuse(traj, control, trust_ctrl=turning, lambda_c=self.cfg.lambda_c,
                    max_throttle=self.cfg.max_throttle)

    def turning(self, traj: BranchCommand) -> bool:
        return abs(traj.steer) > self.cfg.turning_steer

    def trainable(self, peers: dict[str, Plugin]) -> Any:
        from .._tcp.training import TgcpTraining

        return TgcpTraining(self.cfg)


def fold_batch_norm(net: Any) -> Any:
    """Fold every eval-mode ``Conv2d -> BatchNorm2d`` pair of the image encoder into one
    convolution (same outputs to float rounding, one op less per stage at run time)."""
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    layers = list(net.encoder.net)
    for i in range(len(layers) - 1):
        if isinstance(layers[i], nn.Conv2d) and isinstance(layers[i + 1], nn.BatchNorm2d):
            layers[i], layers[i + 1] = fuse_conv_bn_eval(layers[i], layers[i + 1]), nn.Identity()
    net.encoder.net = nn.Sequential(*layers)
    return net
