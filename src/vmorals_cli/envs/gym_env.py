"""``gym:<id>``: a registered gymnasium MuJoCo environment behind the ControlEnv interface that collect uses.

The gymnasium env is built with ``gymnasium.make(id, render_mode="rgb_array", width=size, height=size)`` (plus
``camera_id`` / ``camera_name`` for ``--camera``), without the passive env checker. What vmorals sees:

- state: MuJoCo's ``qpos`` then ``qvel`` of the env's model (``envs.base.mujoco_state_layout`` names the columns
  after the joints), hinge angles wrapped to [-pi, pi); ``set_state`` writes them and runs ``mj_forward``.
- observation: the env's own observation (what a policy trained on ``gymnasium.make(id)`` expects), not the state.
- ``reset(seed=s)``: the env's own ``reset(seed=s)``, so the initial state is the env's own distribution, seeded.
- ``step``: the env's ``step``; ``terminated`` is passed on (collect's early-termination rule), the time limit's
  ``truncated`` is ignored (a trajectory is as long as ``--steps`` says).
- frames: the env's own ``render()`` (its offscreen MuJoCo renderer and default camera view);
  ``render_segmentation()`` the same view through MuJoCo's segmentation rendering.

Which ids are accepted is decided in ``envs.ids`` (registered, MuJoCo, rgb_array rendering).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from ..errors import PluginError
from .base import EnvById, camera_id, decode_segmentation, free_camera_spec, mujoco_state_layout

__all__ = ["GymEnv"]


class GymEnv(EnvById):
    """Subclassed per id by ``envs.ids.env_class`` (``env_id`` set); built as ``cls(render_mode, size, camera)``."""

    #: The gymnasium id (without the ``gym:`` prefix).
    env_id: ClassVar[str] = ""

    def __init__(self, render_mode: str | None = None, size: int = 64, camera: str | int | None = None):
        self._frames(render_mode, size)
        kwargs: dict[str, Any] = {}
        if render_mode is not None:
            kwargs.update(render_mode="rgb_array", width=self.size, height=self.size)
        self.camera = camera
        spec = free_camera_spec(camera)
        if spec is not None:  # gymnasium's free camera, placed by its default_camera_config
            kwargs.update(camera_id=-1, default_camera_config={
                k: np.asarray(v, dtype=np.float64) if k == "lookat" else v for k, v in spec.items()})
        elif camera is not None:
            text = str(camera).strip()
            kwargs["camera_id" if text.lstrip("-").isdigit() else "camera_name"] = (
                int(text) if text.lstrip("-").isdigit() else text)
        self.env = gym.make(self.env_id, disable_env_checker=True, **kwargs)
        u = self.env.unwrapped
        model, data = getattr(u, "model", None), getattr(u, "data", None)
        if not isinstance(model, mujoco.MjModel) or not isinstance(data, mujoco.MjData):
            self.env.close()
            raise PluginError(not_mujoco_message(self.env_name or f"gym:{self.env_id}"))
        if render_mode is not None and "rgb_array" not in (u.metadata.get("render_modes") or ()):
            self.env.close()
            raise PluginError(no_rgb_message(self.env_name or f"gym:{self.env_id}", u.metadata.get("render_modes")))
        if camera is not None and spec is None:
            camera_id(model, camera, free=True)  # gymnasium falls back to its free camera for an unknown name
        self.model, self.data = model, data
        self.state_names, self.hinges = mujoco_state_layout(model)
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        self.control_dt = float(getattr(u, "dt", model.opt.timestep))
        if render_mode is not None:
            self._fix_view()

    def _fix_view(self) -> None:
        """Make the offscreen viewer now, at the model's reference state: gymnasium points its free camera at the
        median of the geoms' positions when the viewer is made, i.e. at the first frame it renders, so the view (and
        every frame) would depend on which trajectory a process renders first (a resumed collect, a worker)."""
        renderer = getattr(self.env.unwrapped, "mujoco_renderer", None)
        get_viewer = getattr(renderer, "_get_viewer", None)
        if not callable(get_viewer):
            return
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        get_viewer("rgb_array")

    # ------------------------------------------------------------------ state
    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        n, nq = len(self.state_names), self.model.nq
        if state.shape[0] != n:
            raise ValueError(f"state must have {n} entries (qpos then qvel: {', '.join(self.state_names)}), got {state.shape[0]}")
        self.data.qpos[:] = state[:nq]
        self.data.qvel[:] = state[nq:]
        mujoco.mj_forward(self.model, self.data)

    def _observation(self) -> np.ndarray:
        get_obs = getattr(self.env.unwrapped, "_get_obs", None)  # every gymnasium MuJoCo env has one
        return np.asarray(get_obs() if callable(get_obs) else self.get_state())

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """A state from the env's own reset, seeded from ``rng``."""
        self.env.reset(seed=int(rng.integers(2**32)))
        return self.get_state()

    def is_success(self, state: np.ndarray) -> bool:
        raise PluginError(f"{self.env_name} has no built-in success predicate: pass --success (see docs/environments.md)")

    # ------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed)
        state = (options or {}).get("state")
        if state is not None:
            self.set_state(state)
            obs = self._observation()
        return obs, info

    def step(self, action):
        obs, reward, terminated, _truncated, info = self.env.step(action)
        return obs, float(reward), bool(terminated), False, info

    def render(self) -> np.ndarray:
        if self.render_mode is None:
            raise ValueError("render() needs render_mode='rgb_array'")
        frame = np.asarray(self.env.render())
        if frame.shape != (self.size, self.size, 3) or frame.dtype != np.uint8:
            raise PluginError(f"{self.env_name}: render() gave {frame.dtype}{frame.shape}, expected uint8 "
                              f"({self.size}, {self.size}, 3)")
        return frame

    def render_segmentation(self) -> np.ndarray:
        """The view of the last ``render()`` through MuJoCo's segmentation rendering, on the env's own offscreen
        viewer (its camera and scene options): int32 (size, size, 2) of (object id, object type), (-1, -1) where
        nothing is drawn. (gymnasium's own ``segmentation=True`` swaps the two channels, and is not public.)"""
        if self.render_mode is None:
            raise ValueError("render_segmentation() needs render_mode='rgb_array'")
        renderer = getattr(self.env.unwrapped, "mujoco_renderer", None)
        viewer = renderer._get_viewer("rgb_array") if renderer is not None else None
        if viewer is None or not all(hasattr(viewer, a) for a in ("scn", "con", "cam", "vopt", "pert", "viewport")):
            raise PluginError(f"{self.env_name} has no MuJoCo offscreen viewer to render segmentation from")
        viewer.make_context_current()
        scn = viewer.scn
        mujoco.mjv_updateScene(self.model, self.data, viewer.vopt, viewer.pert, viewer.cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        flags = scn.flags.copy()
        scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(viewer.viewport, scn, viewer.con)
        finally:
            np.copyto(scn.flags, flags)
        rgb = np.zeros((viewer.viewport.height, viewer.viewport.width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, viewer.viewport, viewer.con)
        return decode_segmentation(np.flipud(rgb), scn)

    def close(self) -> None:
        env = getattr(self, "env", None)
        if env is not None:
            env.close()
            self.env = None


def not_mujoco_message(name: str) -> str:
    return (f"{name} is not a MuJoCo env: collect supports only MuJoCo envs (the state is MuJoCo's qpos/qvel, which "
            "the MORALS state model and the true-state reference use); record it yourself and bring the frames with "
            "`vmorals import` (images only, no state reference)")


def no_rgb_message(name: str, modes: Any) -> str:
    return (f"{name} has no rgb_array rendering (its render modes: {', '.join(modes or []) or 'none'}): collect needs "
            "frames from the env's offscreen renderer")
