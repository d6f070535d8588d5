"""Gymnasium wrappers for training a policy on a vmorals env (``vmorals policy train``).

The built-in envs' own reward is the 0/1 success flag of their final-state predicate, too sparse to learn from.
:class:`ShapedReward` replaces it by a shaped reward per built-in env, computed from the state after the step
``s'`` and the action ``u`` (angles wrapped to [-pi, pi), ``success`` the env's ``is_success(s')`` as 0/1):

==========  ================================================================================================
pendulum    ``success - (theta^2 + 0.1 omega^2 + 0.01 u^2)``
cartpole    ``success - (theta^2 + 0.5 x^2 + 0.05 theta_dot^2 + 0.05 x_dot^2 + 0.01 u^2)``
acrobot     ``success - ((1 - cos q1) + (1 - cos(q1 + q2)) + 0.01 (q1_dot^2 + q2_dot^2) + 0.01 u^2)``
==========  ================================================================================================

(the acrobot's term is the height the two links' tips lack from upright). An env derived from a built-in one gets
its base's reward, with its own ``is_success``: on ``acrobot-balance`` (success = the tip still above 1 m, and the
episode ends when it is not) that term is a bonus for every step still up, so falling early never pays. Any other
env keeps its own reward (``shaped_reward_of(env)`` is None). :class:`FrameObservation` makes
the rendered frame the observation (``--observations frames``).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np

from .acrobot import AcrobotEnv
from .base import wrap_angle
from .cartpole import CartPoleEnv
from .pendulum import PendulumEnv

__all__ = ["REWARDS", "shaped_reward_of", "ShapedReward", "FrameObservation"]


def _u2(action: np.ndarray) -> float:
    return float(np.sum(np.square(np.asarray(action, dtype=np.float64))))


def pendulum_reward(env: Any, s: np.ndarray, action: np.ndarray) -> float:
    theta, omega = float(wrap_angle(s[0])), float(s[1])
    return float(env.is_success(s)) - (theta ** 2 + 0.1 * omega ** 2 + 0.01 * _u2(action))


def cartpole_reward(env: Any, s: np.ndarray, action: np.ndarray) -> float:
    x, theta, x_dot, theta_dot = float(s[0]), float(wrap_angle(s[1])), float(s[2]), float(s[3])
    cost = theta ** 2 + 0.5 * x ** 2 + 0.05 * theta_dot ** 2 + 0.05 * x_dot ** 2 + 0.01 * _u2(action)
    return float(env.is_success(s)) - cost


def acrobot_reward(env: Any, s: np.ndarray, action: np.ndarray) -> float:
    q1, q2, d1, d2 = (float(v) for v in s[:4])
    cost = (1 - np.cos(q1)) + (1 - np.cos(q1 + q2)) + 0.01 * (d1 ** 2 + d2 ** 2) + 0.01 * _u2(action)
    return float(env.is_success(s)) - float(cost)


#: env class -> reward(env, next_state, action); a subclass gets its nearest base's.
REWARDS: dict[type, Callable[[Any, np.ndarray, np.ndarray], float]] = {
    PendulumEnv: pendulum_reward, CartPoleEnv: cartpole_reward, AcrobotEnv: acrobot_reward,
}


def shaped_reward_of(env: Any) -> Callable[[Any, np.ndarray, np.ndarray], float] | None:
    """The shaped reward of ``env``'s class (or of its nearest built-in base), None for any other env."""
    for klass in type(getattr(env, "unwrapped", env)).__mro__:
        if klass in REWARDS:
            return REWARDS[klass]
    return None


class ShapedReward(gym.Wrapper):
    """Replace the env's reward by its shaped reward (the table above); refuses an env without one."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        fn = shaped_reward_of(env)
        if fn is None:
            raise ValueError(f"{type(env.unwrapped).__name__} has no shaped reward (built-ins: "
                             f"{', '.join(c.__name__ for c in REWARDS)})")
        self._reward = fn

    def step(self, action: Any):
        obs, _, terminated, truncated, info = self.env.step(action)
        state = self.env.unwrapped.get_state()
        return obs, self._reward(self.env.unwrapped, state, action), terminated, truncated, info


class InitialStates(gym.Wrapper):
    """Episodes start where ``draw(seed) -> state`` says (``policy train --init``): episode k's seed is the k-th
    draw of a generator seeded by ``seed``; the env first does its own reset with that seed, then the state is set
    (``reset(options={"state": ...})``, as collect does)."""

    def __init__(self, env: gym.Env, draw: Callable[[int], np.ndarray], seed: int):
        super().__init__(env)
        self._draw = draw
        self._seeds = np.random.default_rng([int(seed), 0x1D17])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        episode_seed = int(self._seeds.integers(2**31 - 1))
        self.env.reset(seed=episode_seed)
        return self.env.reset(seed=episode_seed, options={**(options or {}), "state": self._draw(episode_seed)})


class FrameObservation(gym.ObservationWrapper):
    """The observation is the rendered frame, uint8 (size, size, 3) (the env must render rgb_array)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        size = int(env.unwrapped.size)
        self.observation_space = gym.spaces.Box(0, 255, shape=(size, size, 3), dtype=np.uint8)

    def observation(self, observation: Any) -> np.ndarray:
        return self.env.unwrapped.render()
