"""TGCP: trajectory-guided control prediction (TCP, Wu et al. 2022), the paper's image agent.

At every slot it runs :class:`~tocd_bench_plugins.agents._tgcp_model.TgcpNet` on the frame
that arrived (raw, or decoded by any image codec) and m_t, and fuses two commands:

* **trajectory branch**: the decoded waypoints (one every ``waypoint_stride`` slots) go
  to a controller: pure pursuit on the mean of the first two waypoints for the steer,
  a PI speed loop on the speed the waypoints imply for throttle, braking when that
  speed is below ``brake_speed`` or the car is ``brake_ratio`` times faster (TCP's rule);
* **control branch**: the mean of the current step's Beta distributions gives steer and
  acceleration (throttle if > 0, brake if < 0).

The paper's fusion (eq. ``eq_command_combined`` with delta = 0): when turning (the
trajectory steer exceeds ``turning_steer``) ``lambda_c * traj + (1 - lambda_c) * ctrl``,
otherwise ``lambda_c * ctrl + (1 - lambda_c) * traj``. Of the blended pedals only the larger
is applied (throttle capped at ``max_throttle``), so one branch's brake cannot cancel the
other's throttle into a car that stands still. A checkpoint whose scene-fact heads predict
``light_stop`` and ``light_distance`` (the shipped one: heads on the frozen encoder map)
also guards the fused command: it brakes fully where a head says the expert stops for the
next light and its stop line is in braking reach, and, with a head of its own for
``lead_gap`` (or ``ped_gap``), where the car (pedestrian) ahead is within braking reach,
for ``yield_gap``, where an actor the expert would stop for (a walker in or crossing
the path) is, and for ``ped_road``, where a walker on the road ahead is within a planned
stop's reach (``guard_*``). With the light and gap guards both on, a green start drives off
a stop line that the light head calls a go, once the car has stood there ``go_after`` slots
with no car close ahead: there the network's own brake can hold it through the whole green
(``green_start``, ``go_*``). The agent is not
delay-aware (the paper's TGCP row): it acts for the current slot on the frame it received,
however old. A network trained on stacked frames (``net.frames`` > 1) also gets the frames
it received ``net.frame_stride``, 2 ``net.frame_stride``, ... frames before (its first
frame until it has seen that many).

Weights come from ``checkpoint`` (default: the shipped ``checkpoints/tgcp.pt``, made by
``tocd-bench collect`` + ``tocd-bench train agent=tgcp``, recipe beside it); the network
sizes are the checkpoint's. :meth:`TgcpAgent.trainable` gives ``tocd-bench train`` the
model and the TCP loss on the collected labels.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tocd_bench_plugins.agents._tgcp_model import TgcpLossWeights, TgcpNetConfig

from tocd_bench.base import Action, Agent, EdgeObservation, Plugin, PluginConfig, Route
from tocd_bench.dataset import Dataset
from tocd_bench.registry import register_agent
from tocd_bench.training import Trainable

__version__ = "3"

STANDING = 0.1  # [m/s] slower than this, the car stands (green start)


def standing_at_line(light_distance: Any, speed: Any, margin: float) -> Any:
    """Whether the car stands (under :data:`STANDING`) within ``margin`` [m] of the stop
    line ``light_distance`` [m] away: floats, or numpy arrays element-wise."""
    return (speed < STANDING) & (light_distance < margin)

SHIPPED = Path(__file__).resolve().parent / "checkpoints" / "tgcp.pt"
TRAIN_HINT = ("train one with `tocd-bench train agent=tgcp train.data=DATASET`, or set "
              "agent.checkpoint=PATH")


@dataclass
class TgcpConfig(PluginConfig):
    """TGCP agent: checkpoint, branch fusion, controller; ``net`` and ``loss`` for training."""

    checkpoint: str | None = None  # null: the shipped checkpoints/tgcp.pt
    # [0.5, 1] weight of the trusted branch. The paper's DTCP uses 0.7; for this checkpoint
    # 0.5 drove best on held-out training-town routes (docs/learning), so it is the default
    lambda_c: float = 0.5
    turning_steer: float = 0.1  # |trajectory steer| above this counts as turning
    action_estimate: str = "mean"  # point estimate of the Beta head: mean | mode
    # trajectory controller
    brake_speed: float = 0.4  # [m/s] waypoint speed below which it brakes
    brake_ratio: float = 1.1  # brake when speed > brake_ratio * waypoint speed
    speed_kp: float = 0.6  # [1/(m/s)] throttle per m/s of speed deficit
    speed_ki: float = 0.15  # [1/m]
    integral_max: float = 2.0  # [m] anti-windup clamp
    max_throttle: float = 0.75
    wheelbase: float = 2.8  # [m] for pure pursuit
    max_steer_angle: float = 0.6109  # [rad] front-wheel angle at |steer| = 1
    slot: float = 0.05  # [s] slot duration tau
    threads: int | None = 1  # torch intra-op threads at run time; null: torch's default
    # run a traced, frozen network optimised for inference (the same outputs to float
    # rounding, faster per slot); false: the eager network
    optimize: bool = True
    # light guard: brake for a stop line the checkpoint's scene-fact head says the expert
    # stops at (light_stop above guard_stop_p), once the predicted light_distance is within
    # guard_margin + v^2 / (2 guard_decel). null: on when the head predicts both facts (the
    # shipped one does); true: the checkpoint must have them
    guard_light: bool | None = None
    guard_stop_p: float = 0.5
    guard_decel: float = 3.0  # [m/s^2]
    guard_margin: float = 3.0  # [m]
    # gap guard: brake for a car ahead once the head's lead_gap (bumper to bumper) is within
    # guard_gap_margin + v^2 / (2 guard_gap_decel): near the car's full brake (8 m/s^2), where
    # the expert keeps 3 m. The margin is 2 m: where the network creeps into the car ahead
    # the head reads 0.8-2.7 m (docs/learning, "A wider gap margin"). null: on when the
    # checkpoint has separate heads (net.affordance_heads) and one predicts lead_gap, as
    # the shipped one's second head does, trained on close-gap sets: one head for the light
    # and the gap learns close gaps only at the light's cost (docs/learning); true: the
    # checkpoint must predict lead_gap
    guard_gap: bool | None = None
    guard_gap_margin: float = 2.0  # [m]
    guard_gap_decel: float = 6.0  # [m/s^2]
    # pedestrian guard: the same for a pedestrian in the path (the head's ped_gap), with the
    # gap guard's reach; null: on when a separate head predicts ped_gap
    guard_ped: bool | None = None
    # yield guard: brake once the head's yield_gap (to a walker in the path or an actor the
    # expert yields to before it crosses) is within the light guard's reach, a planned stop
    # as at a stop line (the expert stops 3 m short at 2.5 m/s^2); null: on when a separate
    # head predicts yield_gap
    guard_yield: bool | None = None
    # road walker guard: brake once the head's ped_road (a pedestrian ahead on the road,
    # about a lane either side of the route) is within the light guard's reach: a crossing
    # walker shows there about a second before it is in the path, where the pedestrian
    # guard is too late to stop at speed; null: on when a separate head predicts ped_road.
    # Only from guard_road_speed [m/s] up: a walker waits for a car in its way, so a guard
    # that held a standing car for a walker beside its path would hold both for good
    guard_ped_road: bool | None = None
    guard_road_speed: float = 1.0
    # green start: the car has stood go_after slots at a stop line (the light head's
    # light_distance within guard_margin) that the head calls a go (light_stop at most
    # guard_stop_p), the gap head seeing no car within go_gap [m]. There the network's own
    # brake can hold it through the whole green (7 of the 10 blocked routes of the shipped
    # checkpoint, docs/learning), so it drives off at go_throttle with the fused steer,
    # while the light stays a go and no guard brakes, until go_speed [m/s]. It reads the
    # light and gap guards' facts: null: on when both guards are; true: they must be
    green_start: bool | None = None
    # a car standing at the line (or driving off by this rule) takes the light head's
    # light_stop at or below go_stop_p for a go, and the light guard lets go there too.
    # Standing at the line, heads read a green above 0.5 on 35-47 % of the slots and a red
    # at 0.8-1.2 (docs/learning, "The green start at the head's own level");
    # scripts/calibrate_go.py picks it from on-policy data the head was not trained on
    # and writes it into the checkpoint (the recipe's last stage). null: the checkpoint's,
    # else guard_stop_p
    go_stop_p: float | None = None
    go_after: int = 20  # [slots]
    go_gap: float = 5.0  # [m]
    go_throttle: float = 0.5
    go_speed: float = 2.0  # [m/s]
    # training: network sizes, label sampling, loss weights (run time uses the checkpoint's)
    standstill_keep: float = 0.05  # share of "standing and staying" slots trained on
    # share of the slots trained on whose labelled near_fact (a distance) is not within
    # near_gap [m]: a lead car that close is in 2-3 % of every set, so a scene-fact head sees
    # such slots more often when the rest is thinned
    far_keep: float = 1.0
    near_fact: str = "lead_gap"
    near_gap: float = 6.0  # [m]
    # train only the scene-fact head on train.init's frozen weights (which may lack the head)
    train_head_only: bool = False
    waypoint_stride: int = 10  # [slots] between waypoints (TCP: 0.5 s)
    ctrl_stride: int = 5  # [slots] between future control steps
    net: TgcpNetConfig = field(default_factory=TgcpNetConfig)
    loss: TgcpLossWeights = field(default_factory=TgcpLossWeights)
    # scale of each scene fact net.affordances may name (the expert's): the head predicts
    # min(value, scale) / scale, so each squared error is of order one (light_stop is 0 or 1)
    affordance_scales: dict[str, float] = field(default_factory=lambda: {
        "light_distance": 50.0, "light_stop": 1.0, "lead_gap": 50.0, "lead_speed": 10.0,
        "ped_gap": 50.0, "yield_gap": 50.0, "ped_road": 50.0})


@dataclass(frozen=True)
class BranchCommand:
    steer: float
    throttle: float
    brake: float

    def blend(self, other: BranchCommand, w: float) -> Action:
        """``w * self + (1 - w) * other`` as a clipped action."""
        return Action(steer=w * self.steer + (1 - w) * other.steer,
                      throttle=w * self.throttle + (1 - w) * other.throttle,
                      brake=w * self.brake + (1 - w) * other.brake).clipped()


def _meta(cfg: TgcpConfig) -> dict[str, Any]:
    net = asdict(cfg.net)
    if cfg.net.frames == 1:
        # single-frame checkpoints (the shipped one too) predate frame stacking: leaving
        # the two fields out keeps their meta equal, so `train.init` accepts them
        del net["frames"], net["frame_stride"]
    meta = {"net": net, "waypoint_stride": cfg.waypoint_stride, "ctrl_stride": cfg.ctrl_stride}
    if cfg.net.affordances:
        meta["affordance_scales"] = {a: cfg.affordance_scales[a] for a in cfg.net.affordances}
    else:
        del net["affordances"]  # as frames: checkpoints without the head predate it
    if not cfg.net.affordance_heads:
        del net["affordance_heads"]  # the same
    if not cfg.net.affordance_inputs:
        del net["affordance_inputs"]  # the same
    if cfg.net.affordance_source == "features":
        del net["affordance_source"]  # the same
    if not cfg.net.kernels:
        del net["kernels"]  # the same: 3x3 everywhere
    return meta


@register_agent("tgcp", config=TgcpConfig)
class TgcpAgent(Agent):
    """Image agent of the paper's TGCP rows: TgcpNet + waypoint controller + fusion."""

    consumes = frozenset({"image"})

    def __init__(self, cfg: TgcpConfig) -> None:
        super().__init__(cfg)
        if not 0.5 <= cfg.lambda_c <= 1.0:
            raise ValueError(f"agent.lambda_c must be in [0.5, 1], got {cfg.lambda_c}")
        if cfg.action_estimate not in ("mean", "mode"):
            raise ValueError(f"agent.action_estimate must be mean or mode, got "
                             f"{cfg.action_estimate!r}")
        self._net: Any = None
        self._acting: Any = None  # what act runs: the net, traced and optimised or eager
        self._meta: dict[str, Any] = {}
        if min(cfg.guard_decel, cfg.guard_gap_decel) <= 0 or min(cfg.guard_margin,
                                                                  cfg.guard_gap_margin) < 0:
            raise ValueError(f"agent.guard_decel and guard_gap_decel must be > 0, "
                             f"agent.guard_margin and guard_gap_margin >= 0 (got "
                             f"{cfg.guard_decel}, {cfg.guard_gap_decel}, {cfg.guard_margin}, "
                             f"{cfg.guard_gap_margin})")
        if cfg.go_after < 1 or cfg.go_gap < 0 or not 0 < cfg.go_throttle <= 1 \
                or cfg.go_speed <= 0:
            raise ValueError(f"agent.go_after must be >= 1 slot, go_gap >= 0 m, go_throttle in "
                             f"(0, 1] and go_speed > 0 m/s (got {cfg.go_after}, {cfg.go_gap}, "
                             f"{cfg.go_throttle}, {cfg.go_speed})")
        self._integral = 0.0
        self._received: deque[np.ndarray] = deque(maxlen=1)
        self._guard: dict[str, tuple[int, float]] = {}
        self._green = False  # the green-start rule is on
        self._waited, self._starting = 0, False
        self.last_output: dict[str, Any] = {}

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.cfg.checkpoint) if self.cfg.checkpoint else SHIPPED

    def version(self) -> str:
        """Plugin version and the checkpoint's hash: other weights, other results."""
        from tocd_bench import checkpoint

        return f"{__version__}+{checkpoint.digest(self.checkpoint_path)}"

    def _load(self) -> None:
        import torch
        from tocd_bench_plugins.agents._tgcp_model import (
            ActingNet,
            TgcpNet,
            optimized_for_inference,
        )

        from tocd_bench import checkpoint

        def build(meta: dict[str, Any]) -> TgcpNet:
            self._meta = {"waypoint_stride": int(meta["waypoint_stride"]),
                          "ctrl_stride": int(meta["ctrl_stride"]),
                          "affordance_scales": dict(meta.get("affordance_scales", {})),
                          "go_stop_p": meta.get("go_stop_p")}
            return TgcpNet(TgcpNetConfig(**meta["net"]))

        net = checkpoint.load_model(self.checkpoint_path, "agent", "tgcp", build,
                                    hint=TRAIN_HINT)
        self._guard = self._guard_facts(tuple(net.cfg.affordances),
                                        separate=bool(net.cfg.affordance_heads))
        self._green = self._green_start_on()
        if not self._guard and not net.cfg.affordance_inputs:
            net.affordance_head = None  # nothing would read its facts: spare it every slot
        if self.cfg.threads is not None:
            torch.set_num_threads(int(self.cfg.threads))
        self._net = fold_batch_norm(net.eval())
        shape = (3 * net.cfg.frames, net.cfg.image_height, net.cfg.image_width)
        self._acting = (optimized_for_inference(self._net, shape) if self.cfg.optimize
                        else ActingNet(self._net))
        self._received = deque(maxlen=(net.cfg.frames - 1) * net.cfg.frame_stride + 1)

    def reset(self, route: Route) -> None:
        if self._net is None:
            self._load()
        self._integral = 0.0
        self._received.clear()
        self._waited = 0  # slots in a row standing at a stop line the light head says is a go
        self._starting = False

    def act(self, obs: EdgeObservation) -> Action:
        """One slot: the network on ``obs.image`` ``[H, W, 3]`` uint8 and m_t, then fusion."""
        import torch
        from tocd_bench_plugins.agents._tgcp_model import beta_to_action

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
            waypoints, alpha, beta, predicted = self._acting(
                torch.from_numpy(self._stacked(image)).permute(2, 0, 1)[None],
                torch.tensor([m.speed], dtype=torch.float32),
                torch.tensor([int(m.command)], dtype=torch.int64),
                torch.from_numpy(np.asarray(m.target_point, np.float32))[None])
            ctrl = beta_to_action(alpha[0], beta[0], self.cfg.action_estimate).numpy()
        waypoints = waypoints[0].numpy()
        traj = self._trajectory_command(waypoints, float(m.speed))
        control = control_command(float(ctrl[0]), float(ctrl[1]))
        action = self.fuse(traj, control)
        self.last_output = {"waypoints": waypoints, "traj": traj, "ctrl": control,
                            "turning": self.turning(traj)}
        if self._guard:
            row = predicted[0].tolist()
            facts = {name: row[i] * scale for name, (i, scale) in self._guard.items()}
            self.last_output["facts"] = facts
            speed = float(m.speed)
            at_line = self._green and (self._starting or standing_at_line(
                facts["light_distance"], speed, self.cfg.guard_margin))
            rule = self.guard_brakes(facts, speed, at_line=at_line)
            if rule:
                self.last_output["guard"] = rule
                self._waited, self._starting = 0, False
                return Action(steer=action.steer, throttle=0.0, brake=1.0)
            if self._green and self.starts_at_green(facts, speed):
                self.last_output["green_start"] = True
                return Action(steer=action.steer,
                              throttle=max(action.throttle, self.cfg.go_throttle), brake=0.0)
        return action

    def turning(self, traj: BranchCommand) -> bool:
        return abs(traj.steer) > self.cfg.turning_steer

    def fuse(self, traj: BranchCommand, control: BranchCommand) -> Action:
        """The paper's blend of the two branches (``lambda_c`` on the trajectory branch when
        turning, else on the control branch), then only the larger pedal."""
        lam = self.cfg.lambda_c
        action = traj.blend(control, lam) if self.turning(traj) else control.blend(traj, lam)
        # a driver never presses both pedals: the blend of one branch's throttle and the
        # other's brake would cancel out and leave the car standing through a green light
        throttle, brake = action.throttle, action.brake
        if throttle > brake:
            throttle, brake = min(throttle, self.cfg.max_throttle), 0.0
        else:
            throttle = 0.0
        return Action(steer=action.steer, throttle=throttle, brake=brake)

    def guard_brakes(self, facts: dict[str, float], speed: float,
                     at_line: bool = False) -> str | None:
        """The guard rule that calls for a full brake at ``speed`` [m/s], or None.

        ``light``: the predicted ``light_stop`` says the expert stops for the next light
        (above ``guard_stop_p``; ``at_line``, the car standing at the line or driving off
        by the green start: above :attr:`go_stop_p`), and its ``light_distance`` [m] is
        within ``guard_margin`` + v^2 / (2 ``guard_decel``);
        ``gap``: the predicted ``lead_gap`` [m] is within ``guard_gap_margin`` +
        v^2 / (2 ``guard_gap_decel``); ``ped``: the predicted ``ped_gap`` is, the same reach;
        ``yield``: the predicted ``yield_gap`` is within the light's reach; ``road``: the
        predicted ``ped_road`` is, at ``guard_road_speed`` or faster. Each rule acts only
        when ``facts`` holds what it reads.
        """
        cfg, v2 = self.cfg, speed * speed
        planned = cfg.guard_margin + v2 / (2.0 * cfg.guard_decel)
        stop_p = self.go_stop_p if at_line else cfg.guard_stop_p
        if ("light_stop" in facts and facts["light_stop"] > stop_p
                and facts["light_distance"] < planned):
            return "light"
        reach = cfg.guard_gap_margin + v2 / (2.0 * cfg.guard_gap_decel)
        if "lead_gap" in facts and facts["lead_gap"] < reach:
            return "gap"
        if "ped_gap" in facts and facts["ped_gap"] < reach:
            return "ped"
        if "yield_gap" in facts and facts["yield_gap"] < planned:
            return "yield"
        if ("ped_road" in facts and speed >= cfg.guard_road_speed
                and facts["ped_road"] < planned):
            return "road"
        return None

    def starts_at_green(self, facts: dict[str, float], speed: float) -> bool:
        """Whether the green-start rule drives this slot, at ``speed`` [m/s].

        It starts once the car has stood (under 0.1 m/s) ``go_after`` slots in a row at a
        stop line that ``facts`` (``light_stop``, ``light_distance`` [m], ``lead_gap`` [m])
        call a go with no car within ``go_gap``, and goes on while the light and the gap
        stay so and the car is slower than ``go_speed``. Call it once per slot.
        """
        cfg = self.cfg
        go = facts["light_stop"] <= self.go_stop_p and facts["lead_gap"] > cfg.go_gap
        if self._starting:
            self._starting = go and speed < cfg.go_speed
            return self._starting
        at_line = standing_at_line(facts["light_distance"], speed, cfg.guard_margin)
        self._waited = self._waited + 1 if go and at_line else 0
        self._starting = self._waited >= cfg.go_after
        if self._starting:
            self._waited = 0
        return self._starting

    @property
    def go_stop_p(self) -> float:
        """The light head's ``light_stop`` at or below which a car at the line has a go:
        ``agent.go_stop_p``, else the checkpoint's calibrated one, else ``guard_stop_p``."""
        for value in (self.cfg.go_stop_p, self._meta.get("go_stop_p")):
            if value is not None:
                return float(value)
        return self.cfg.guard_stop_p

    def _green_start_on(self) -> bool:
        if self.cfg.green_start is False:
            return False
        read = {"light_stop", "light_distance", "lead_gap"} <= self._guard.keys()
        if self.cfg.green_start and not read:
            raise ValueError(f"agent.green_start drives off on the light and gap guards' facts,"
                             f" and with checkpoint {self.checkpoint_path} the guards read "
                             f"{sorted(self._guard) or 'none'}: turn both guards on "
                             f"(agent.guard_light, agent.guard_gap), or agent.green_start=false")
        return read

    def _guard_facts(self, named: tuple[str, ...], separate: bool
                     ) -> dict[str, tuple[int, float]]:
        """The heads' column and scale of each fact the enabled guards read (empty: none);
        ``separate``: the facts come from more than one head."""
        rules = {"guard_light": (self.cfg.guard_light, ("light_stop", "light_distance"), True),
                 "guard_gap": (self.cfg.guard_gap, ("lead_gap",), separate),
                 "guard_ped": (self.cfg.guard_ped, ("ped_gap",), separate),
                 "guard_yield": (self.cfg.guard_yield, ("yield_gap",), separate),
                 "guard_ped_road": (self.cfg.guard_ped_road, ("ped_road",), separate)}
        read: list[str] = []
        for option, (setting, want, auto) in rules.items():
            if setting is False or (setting is None and not (auto and set(want) <= set(named))):
                continue
            missing = [f for f in want if f not in named]
            if missing:
                raise ValueError(f"checkpoint {self.checkpoint_path} has no scene-fact head "
                                 f"predicting {missing} (it predicts {list(named) or 'none'}):"
                                 f" set agent.{option}=false, or train a head (docs/learning)")
            read += want
        scales = self._meta["affordance_scales"]
        return {f: (named.index(f), float(scales[f])) for f in read}

    def _stacked(self, image: np.ndarray) -> np.ndarray:
        """``[H, W, 3 frames]``: ``image`` and the earlier received frames, newest first."""
        cfg = self._net.cfg
        if cfg.frames == 1:
            return np.array(image)
        self._received.append(np.array(image))  # a copy: a world may render in place
        last = len(self._received) - 1
        return np.concatenate([self._received[max(last - j * cfg.frame_stride, 0)]
                               for j in range(cfg.frames)], axis=-1)

    def _trajectory_command(self, waypoints: np.ndarray, speed: float) -> BranchCommand:
        """TCP's controller on ``waypoints`` ``[n, 2]`` (ego frame, x forward, y right [m])."""
        cfg = self.cfg
        dt = self._meta["waypoint_stride"] * cfg.slot  # [s] between waypoints
        path = np.vstack([np.zeros((1, 2)), waypoints])
        desired = float(np.linalg.norm(np.diff(path, axis=0), axis=1).mean()) / dt  # [m/s]
        aim = 0.5 * (waypoints[0] + waypoints[1])
        d2 = float(aim @ aim)
        # pure pursuit: the arc through the aim point has curvature 2 y / d^2
        delta = math.atan(cfg.wheelbase * 2.0 * float(aim[1]) / d2) if d2 > 1.0 else 0.0
        steer = float(np.clip(delta / cfg.max_steer_angle, -1.0, 1.0))
        brake = desired < cfg.brake_speed or speed > cfg.brake_ratio * desired
        if brake:
            self._integral = 0.0
            return BranchCommand(steer, 0.0, 1.0)
        err = desired - speed
        self._integral = float(np.clip(self._integral + err * cfg.slot, -cfg.integral_max,
                                       cfg.integral_max))
        throttle = float(np.clip(cfg.speed_kp * err + cfg.speed_ki * self._integral, 0.0,
                                 cfg.max_throttle))
        return BranchCommand(steer, throttle, 0.0)

    def trainable(self, peers: dict[str, Plugin]) -> TgcpTraining:
        return TgcpTraining(self.cfg)


