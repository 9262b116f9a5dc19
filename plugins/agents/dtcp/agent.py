"""The DTCP agent: TGCP's branches on the JSCC-VIB latent, commands predicted for the delay."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np

from tocd_bench.contract import (
    Action,
    Codec,
    EdgeObservation,
    Plugin,
    Route,
    register_agent,
)

from .._tcp.agent import TcpAgent
from .._tcp.controller import BranchCommand, TrajectoryController, control_command
from .config import DtcpConfig
from .rules import PredictionRule, combine

__version__ = "1"

SHIPPED = Path(__file__).resolve().parent / "checkpoints" / "dtcp.pt"
TRAIN_HINT = ("train it with its codec: `tocd-bench train agent=dtcp codec=jscc_vib "
              "channel=ofdm train.data=DATASET`, or set agent.checkpoint=PATH")


def pose_along(waypoints: np.ndarray, stride: int, k: float) -> tuple[np.ndarray, float]:
    """Position ``[2]`` [m] and heading [rad] (ego frame at capture) of the planned path
    ``k`` slots after capture: the path runs through the origin and ``waypoints``
    ``[n, 2]``, one every ``stride`` slots, linearly between them."""
    path = np.vstack([np.zeros((1, 2)), waypoints])
    times = np.arange(len(path)) * stride
    def at(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, path[:, 0]), np.interp(t, times, path[:, 1])])
    ahead = at(k + 1.0) - at(max(k - 1.0, 0.0))
    heading = math.atan2(ahead[1], ahead[0]) if float(ahead @ ahead) > 1e-8 else 0.0
    return at(k), heading


def seen_from(waypoints: np.ndarray, stride: int, k: int) -> np.ndarray:
    """The path's points ``stride`` and ``2 stride`` slots after step ``k``, in the ego frame
    the car will have at step k (what the waypoint controller aims at there)."""
    origin, heading = pose_along(waypoints, stride, k)
    c, s = math.cos(heading), math.sin(heading)
    ahead = np.stack([pose_along(waypoints, stride, k + j * stride)[0] for j in (1, 2)])
    d = ahead - origin
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], 1)


@register_agent("dtcp", config=DtcpConfig)
class DtcpAgent(TcpAgent):
    """The paper's DTCP: drives from the JSCC-VIB latent and m_t, a command for the delay.

    Each slot it runs :class:`~.network.DtcpNet` on the latent that arrived and its m_t
    (captured ``now - timestamp`` slots ago) and reads both branches' commands for every
    step after the capture: the trajectory branch's from the waypoint controller on the
    planned path as the car will see it then, the control branch's from its Beta heads
    (steps every ``ctrl_stride`` slots, linearly between them). The command it sends is
    the step the rule (:mod:`.rules`) picks for the end-to-end delay it faces, delta =
    (now - timestamp) + delay.agent + delay.downlink + delay.control.
    """

    consumes = frozenset({"latent"})
    shipped, release = SHIPPED, __version__

    def __init__(self, cfg: DtcpConfig) -> None:
        super().__init__(cfg)
        cfg.validate_rule()
        self.rule = PredictionRule(float(cfg.delta_t), bool(cfg.predict_straight))
        self._strides: dict[str, int] = {}

    def _load(self) -> None:
        import torch

        from tocd_bench.train import checkpoint

        from .._tcp.config import TgcpNetConfig
        from .._tcp.network import acting_net
        from .network import DtcpNet

        def build(meta: dict[str, Any]) -> DtcpNet:
            self._strides.update(waypoint=int(meta["waypoint_stride"]),
                                 ctrl=int(meta["ctrl_stride"]))
            return DtcpNet(TgcpNetConfig(**meta["net"]), int(meta["latent_channels"]),
                           tuple(meta["latent_grid"]))

        net = checkpoint.load_model(self.checkpoint_path, "agent", "dtcp", build,
                                    hint=TRAIN_HINT)
        if self.cfg.threads is not None:
            torch.set_num_threads(int(self.cfg.threads))
        self._net = net.eval()
        latent = torch.zeros(1, net.latent_channels, *net.cfg.feature_size())
        self._acting = acting_net(self._net, latent, future=True, optimize=self.cfg.optimize)
        cfg = self.cfg
        self._controller = TrajectoryController(
            self.require_vehicle(), self.tau, self._strides["waypoint"] * self.tau, cfg.speed,
            cfg.brake_speed, cfg.brake_ratio, cfg.max_throttle)

    def reset(self, route: Route) -> None:
        if self._net is None:
            self._load()
        assert self._controller is not None
        self._controller.reset()

    def longest_horizon(self) -> int:
        """The longest step the network predicts commands for [slots after capture]."""
        return self._net.cfg.n_future_ctrl * self._strides["ctrl"]

    def act(self, obs: EdgeObservation) -> Action:
        """One slot: the network on ``obs.latent`` and m_t, the command for the delay."""
        import torch

        from .._tcp.network import beta_to_action

        if self._net is None:
            self._load()
        if obs.latent is None:
            return Action(brake=1.0)
        m, d = obs.measurements, obs.delay
        delta = (obs.now - int(m.timestamp)) + d.agent + d.downlink + d.control
        with torch.inference_mode():
            waypoints, alpha, beta = self._acting(
                torch.from_numpy(np.asarray(obs.latent, np.float32))[None],
                torch.tensor([m.speed], dtype=torch.float32),
                torch.tensor([int(m.command)], dtype=torch.int64),
                torch.from_numpy(np.asarray(m.target_point, np.float32))[None])
            ctrl = beta_to_action(alpha[0], beta[0], self.cfg.action_estimate).numpy()
        waypoints = waypoints[0].numpy()  # ctrl: [steps, 2]
        stride_w, stride_c = self._strides["waypoint"], self._strides["ctrl"]
        controller = self._controller
        assert controller is not None
        now_traj = controller(waypoints, float(m.speed))

        def traj_at(k: int) -> BranchCommand:
            if k == 0:
                return now_traj
            ahead = seen_from(waypoints, stride_w, k)
            speed = float(np.linalg.norm(pose_along(waypoints, stride_w, k + 1)[0]
                                         - pose_along(waypoints, stride_w, k)[0])) / self.tau
            return copy.deepcopy(controller)(ahead, speed)  # a look ahead: PI state kept

        def ctrl_at(k: int) -> BranchCommand:
            steps = np.arange(len(ctrl)) * stride_c
            return control_command(float(np.interp(k, steps, ctrl[:, 0])),
                                   float(np.interp(k, steps, ctrl[:, 1])))

        turning = abs(now_traj.steer) > self.cfg.turning_steer
        action = combine(traj_at, ctrl_at, turning, delta, self.rule, self.cfg.lambda_c,
                         self.longest_horizon())
        self.last_output = {"waypoints": waypoints, "delta": delta, "turning": turning,
                            "horizon": self.rule.horizon(delta, turning, self.longest_horizon())}
        return Action(action.steer, min(action.throttle, self.cfg.max_throttle), action.brake)

    def trainable(self, peers: dict[str, Plugin]) -> Any:
        """Joint training with the codec whose latent it reads (``jscc_vib``: its
        ``latent_training``) over the job's channel (:mod:`.training`)."""
        from .training import DtcpTraining

        codec = peers.get("codec")
        part = codec.latent_training(peers) if isinstance(codec, Codec) else None
        if part is None:
            name = getattr(getattr(codec, "cfg", None), "name", codec)
            raise ValueError(f"agent dtcp trains jointly with a codec that delivers a latent "
                             f"and trains with its agent: add codec=jscc_vib (not {name!r})")
        return DtcpTraining(self.cfg, part)
