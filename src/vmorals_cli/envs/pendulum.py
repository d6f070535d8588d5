"""Pendulum: swing-up/balance of a torque-limited pendulum (1 N·m against up to 4.9 N·m of gravity torque)."""

from __future__ import annotations

import numpy as np

from .base import ControlEnv, wrap_angle

__all__ = ["PendulumEnv"]


class PendulumEnv(ControlEnv):
    """State ``(theta, omega)``: angle from upright (rad, [-pi, pi)), angular velocity (rad/s)."""

    xml_file = "pendulum.xml"
    state_names = ("theta", "omega")
    default_controller = "lqr"
    default_steps = 50
    control_dt = 0.1

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(-0.6, 0.6), rng.uniform(-3.0, 3.0)])

    def is_success(self, state: np.ndarray) -> bool:
        theta, omega = np.asarray(state, dtype=np.float64)[:2]
        return bool(abs(wrap_angle(theta)) < 0.15 and abs(omega) < 0.5)
