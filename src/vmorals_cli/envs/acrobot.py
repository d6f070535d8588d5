"""Acrobot: a two-link pendulum actuated at the elbow only, swung up over its shoulder and balanced."""

from __future__ import annotations

import numpy as np

from .base import ControlEnv, wrap_angle

__all__ = ["AcrobotEnv"]


class AcrobotEnv(ControlEnv):
    """State ``(shoulder, elbow, shoulder_dot, elbow_dot)``: shoulder angle from upright, elbow angle relative to
    the upper arm (rad, [-pi, pi)), and their rates (rad/s)."""

    xml_file = "acrobot.xml"
    state_names = ("shoulder", "elbow", "shoulder_dot", "elbow_dot")
    default_controller = "swingup"
    default_steps = 150
    control_dt = 0.05

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)])

    def is_success(self, state: np.ndarray) -> bool:
        q1, q2, d1, d2 = np.asarray(state, dtype=np.float64)[:4]
        return bool(abs(wrap_angle(q1)) < 0.3 and abs(wrap_angle(q2)) < 0.3 and abs(d1) < 1.5 and abs(d2) < 1.5)
