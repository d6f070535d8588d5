"""Humanoid: keep a standing posture (dm_control suite ``humanoid``, through the dm-control package).

``HumanoidEnv`` is the envs-by-id adapter ``DmcEnv`` (envs/dmc_env.py) bound to ``humanoid-stand``, with a start
distribution, a success predicate, a default controller (``balance``, controllers/humanoid.py) and a view of its own:

- state: qpos then qvel of the suite's humanoid, named by ``envs.base.mujoco_state_layout``: ``root_x, root_y,
  root_z, root_qw, root_qx, root_qy, root_qz`` (the free root joint: position and unit quaternion), the 21 hinge
  angles, then ``root_vx .. root_vz`` (world frame), ``root_wx .. root_wz`` (body frame) and the hinge rates. Only
  the hinges are angle columns (wrapped; MORALS feeds them as cos/sin); the quaternion entries are plain numbers.
  The observation a controller gets is the state, as for every built-in env (not dm_control's observation dict).
- initial states: the **settled standing posture** (``settled_state``: root at ``stand_z`` m, identity orientation,
  every joint at 0, held by the default ``balance`` controller for ``settle_s`` s on a MjData of its own, then the
  velocities set to 0; computed once per env instance), **tipped rigidly** by a tilt ``~ U(tilt_range)`` rad toward
  a heading ``~ U(-pi, pi)`` (from +x) about the floor point under the centre of the feet, and raised so that its
  lowest point is as high as the settled body's (no foot inside the floor); ``push_range`` (default none) would
  also set it turning about that point. The tilt range was chosen by measurement (docs/environments.md).
- success: still standing at the end: the head higher than ``head_height_min`` m (the final head height is bimodal:
  a fallen body's head ends below 0.3 m, a standing one's near 1.47 m).
- frames: a camera that follows the body's centre of mass (``default_camera``, ``track_body``), so that a standing
  and a fallen body both fit in the frame; the floor and the skybox are not drawn (black background) and
  multisampling is off, which makes a 64 px frame several times cheaper on a CPU renderer. ``--camera`` gives
  another view (the model's ``side`` / ``back`` cameras, or a free camera). Segmentation masks are those of every
  MuJoCo env: every body but the world body (the floor is never in them). Frames smaller than ``min_size`` px are
  refused (collect says why in one line).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from .dmc_env import DmcEnv

__all__ = ["HumanoidEnv", "tip", "lowest_point"]


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def lowest_point(model: Any, data: Any, geoms: np.ndarray) -> float:
    """The lowest z of ``geoms`` (indices; spheres, capsules, ellipsoids, boxes) at the data's kinematics."""
    z = np.inf
    for g in geoms:
        kind, size = int(model.geom_type[g]), model.geom_size[g]
        zc, axis_z = data.geom_xpos[g, 2], data.geom_xmat[g].reshape(3, 3)[2]  # third row: world z in geom frame
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            low = zc - size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            low = zc - size[0] - size[1] * abs(axis_z[2])
        elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            low = zc - float(np.sqrt(np.sum((axis_z * size) ** 2)))
        else:  # a box (or a bound of anything else by its half sizes)
            low = zc - float(np.sum(np.abs(axis_z) * size))
        z = min(z, float(low))
    return z


def tip(state: np.ndarray, tilt: float, heading: float, pivot: np.ndarray) -> np.ndarray:
    """``state`` (a free root joint first: x, y, z, qw .. qz) rotated rigidly by ``tilt`` rad about the horizontal
    axis through the point ``pivot`` that moves the body's top toward ``heading`` (rad from +x); the joint angles and
    the velocities are unchanged (the settled posture's are 0)."""
    axis = np.array([-np.sin(heading), np.cos(heading), 0.0])
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis, float(tilt))
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, q)
    out = np.array(state, dtype=np.float64)
    out[0:3] = pivot + rot.reshape(3, 3) @ (out[0:3] - pivot)
    out[3:7] = _quat_mul(q, out[3:7])
    return out


