"""The ego car: a pymunk rigid body driven by a dynamic bicycle model with tyre grip.

Every physics sub-step the model turns the CARLA-style control into a velocity change
and lets pymunk integrate the pose and resolve contacts (parked cars are static pymunk
boxes, so the ego physically stops against them):

* longitudinal: rear-wheel traction ``throttle * min(F_max, P_max / u, mu N_rear)``,
  aerodynamic drag ``0.5 rho C_d A u^2``, rolling resistance, brake deceleration
  ``min(brake * a_brake, mu g)``; the resistive terms never reverse the car (no reverse);
* lateral: per axle, the impulse that would cancel the axle's sideways slip (the
  kinematic bicycle limit), clipped to the friction limit ``mu * N * dt``: below the grip
  limit the car follows the bicycle model, above it the axle slides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymunk

G = 9.81  # [m/s^2]
EGO_TYPE, STATIC_TYPE = 1, 2  # pymunk collision types


@dataclass
class VehicleParams:
    """Ego vehicle constants (a mid-size car)."""

    mass: float = 1500.0  # [kg]
    length: float = 4.6  # [m]
    width: float = 1.9  # [m]
    lf: float = 1.3  # [m] centre of mass to front axle
    lr: float = 1.5  # [m] centre of mass to rear axle
    max_steer: float = math.radians(35.0)  # [rad] front wheel angle at |steer| = 1
    max_force: float = 6000.0  # [N] traction at full throttle, low speed
    max_power: float = 80e3  # [W]
    brake_decel: float = 8.0  # [m/s^2] at brake = 1
    drag: float = 0.45  # [kg/m] 0.5 * rho * C_d * A
    rolling: float = 0.015  # rolling resistance coefficient


class EgoVehicle:
    """The ego body in a pymunk space.

    Parameters
    ----------
    space : pymunk.Space
        The physics space (static obstacles already added).
    x, y, heading : float
        Initial pose [m], [rad]; the car starts at rest.
    mu : float
        Tyre-road friction coefficient (lower in rain).
    p : VehicleParams
        Constants.
    """

    def __init__(self, space: pymunk.Space, x: float, y: float, heading: float, mu: float,
                 p: VehicleParams | None = None) -> None:
        self.p = p = p or VehicleParams()
        self.mu = mu
        moment = p.mass * (p.length**2 + p.width**2) / 12.0
        self.inertia = moment
        self.body = pymunk.Body(p.mass, moment)
        self.body.position = (x, y)
        self.body.angle = heading
        hl, hw = p.length / 2, p.width / 2
        shape = pymunk.Poly(self.body, [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)])
        shape.collision_type = EGO_TYPE
        shape.friction = 0.5
        shape.elasticity = 0.0
        space.add(self.body, shape)
        self.space = space
        self.steer_angle = 0.0  # [rad] current front wheel angle, CCW positive

    def step(self, steer: float, throttle: float, brake: float, dt: float, substeps: int) -> None:
        """Advance ``dt`` seconds in ``substeps`` sub-steps under a clipped control."""
        p = self.p
        body = self.body
        delta = -steer * p.max_steer  # steer > 0 turns right, i.e. clockwise
        self.steer_angle = delta
        sd, cd = math.sin(delta), math.cos(delta)
        m, inertia = p.mass, self.inertia
        lf, lr = p.lf, p.lr
        # impulse-response matrix of the two axles' lateral velocities (constant per slot)
        k11 = 1.0 / m + (lf * cd) ** 2 / inertia
        k12 = cd / m - lr * lf * cd / inertia
        k22 = 1.0 / m + lr * lr / inertia
        det = k11 * k22 - k12 * k12
        h = dt / substeps
        jmax = self.mu * m * G * 0.5 * h  # [N s] per axle
        traction = throttle * min(p.max_force, self.mu * m * G * 0.5)
        decel = min(brake * p.brake_decel, self.mu * G) + p.rolling * G
        for _ in range(substeps):
            a = body.angle
            c, s = math.cos(a), math.sin(a)
            vx, vy = body.velocity
            w = body.angular_velocity
            u = vx * c + vy * s
            v = -vx * s + vy * c
            # longitudinal
            force = min(traction, throttle * p.max_power / max(abs(u), 1e-3))
            u += force * h / m
            resist = decel * h + p.drag * u * u * h / m
            u = math.copysign(max(abs(u) - resist, 0.0), u)
            # lateral tyre impulses (front along the wheel's lateral axis, rear along the body's)
            vf = -u * sd + (v + w * lf) * cd
            vr = v - w * lr
            jf = (-vf * k22 + vr * k12) / det
            jr = (-vr * k11 + vf * k12) / det
            jf = max(-jmax, min(jmax, jf))
            jr = max(-jmax, min(jmax, jr))
            u += -jf * sd / m
            v += (jf * cd + jr) / m
            w += (jf * lf * cd - jr * lr) / inertia
            body.velocity = (u * c - v * s, u * s + v * c)
            body.angular_velocity = w
            self.space.step(h)

    def state(self) -> tuple[float, float, float, float, float, float]:
        """``(x, y, heading, vx, vy, forward speed)`` in world coordinates [m], [rad], [m/s]."""
        x, y = self.body.position
        a = self.body.angle
        vx, vy = self.body.velocity
        return x, y, a, vx, vy, vx * math.cos(a) + vy * math.sin(a)
