"""DTCP's delay-aware command rule: which predicted step each branch contributes, and how
the two branches are weighted (paper Sec. V, "Two Branch Combination").

Both branches predict a command for every step k = 0 .. K of the slots after the frame's
capture (the trajectory branch through the waypoint controller, the control branch from
its Beta heads). The command that acts at capture + delta is the step-``l_p`` one, with
the prediction horizon ``l_p`` = delta where the rule predicts, 0 where it does not:

* turning and delta >= delta_T: ``lambda_c c_traj[l_p] + (1 - lambda_c) c_ctrl[l_p]``;
* turning and delta < delta_T: ``lambda_c c_traj[0] + (1 - lambda_c) c_ctrl[0]``;
* otherwise: ``lambda_c c_ctrl[0] + (1 - lambda_c) c_traj[0]``.

This weights the trajectory branch when turning, the opposite of TCP's own fusion (which
TGCP keeps). DTCP-5 predicts in every situation: the otherwise case takes step ``l_p`` too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tocd_bench.contract import Action

from .._tcp.controller import BranchCommand


@dataclass(frozen=True)
class PredictionRule:
    """When DTCP executes a predicted command.

    Parameters
    ----------
    delta_t : float
        Delay threshold delta_T [slots]: predicted commands when turning and delta >=
        delta_T; ``math.inf``: never.
    predict_straight : bool
        Also predict when not turning (DTCP-5).
    """

    delta_t: float = 10.0
    predict_straight: bool = False

    def horizon(self, delta: int, turning: bool, max_horizon: int) -> int:
        """Prediction horizon l_p [slots] of a command facing ``delta`` slots of delay,
        capped by the longest horizon the network predicts (``max_horizon``)."""
        if delta < 0:
            raise ValueError(f"a delay cannot be negative, got {delta}")
        predicts = (turning or self.predict_straight) and delta >= self.delta_t
        return min(delta, max_horizon) if predicts else 0


def combine(traj_at: Callable[[int], BranchCommand], ctrl_at: Callable[[int], BranchCommand],
            turning: bool, delta: int, rule: PredictionRule, lambda_c: float,
            max_horizon: int) -> Action:
    """The executed command from both branches' commands for step k (``traj_at(k)``,
    ``ctrl_at(k)``, k = 0 the capture slot .. ``max_horizon``), turning or not, facing
    ``delta`` slots of delay."""
    l_p = rule.horizon(delta, turning, max_horizon)
    if turning:
        blended = traj_at(l_p).blend(ctrl_at(l_p), lambda_c)
    else:
        blended = ctrl_at(l_p).blend(traj_at(l_p), lambda_c)
    return Action(blended.steer, blended.throttle, blended.brake).clipped()