def join_head_checkpoints(parts: list[tuple[str, tuple[str, ...]]], out: str | Path,
                          command: str) -> Path:
    """Write one tgcp checkpoint with the scene-fact heads of the parts: ``parts`` are
    (checkpoint, facts) pairs of heads trained on the same frozen trunk
    (``agent.train_head_only``, or an earlier join of such), each head kept for the facts
    named (:func:`~tocd_bench_plugins.agents._tgcp_model.join_fact_heads`).
    ``out`` is a run folder: ``model.pt`` and ``recipe.json``, whose ``heads`` hold each
    part's facts, checkpoint and training recipe; ``command`` is the line that made it. The
    part whose head predicts ``light_stop`` gives its calibrated ``go_stop_p``, if any."""
    from tocd_bench_plugins.agents._tgcp_model import TgcpNet, join_fact_heads

    from tocd_bench import checkpoint
    from tocd_bench.results import atomic_write, collect_versions, git_commit

    blobs = [checkpoint.load(path, "agent", "tgcp") for path, _ in parts]
    strides = {(b["meta"]["waypoint_stride"], b["meta"]["ctrl_stride"]) for b in blobs}
    if len(strides) > 1:
        raise checkpoint.CheckpointError(f"checkpoints {[p for p, _ in parts]} differ in "
                                         f"(waypoint_stride, ctrl_stride) {sorted(strides)}: "
                                         "join heads of one trunk")
    nets = [checkpoint.build_model(blob, path, lambda meta: TgcpNet(TgcpNetConfig(**meta["net"])))
            for (path, _), blob in zip(parts, blobs, strict=True)]
    joined = join_fact_heads([(net, tuple(facts)) for net, (_, facts) in zip(nets, parts,
                                                                            strict=True)])
    scales = {f: blob["meta"]["affordance_scales"][f]
              for blob, (_, facts) in zip(blobs, parts, strict=True) for f in facts}
    (waypoint_stride, ctrl_stride), = strides
    cfg = TgcpConfig(net=joined.cfg, affordance_scales=scales, waypoint_stride=waypoint_stride,
                     ctrl_stride=ctrl_stride)
    recipe = {"command": command, "git_commit": git_commit(), "versions": collect_versions(),
              "heads": [{"facts": list(facts), "checkpoint": str(path), "recipe": blob["recipe"]}
                        for (path, facts), blob in zip(parts, blobs, strict=True)]}
    meta = _meta(cfg)
    # the go at the line is a level of the light head's output: a join that keeps the
    # head keeps its calibration (scripts/calibrate_go.py)
    light = next((blob for blob, (_, facts) in zip(blobs, parts, strict=True)
                  if "light_stop" in facts), None)
    if light is not None and "go_stop_p" in light["meta"]:
        meta["go_stop_p"] = light["meta"]["go_stop_p"]
        recipe["calibration"] = light["recipe"].get("calibration")
    out = Path(out)
    checkpoint.save(out / "model.pt", "agent", "tgcp", meta, joined.state_dict(), recipe)
    atomic_write(out / "recipe.json", (json.dumps(recipe, indent=1, default=str) + "\n").encode())
    return out / "model.pt"


