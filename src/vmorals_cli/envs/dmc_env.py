"""``dmc:<domain>-<task>``: a dm_control suite task behind the ControlEnv interface that collect uses.

The task is built once with ``dm_control.suite.load(domain, task, task_kwargs={"random": 0, "time_limit": inf})``
(no time limit: a trajectory is as long as ``--steps`` says). What vmorals sees:

- state: MuJoCo's ``qpos`` then ``qvel`` of the task's physics (``envs.base.mujoco_state_layout`` names the columns
  after the joints), hinge angles wrapped to [-pi, pi); ``set_state`` writes them inside ``physics.reset_context()``
  (which runs ``mj_forward``). Anything else a task randomises at reset (a target's position) is not in the state: it
  comes from the seeded reset.
- observation: the task's observation dict flattened in its own key order (float64), as the usual dm_control gym
  wrappers do.
- ``reset(seed=s)``: the task's random state is replaced by ``numpy.random.RandomState(s)`` and the env reset, so the
  initial state is the task's own distribution (the same as ``suite.load(..., task_kwargs={"random": s})``).
- ``step``: the env's ``step`` (the action held for ``control_timestep()``); a LAST time step (the task's own
  termination, there being no time limit) is ``terminated``.
- frames: ``dm_control.mujoco.Camera`` (the physics' own offscreen renderer) at ``size`` x ``size``, camera 0 unless
  ``--camera`` names another, with shadows and reflections off (about 15x faster on a CPU renderer, and they carry
  nothing about the state); ``render_segmentation()`` the same view through its segmentation rendering.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from ..errors import PluginError
from .base import EnvById, camera_id, free_camera_spec, mujoco_state_layout, place_camera

__all__ = ["DmcEnv", "RENDER_FLAGS"]

#: dm_control render flags overridden for the frames.
RENDER_FLAGS = {"shadow": False, "reflection": False}


class DmcEnv(EnvById):
    """Subclassed per task by ``envs.ids.env_class`` (``domain``, ``task`` set)."""

    domain: ClassVar[str] = ""
    task: ClassVar[str] = ""
    #: dm_control render flags overridden for the frames (a subclass may turn off more, e.g. the skybox).
    render_flags: ClassVar[dict[str, bool]] = RENDER_FLAGS

    def __init__(self, render_mode: str | None = None, size: int = 64, camera: str | int | None = None):
        from dm_control import suite

        self._frames(render_mode, size)
        try:
            self._env = suite.load(self.domain, self.task, task_kwargs={"random": 0, "time_limit": float("inf")})
        except TypeError:  # a task function without a time_limit argument
            self._env = suite.load(self.domain, self.task, task_kwargs={"random": 0})
        self.physics = self._env.physics
        self.model = self.physics.model.ptr
        self.data = self.physics.data.ptr
        vis = self.model.vis.global_  # the offscreen buffer must hold a frame (before the render contexts exist)
        vis.offwidth, vis.offheight = max(vis.offwidth, self.size), max(vis.offheight, self.size)
        self._free = free_camera_spec(camera)
        self.camera = (-1 if self._free is not None else 0 if camera is None and self.model.ncam > 0
                       else camera_id(self.model, -1 if camera is None else camera, free=True))
        self._camera: Any = None
        self.state_names, self.hinges = mujoco_state_layout(self.model)

        spec = self._env.action_spec()
        shape = tuple(spec.shape)
        lo = np.broadcast_to(np.asarray(spec.minimum, dtype=np.float32), shape)
        hi = np.broadcast_to(np.asarray(spec.maximum, dtype=np.float32), shape)
        self.action_space = gym.spaces.Box(lo.copy(), hi.copy(), dtype=np.float32)
        n_obs = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float64)
        self.control_dt = float(self._env.control_timestep())

    # ------------------------------------------------------------------ state
    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        n, nq = len(self.state_names), self.model.nq
        if state.shape[0] != n:
            raise ValueError(f"state must have {n} entries (qpos then qvel: {', '.join(self.state_names)}), got {state.shape[0]}")
        with self.physics.reset_context():
            self.data.qpos[:] = state[:nq]
            self.data.qvel[:] = state[nq:]

    @staticmethod
    def _flat(observation: Any) -> np.ndarray:
        parts = [np.asarray(v, dtype=np.float64).reshape(-1) for v in observation.values()]
        return np.concatenate(parts) if parts else np.zeros(0)

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """A state from the task's own reset, seeded from ``rng``."""
        self.reset(seed=int(rng.integers(2**32)))
        return self.get_state()

    def is_success(self, state: np.ndarray) -> bool:
        raise PluginError(f"{self.env_name} has no built-in success predicate: pass --success (see docs/environments.md)")

    # ------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._env.task._random = np.random.RandomState(int(seed) % 2**32)
        ts = self._env.reset()
        obs = self._flat(ts.observation)
        state = (options or {}).get("state")
        if state is not None:
            self.set_state(state)
            obs = self._flat(self._env.task.get_observation(self.physics))
        return obs, {}

    def step(self, action):
        ts = self._env.step(np.asarray(action, dtype=np.float64))
        return self._flat(ts.observation), float(ts.reward or 0.0), bool(ts.last()), False, {}

    def _cam(self) -> Any:
        if self.render_mode is None:
            raise ValueError("render() needs render_mode='rgb_array'")
        if self._camera is None:
            from dm_control.mujoco import Camera

            self._camera = Camera(self.physics, self.size, self.size, camera_id=self.camera)
            if self._free is not None:
                place_camera(self._camera._render_camera, self._free)
        return self._camera

    def render(self) -> np.ndarray:
        return np.array(self._cam().render(render_flag_overrides=self.render_flags), dtype=np.uint8)

    def render_segmentation(self) -> np.ndarray:
        """The same view through dm_control's segmentation rendering: int32 (size, size, 2) of (object id, object
        type), (-1, -1) where nothing is drawn."""
        return np.array(self._cam().render(segmentation=True), dtype=np.int32)

    def close(self) -> None:
        self._camera = None
        physics = getattr(self, "physics", None)
        if physics is not None:
            physics.free()
            self.physics = None