class HumanoidEnv(DmcEnv):
    """The suite's ``humanoid-stand`` with a standing start tipped by a random tilt, and "still standing" success."""

    domain = "humanoid"
    task = "stand"
    env_name = "humanoid"
    default_controller = "balance"
    default_steps = 200
    signals_termination = False
    control_dt = 0.025  # the suite's control step (5 physics steps of 0.005 s); __init__ reads it from the task
    #: What `vmorals envs` shows for the state (the names come from the model, per instance).
    state_doc: ClassVar[str] = ("root_x, root_y, root_z, root_qw .. root_qz (free joint), 21 hinge angles, "
                                "root_vx .. root_wz, 21 hinge rates")
    render_flags = {"shadow": False, "reflection": False, "skybox": False}
    #: The smallest frame size (collect refuses a smaller --size, collect.check_env_size).
    min_size: ClassVar[int] = 32
    #: Why (collect's one-line refusal of a smaller --size).
    min_size_why: ClassVar[str] = "below 32 px the humanoid is a few pixels wide and its 32 px masks lose the limbs"
    #: Root height of the zero posture with the feet on the floor (m).
    stand_z: ClassVar[float] = 1.2855
    #: Seconds the balance controller holds the zero posture before it counts as settled.
    settle_s: ClassVar[float] = 3.0
    #: The initial tilt's range (rad), drawn uniformly.
    tilt_range: ClassVar[tuple[float, float]] = (0.0, 0.25)
    #: The initial push's range (rad/s of rigid turning about the floor point, toward the tilt), drawn uniformly.
    push_range: ClassVar[tuple[float, float]] = (0.0, 0.0)
    #: Success: the final head height above this (m).
    head_height_min: ClassVar[float] = 1.0
    #: The default view: a free camera's distance, elevation and azimuth (TOML, envs.base.free_camera_spec).
    default_camera: ClassVar[str] = "{distance = 2.6, elevation = -35, azimuth = 135}"
    #: The default view follows the centre of mass of this body's subtree (the root body: the whole humanoid).
    track_body: ClassVar[str] = "torso"

    def __init__(self, render_mode: str | None = None, size: int = 64, camera: str | int | None = None):
        if int(size) < self.min_size:
            raise ValueError(f"size must be at least {self.min_size}, got {size} ({self.min_size_why})")
        super().__init__(render_mode, size, self.default_camera if camera is None else camera)
        self.model.vis.quality.offsamples = 0  # no multisampling: 4x faster frames on a CPU renderer
        self._track = (mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.track_body)
                       if camera is None and self.track_body else -1)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(len(self.state_names),), dtype=np.float64)
        m = self.model
        self._scratch = mujoco.MjData(m)
        self._head = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "head")
        self._feet = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in ("left_foot", "right_foot")])
        self._body_geoms = np.flatnonzero(np.asarray(m.geom_bodyid) != 0)
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._settled: np.ndarray | None = None
        self._settled_low = 0.0
        m.geom_rgba[floor, 3] = 0.0  # the frames show the body only (the floor stays in the physics)

    # ------------------------------------------------------------ initial states
    def settled_state(self) -> np.ndarray:
        """The standing posture after the balance controller held it for settle_s s (velocities set to 0); computed
        once per env, on a MjData of its own (the env's physics is not touched)."""
        if self._settled is None:
            from ..controllers.humanoid import HumanoidBalance

            m, d = self.model, mujoco.MjData(self.model)
            d.qpos[:] = 0.0
            d.qpos[2], d.qpos[3] = self.stand_z, 1.0
            mujoco.mj_forward(m, d)
            ctrl = HumanoidBalance(self)
            n_sub = max(1, int(round(self.control_dt / m.opt.timestep)))
            for _ in range(int(round(self.settle_s / self.control_dt))):
                d.ctrl[:] = ctrl.act(np.concatenate([d.qpos, d.qvel]))
                mujoco.mj_step(m, d, nstep=n_sub)
            state = np.concatenate([d.qpos, np.zeros(m.nv)])
            self._settled = state
            self._settled_low = self._lowest(state)
        return self._settled.copy()

    def _kinematics(self, state: np.ndarray) -> Any:
        d = self._scratch
        d.qpos[:] = np.asarray(state, dtype=np.float64)[:self.model.nq]
        mujoco.mj_kinematics(self.model, d)
        return d

    def _lowest(self, state: np.ndarray) -> float:
        return lowest_point(self.model, self._kinematics(state), self._body_geoms)

    def tilted(self, tilt: float, heading: float, push: float = 0.0) -> np.ndarray:
        """The settled posture tipped rigidly by ``tilt`` rad toward ``heading`` (rad from +x) about the floor point
        under the centre of the feet, raised so that its lowest point is as high as the settled body's; ``push``
        (rad/s) sets the whole body turning rigidly about that point, further toward the heading."""
        settled = self.settled_state()
        feet = self._kinematics(settled).xpos[self._feet].mean(axis=0)
        pivot = np.array([feet[0], feet[1], 0.0])
        state = tip(settled, tilt, heading, pivot)
        state[2] += self._settled_low - self._lowest(state)
        if push:
            nq = self.model.nq
            omega = float(push) * np.array([-np.sin(heading), np.cos(heading), 0.0])  # world frame
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, state[3:7])
            state[nq:nq + 3] = np.cross(omega, state[0:3] - pivot)  # the root's linear velocity (world frame)
            state[nq + 3:nq + 6] = rot.reshape(3, 3).T @ omega  # its angular velocity (body frame)
        return state

    def sample_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        tilt = rng.uniform(*self.tilt_range)
        heading = rng.uniform(-np.pi, np.pi)
        push = rng.uniform(*self.push_range) if self.push_range[1] > self.push_range[0] else self.push_range[0]
        return self.tilted(tilt, heading, push)

    # ------------------------------------------------------------------ outcome
    def head_height(self, state: np.ndarray) -> float:
        """The head's height (m) in ``state``."""
        return float(self._kinematics(state).xpos[self._head, 2])

    def up_angle(self, state: np.ndarray) -> float:
        """The angle (rad) between the torso's up axis and the vertical in ``state``."""
        qw, qx, qy, qz = np.asarray(state, dtype=np.float64)[3:7] / np.linalg.norm(np.asarray(state)[3:7])
        return float(np.arccos(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0)))

    def is_success(self, state: np.ndarray) -> bool:
        return self.head_height(state) > self.head_height_min

    def _cam(self) -> Any:
        """DmcEnv's camera; the default view made a tracking camera (its lookat = the tracked subtree's centre of
        mass at every render)."""
        cam = super()._cam()
        if self._track >= 0 and cam._render_camera.type != mujoco.mjtCamera.mjCAMERA_TRACKING:
            cam._render_camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam._render_camera.trackbodyid = self._track
        return cam

    # ------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """From ``options["state"]`` when given, else from ``sample_initial_state`` seeded by ``seed``; the
        observation is the state."""
        gym.Env.reset(self, seed=seed)
        state = (options or {}).get("state")
        if state is None:
            state = self.sample_initial_state(self.np_random)
        super().reset(seed=seed, options={"state": state})
        return self.get_state(), {}

    def step(self, action):
        _, reward, terminated, truncated, info = super().step(action)
        return self.get_state(), reward, terminated, truncated, info