def control_command(steer: float, accel: float) -> BranchCommand:
    """The control branch's point estimate (steer, acceleration in [-1, 1]) as pedals:
    throttle if > 0, brake if < -0.05."""
    return BranchCommand(steer, max(accel, 0.0), -accel if accel < -0.05 else 0.0)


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


class TgcpTraining(Trainable):
    """Behaviour cloning of TgcpNet on an expert dataset (:mod:`tocd_bench.dataset`).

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
        self.history = tuple(j * cfg.net.frame_stride for j in range(1, cfg.net.frames))
        for key in ("standstill_keep", "far_keep"):
            if not 0.0 < getattr(cfg, key) <= 1.0:
                raise ValueError(f"agent.{key} must be in (0, 1], got {getattr(cfg, key)}")
        if cfg.far_keep < 1.0:
            self.select_fields = (*self.select_fields, "affordances")
        self._near_column: int | None = None  # near_fact of the dataset's, set by check
        unscaled = [a for a in cfg.net.affordances if a not in cfg.affordance_scales]
        if unscaled:
            raise ValueError(f"agent.net.affordances names {unscaled} without a scale: add "
                             f"them to agent.affordance_scales (has "
                             f"{sorted(cfg.affordance_scales)})")
        if cfg.train_head_only and (not cfg.net.affordances or cfg.net.affordance_inputs):
            raise ValueError("agent.train_head_only trains a scene-fact head that drives "
                             "nothing: name agent.net.affordances, with "
                             "agent.net.affordance_inputs=false")
        if len(set(cfg.net.affordances)) != len(cfg.net.affordances):
            raise ValueError(f"agent.net.affordances {list(cfg.net.affordances)} names one "
                             "twice")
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
        staying"; of those, with ``far_keep`` < 1, only that share where the labelled
        ``near_fact`` (a lead car's or a pedestrian's gap) is not within ``near_gap``."""
        staying = self.staying(fields)
        keep = ~staying | (rng.random(len(staying)) < self.cfg.standstill_keep)
        if self.cfg.far_keep == 1.0:
            return keep
        if self._near_column is None:
            raise ValueError("agent.far_keep needs the dataset's scene fact names: call "
                             "check(dataset) first")
        near = fields["affordances"][:, self._near_column] < self.cfg.near_gap
        return keep & (near | (rng.random(len(near)) < self.cfg.far_keep))

    def model(self) -> Any:
        from tocd_bench_plugins.agents._tgcp_model import TgcpNet

        net = TgcpNet(self.cfg.net)
        if self.cfg.train_head_only:
            net.freeze_trunk()
        return net

    def init_weights(self, model: Any, path: Path) -> None:
        """As the trainer's, but with ``train_head_only`` from a checkpoint with any
        scene-fact heads or none: its trunk must match; a head with the same facts, source
        and split goes on from its weights, any other starts fresh (the checkpoint's heads
        are left out, so a new head can be trained on the shipped checkpoint)."""
        from tocd_bench import checkpoint

        if not self.cfg.train_head_only:
            return super().init_weights(model, path)
        hint = ("agent.train_head_only starts from a checkpoint of the same sizes, with any "
                "scene-fact heads or none")
        blob = checkpoint.load(path, self.kind, self.plugin, hint=hint)
        if checkpoint.plain(blob["meta"]) == checkpoint.plain(self.meta()):
            return checkpoint.load_weights(model, blob, path, hint)  # the same head goes on
        trunk = replace(self.cfg, net=replace(self.cfg.net, affordances=(),
                                              affordance_heads=(),
                                              affordance_source="features"))
        heads = ("affordances", "affordance_heads", "affordance_source")
        net = {k: v for k, v in blob["meta"]["net"].items() if k not in heads}
        checkpoint.check_meta({**blob, "meta": {**blob["meta"], "net": net}}, path,
                              _meta(trunk), hint)
        state = {k: v for k, v in blob["state_dict"].items()
                 if not k.startswith("affordance_head.")}
        missing, unexpected = model.load_state_dict(state, strict=False)
        stray = unexpected + [k for k in missing if not k.startswith("affordance_head.")]
        if stray:
            raise checkpoint.CheckpointError(f"checkpoint {path} does not fit the network "
                                             f"({stray[0]} and {len(stray) - 1} more)")

    def meta(self) -> dict[str, Any]:
        return _meta(self.cfg)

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
        if net.n_future_ctrl * cfg.ctrl_stride > future:
            raise ValueError(f"dataset {dataset.folder} records {future} future actions, "
                             f"fewer than n_future_ctrl * ctrl_stride = "
                             f"{net.n_future_ctrl * cfg.ctrl_stride}")
        if cfg.far_keep < 1.0:
            if cfg.near_fact not in dataset.affordances:
                raise ValueError(f"agent.far_keep reads the scene fact {cfg.near_fact} "
                                 f"(agent.near_fact), which dataset {dataset.folder} lacks "
                                 f"(it has {dataset.affordances or 'none'}): collect it again "
                                 "with the expert labelling, or set agent.far_keep=1")
            self._near_column = dataset.affordances.index(cfg.near_fact)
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
        ws, cs = cfg.waypoint_stride, cfg.ctrl_stride
        wp_idx = np.arange(1, net.n_waypoints + 1) * ws - 1
        fc_idx = np.arange(1, net.n_future_ctrl + 1) * cs - 1

        def steer_accel(a: np.ndarray) -> np.ndarray:
            return np.stack([a[..., 0], a[..., 1] - a[..., 2]], -1).astype(np.float32)

        frames = batch["image"][:, None]
        if self.history:
            frames = np.concatenate([frames, batch["image_history"]], axis=1)
        b, f, h, w, c = frames.shape
        targets = {
            # [B, F, H, W, 3] -> [B, 3 F, H, W], as the agent stacks its received frames
            "image": torch.from_numpy(frames).permute(0, 1, 4, 2, 3).reshape(b, f * c, h, w),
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
        """TCP's loss; with ``train_head_only``, only its scene-fact term (the heads' gradient
        is the same, without the decoders' forward pass)."""
        from tocd_bench_plugins.agents._tgcp_model import fact_loss, tgcp_loss

        t = self.targets(batch)
        inputs = (t["image"], t["speed"], t["command"], t["target_point"])
        if self.cfg.train_head_only:
            return fact_loss(model.facts(*inputs), t, self.cfg.loss)
        return tgcp_loss(model(*inputs), t, self.cfg.loss)
