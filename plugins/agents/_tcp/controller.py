"""The waypoint controller and TCP's branch fusion: waypoints -> command, Beta estimate -> command,
and the situation-dependent blend of the two (Wu et al. 2022, as the paper's TGCP)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tocd_bench.contract import Action, VehicleSpec

from .._control import SpeedGains, SpeedPid


@dataclass(frozen=True)
class BranchCommand:
    """One branch's command: steer in [-1, 1], throttle and brake in [0, 1]."""

    steer: float
    throttle: float
    brake: float

    def blend(self, other: BranchCommand, w: float) -> BranchCommand:
        """``w * self + (1 - w) * other``, element-wise."""
        return BranchCommand(w * self.steer + (1 - w) * other.steer,
                             w * self.throttle + (1 - w) * other.throttle,
                             w * self.brake + (1 - w) * other.brake)


def control_command(steer: float, accel: float) -> BranchCommand:
    """The control branch's point estimate (steer, acceleration in [-1, 1]) as pedals:
    throttle if > 0, brake if < -0.05."""
    return BranchCommand(steer, max(accel, 0.0), -accel if accel < -0.05 else 0.0)


def fuse(traj: BranchCommand, ctrl: BranchCommand, trust_ctrl: bool, lambda_c: float,
         max_throttle: float) -> Action:
    """TCP's fusion: ``lambda_c`` on the trusted branch (the control branch where
    ``trust_ctrl``, else the trajectory branch), ``1 - lambda_c`` on the other; throttle
    clipped to ``max_throttle``, and released where the blended brake exceeds 0.5."""
    blended = ctrl.blend(traj, lambda_c) if trust_ctrl else traj.blend(ctrl, lambda_c)
    action = Action(blended.steer, min(blended.throttle, max_throttle), blended.brake).clipped()
    if action.brake > 0.5:
        return Action(action.steer, 0.0, action.brake)
    return action


class TrajectoryController:
    """The waypoint controller, after TCP's: the speed the waypoints imply, PI on it for the
    throttle, a full brake where it is below ``brake_speed`` [m/s] or the car is
    ``brake_ratio`` times faster (TCP's rules); pure pursuit to the mean of the first two
    waypoints for the steer. TCP steers with a PID on the bearing of a point ~4 m ahead,
    about 0.4 of pure pursuit's gain at 5 m/s: this steering tolerates less dead time
    (7.8 against 12.1 slots at 5 m/s, docs/delay/README.md).

    Parameters
    ----------
    vehicle : VehicleSpec
        The ego it steers (wheelbase, steering range).
    tau : float
        Slot length [s].
    waypoint_dt : float
        Time between waypoints [s].
    """

    def __init__(self, vehicle: VehicleSpec, tau: float, waypoint_dt: float,
                 gains: SpeedGains, brake_speed: float, brake_ratio: float,
                 max_throttle: float) -> None:
        self.vehicle, self.waypoint_dt = vehicle, waypoint_dt
        self.pid = SpeedPid(gains, tau)
        self.brake_speed, self.brake_ratio = brake_speed, brake_ratio
        self.max_throttle = max_throttle

    def reset(self) -> None:
        self.pid.reset()

    def __call__(self, waypoints: np.ndarray, speed: float) -> BranchCommand:
        """``waypoints`` ``[n, 2]`` (ego frame, x forward, y right [m]) at ``speed`` [m/s]."""
        path = np.vstack([np.zeros((1, 2)), waypoints])
        desired = float(np.linalg.norm(np.diff(path, axis=0), axis=1).mean()) / self.waypoint_dt
        aim = 0.5 * (waypoints[0] + waypoints[1])
        d2 = float(aim @ aim)
        # pure pursuit: the arc through the aim point has curvature 2 y / d^2
        delta = math.atan(self.vehicle.wheelbase * 2.0 * float(aim[1]) / d2) if d2 > 1.0 else 0.0
        steer = min(max(delta / self.vehicle.max_steer, -1.0), 1.0)
        if desired < self.brake_speed or speed > self.brake_ratio * desired:
            self.pid.reset()
            return BranchCommand(steer, 0.0, 1.0)
        throttle = min(max(self.pid(desired - speed), 0.0), self.max_throttle)
        return BranchCommand(steer, throttle, 0.0)
