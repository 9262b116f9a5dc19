"""What the agents share to turn a target into pedals: the PID speed loop and its gains."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SpeedGains:
    """Gains of the PID loop on the speed error [m/s] (tuned on ``pymunk_town``'s ego)."""

    kp: float = 0.6  # [1/(m/s)] throttle per m/s of speed deficit
    ki: float = 0.15  # [1/m]
    kd: float = 0.0  # [s/m]
    integral_max: float = 2.0  # [m] anti-windup clamp of the integral


class SpeedPid:
    """PID on the speed error, one call per slot of ``tau`` [s].

    ``__call__(err)`` takes the speed error [m/s] (target - speed) and returns the
    unclipped control u: > 0 asks for throttle, < 0 for brake. :meth:`reset` clears the
    integral and the derivative's memory (a standstill, a new episode).
    """

    def __init__(self, gains: SpeedGains, tau: float) -> None:
        self.gains, self.tau = gains, tau
        self.reset()

    def reset(self) -> None:
        self.integral, self.prev_err = 0.0, 0.0

    def __call__(self, err: float) -> float:
        g = self.gains
        self.integral = min(max(self.integral + err * self.tau, -g.integral_max),
                            g.integral_max)
        deriv = (err - self.prev_err) / self.tau
        self.prev_err = err
        return g.kp * err + g.ki * self.integral + g.kd * deriv
