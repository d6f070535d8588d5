"""A saturated PD controller for vmorals' pendulum: u = clip(-kp*theta - kd*omega, action bounds)."""

from __future__ import annotations

import numpy as np


class PendulumPD:
    uses_frames = False  # state-based; True would pass the rendered frame to act()

    def __init__(self, env, kp: float = 6.0, kd: float = 1.5):
        self.low = np.asarray(env.action_space.low, dtype=np.float64)
        self.high = np.asarray(env.action_space.high, dtype=np.float64)
        self.kp, self.kd = kp, kd

    def reset(self, state):
        pass

    def act(self, obs, frame=None):
        theta = (obs[0] + np.pi) % (2 * np.pi) - np.pi
        return np.clip([-self.kp * theta - self.kd * obs[1]], self.low, self.high).astype(np.float32)
