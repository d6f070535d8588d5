"""``ControlEnv``: a gymnasium ``Env`` over a MuJoCo model, with the vmorals contract (docs/dev/CONTRACTS.md).

The state is ``[qpos, qvel]`` with hinge angles wrapped to [-pi, pi) (``state_names`` gives the order; ``hinges``
marks the hinge joints of qpos, ``angle_mask()`` the angle columns of the whole state); the observation is the
state. One ``step`` holds the action for ``control_dt`` seconds of physics. Frames come from
``mujoco.Renderer`` with the model's fixed ``side`` camera, shadows, reflections and skybox off.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

__all__ = ["ControlEnv", "wrap_angle", "env_angle_mask"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


class ControlEnv(gym.Env):
    """Base class: subclasses set the class attributes and ``sample_initial_state`` / ``is_success``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    #: MJCF file in vmorals_cli/envs/assets/.
    xml_file: ClassVar[str] = ""
    #: Names of the state entries, in order (qpos then qvel).
    state_names: ClassVar[tuple[str, ...]] = ()
    #: Controller used when `--controller` is left out.
    default_controller: ClassVar[str] = ""
    #: Control steps per trajectory when `--steps` is left out.
    default_steps: ClassVar[int] = 100
    #: Seconds of physics per control step (the action is held constant over it).
    control_dt: ClassVar[float] = 0.05
    #: Camera used for the frames.
    camera: ClassVar[str] = "side"
    #: Background colour of the frames (RGB 0-255): what the mask stage separates the system from.
    background_rgb: ClassVar[tuple[int, int, int]] = (0, 0, 0)

    def __init__(self, render_mode: str | None = None, size: int = 64, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if int(size) <= 0:
            raise ValueError(f"size must be positive, got {size}")
        if kwargs:
            raise TypeError(f"{type(self).__name__} got unexpected options {sorted(kwargs)}")
        self.render_mode = render_mode
        self.size = int(size)
        xml = resources.files("vmorals_cli.envs").joinpath("assets", self.xml_file).read_text()
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.n_substeps = max(1, int(round(self.control_dt / self.model.opt.timestep)))
        #: bool over qpos: True where the entry is a hinge angle (wrapped to [-pi, pi) by get_state)
        self.hinges = np.zeros(self.model.nq, dtype=bool)
        for j in range(self.model.njnt):
            if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                self.hinges[self.model.jnt_qposadr[j]] = True
        n = self.model.nq + self.model.nv
        assert len(self.state_names) == n, "state_names must name qpos then qvel"
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        lo, hi = self.model.actuator_ctrlrange.T
        self.action_space = gym.spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        self._renderer: Any = None

    # ------------------------------------------------------------------ state
    def angle_mask(self) -> np.ndarray:
        """bool over the state vector (qpos then qvel): True at the hinge angles, False elsewhere (all of qvel)."""
        return np.concatenate([self.hinges, np.zeros(self.model.nv, dtype=bool)])

    def get_state(self) -> np.ndarray:
        qpos = np.array(self.data.qpos, dtype=np.float64)
        qpos[self.hinges] = wrap_angle(qpos[self.hinges])
        return np.concatenate([qpos, np.array(self.data.qvel, dtype=np.float64)])

    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != self.observation_space.shape[0]:
            raise ValueError(f"state must have {self.observation_space.shape[0]} entries {self.state_names}, got {state.shape[0]}")
        nq = self.model.nq
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = state[:nq]
        self.data.qvel[:] = state[nq:]
        mujoco.mj_forward(self.model, self.data)

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def is_success(self, state: np.ndarray) -> bool:
        raise NotImplementedError

    def reward(self, state: np.ndarray) -> float:
        """1 while the success predicate holds, else 0 (collect uses the label, not the reward)."""
        return float(self.is_success(state))

    # ------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = (options or {}).get("state")
        if state is None:
            state = self.sample_initial_state(self.np_random)
        self.set_state(state)
        return self.get_state(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), self.action_space.low, self.action_space.high)
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        s = self.get_state()
        return s, self.reward(s), False, False, {"success": bool(self.is_success(s))}

    def render(self) -> np.ndarray:
        """The current state as seen by the side camera: uint8 (size, size, 3)."""
        if self._renderer is None:
            vis = self.model.vis.global_
            vis.offwidth = max(vis.offwidth, self.size)
            vis.offheight = max(vis.offheight, self.size)
            self._renderer = mujoco.Renderer(self.model, self.size, self.size)
        r = self._renderer
        r.update_scene(self.data, camera=self.camera)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0
        return r.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def env_angle_mask(env: Any) -> np.ndarray:
    """The angle columns of ``env``'s state: its ``angle_mask()`` when it has one (every ControlEnv), else none (all
    False: an env that does not say which entries are angles gets them treated as plain numbers)."""
    mask = getattr(env, "angle_mask", None)
    if callable(mask):
        return np.asarray(mask(), dtype=bool).reshape(-1)
    n = len(getattr(env, "state_names", ())) or int(np.prod(getattr(env.observation_space, "shape", (0,))))
    return np.zeros(n, dtype=bool)
