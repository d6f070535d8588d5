"""Acrobot: a two-link pendulum actuated at the elbow only, swung up over its shoulder and balanced (``acrobot``), or
caught near upright before it falls (``acrobot-balance``)."""

from __future__ import annotations

import numpy as np

from .base import ControlEnv, wrap_angle

__all__ = ["AcrobotEnv", "AcrobotBalanceEnv", "tip_height"]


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


def tip_height(state: np.ndarray) -> float:
    """Height of the tip above the shoulder (m; both links are 1 m, so 2 upright, -2 hanging)."""
    q1, q2 = np.asarray(state, dtype=np.float64)[:2]
    return float(np.cos(q1) + np.cos(q1 + q2))


class AcrobotBalanceEnv(AcrobotEnv):
    """The acrobot released at rest near upright, to be caught before it falls: the episode ends (``terminated``)
    once the tip drops below :attr:`fall_height` above the shoulder, and a success is a tip still above it at the end
    (with the termination, the same as ``--success alive``). Starts: shoulder and elbow ~ U[-w, w] rad,
    w = :attr:`start_width`, no rates. A controller catches a thin strip of them, where the whole acrobot's centre of
    mass is nearly over the shoulder (docs/environments.md, "Acrobot balance")."""

    default_controller = "sb3:@acrobot_balance_sac"
    default_steps = 100
    #: The tip's height above the shoulder (m) under which the acrobot has fallen.
    fall_height = 1.0
    #: Half-width of the start box (rad): the share a controller catches falls as 1 / width.
    start_width = 0.1
    signals_termination = True

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        w = self.start_width
        return np.array([rng.uniform(-w, w), rng.uniform(-w, w), 0.0, 0.0])

    def is_success(self, state: np.ndarray) -> bool:
        return tip_height(state) >= self.fall_height

    def step(self, action):
        s, r, _, truncated, info = super().step(action)
        return s, r, not info["success"], truncated, info
