"""CartPole: balance the pole upright and bring the cart to the centre of a 2 m rail, with a force limit."""

from __future__ import annotations

import numpy as np

from .base import ControlEnv, wrap_angle

__all__ = ["CartPoleEnv"]


class CartPoleEnv(ControlEnv):
    """State ``(x, theta, x_dot, theta_dot)``: cart position (m), pole angle from upright (rad), their rates."""

    xml_file = "cartpole.xml"
    state_names = ("x", "theta", "x_dot", "theta_dot")
    default_controller = "lqr"
    default_steps = 100
    control_dt = 0.05

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0)])

    def is_success(self, state: np.ndarray) -> bool:
        x, theta, _, theta_dot = np.asarray(state, dtype=np.float64)[:4]
        return bool(abs(x) < 0.2 and abs(wrap_angle(theta)) < 0.2 and abs(theta_dot) < 1.0)
