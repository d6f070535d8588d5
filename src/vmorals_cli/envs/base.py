"""``ControlEnv``: a gymnasium ``Env`` over a MuJoCo model, with the vmorals contract (docs/dev/CONTRACTS.md).

The state is ``[qpos, qvel]`` with hinge angles wrapped to [-pi, pi) (``state_names`` gives the order; ``hinges``
marks the hinge joints of qpos, ``angle_mask()`` the angle columns of the whole state); the observation is the
state. One ``step`` holds the action for ``control_dt`` seconds of physics. Frames come from
``mujoco.Renderer`` with the model's fixed ``side`` camera, shadows, reflections and skybox off;
``render_segmentation()`` renders the same view through MuJoCo's segmentation rendering (per pixel: object id and
type), from which ``segmentation_mask`` makes the exact mask of the system's geoms (``system_geoms``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from importlib import resources
from typing import Any, ClassVar, Sequence

import gymnasium as gym
import mujoco
import numpy as np

from ..config import inline_table

__all__ = ["ControlEnv", "EnvById", "MujocoState", "check_render_args", "wrap_angle",
           "env_angle_mask", "mujoco_state_layout", "camera_id", "system_geoms",
           "segmentation_mask", "body_names", "decode_segmentation"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def check_render_args(render_mode: str | None, size: int, modes: Sequence[str] = ("rgb_array",)) -> None:
    """The ValueError every env gives for a render mode it does not have or a size that is not positive."""
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {list(modes)} or None, got {render_mode!r}")
    if int(size) <= 0:
        raise ValueError(f"size must be positive, got {size}")


class MujocoState:
    """The state of a MuJoCo model as every vmorals env gives it: ``[qpos, qvel]`` with the hinge angles (``hinges``,
    a bool mask over qpos) wrapped to [-pi, pi). Needs ``self.model``, ``self.data`` and ``self.hinges``."""

    model: Any
    data: Any
    hinges: np.ndarray

    def angle_mask(self) -> np.ndarray:
        """bool over the state vector (qpos then qvel): True at the hinge angles, False elsewhere (all of qvel)."""
        return np.concatenate([self.hinges, np.zeros(self.model.nv, dtype=bool)])

    def get_state(self) -> np.ndarray:
        qpos = np.array(self.data.qpos, dtype=np.float64)
        qpos[self.hinges] = wrap_angle(qpos[self.hinges])
        return np.concatenate([qpos, np.array(self.data.qvel, dtype=np.float64)])


class EnvById(MujocoState, gym.Env):
    """What the envs by id (``gym:<id>`` GymEnv, ``dmc:<domain>-<task>`` DmcEnv) share: rgb_array frames, no
    default controller, 100 steps, early termination recorded; built as ``cls(render_mode, size, camera)``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}
    #: The name as typed (``gym:<id>``, ``dmc:<domain>-<task>``).
    env_name: ClassVar[str] = ""
    default_controller: ClassVar[str] = ""
    default_steps: ClassVar[int] = 100
    #: The env may end an episode early (collect records ``terminated_at``).
    signals_termination: ClassVar[bool] = True

    def _frames(self, render_mode: str | None, size: int) -> None:
        """Check and keep the render arguments."""
        check_render_args(render_mode, size)
        self.size = int(size)
        self.render_mode = render_mode


class ControlEnv(MujocoState, gym.Env):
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
    #: Add the hidden backdrop, distractors, light and textures of `collect --appearance` to the model
    #: (envs/appearance.add_elements); the clean frames are the same with or without them.
    appearance_elements: ClassVar[bool] = True

    def __init__(self, render_mode: str | None = None, size: int = 64, camera: str | int | None = None, **kwargs: Any):
        check_render_args(render_mode, size, self.metadata["render_modes"])
        if kwargs:
            raise TypeError(f"{type(self).__name__} got unexpected options {sorted(kwargs)}")
        self.render_mode = render_mode
        self.size = int(size)
        xml = resources.files("vmorals_cli.envs").joinpath("assets", self.xml_file).read_text()
        if self.appearance_elements:  # hidden until `collect --appearance` shows them (envs/appearance.py)
            from .appearance import build_model

            self.model = build_model(xml)
        else:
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
        if camera is not None:  # `collect --camera`: another camera of the model (name or id), or a free camera
            spec = free_camera_spec(camera)
            self.camera = camera_id(self.model, camera) if spec is None else free_camera(self.model, spec)
        self._renderer: Any = None

    # ------------------------------------------------------------------ state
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

    def _scene(self) -> Any:
        """The renderer (built once) with the current state's scene from the side camera, shadows, reflections and
        skybox off."""
        if self._renderer is None:
            vis = self.model.vis.global_
            vis.offwidth = max(vis.offwidth, self.size)
            vis.offheight = max(vis.offheight, self.size)
            self._renderer = mujoco.Renderer(self.model, self.size, self.size)
        r = self._renderer
        r.update_scene(self.data, camera=self.camera)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0
        return r

    def render(self) -> np.ndarray:
        """The current state as seen by the side camera: uint8 (size, size, 3)."""
        return self._scene().render().copy()

    def render_segmentation(self) -> np.ndarray:
        """The same view through MuJoCo's segmentation rendering: int32 (size, size, 2) of (object id, object type)
        per pixel, (-1, -1) where nothing is drawn. The RGB frames do not change by it (the renderer's flags are
        restored after each render)."""
        r = self._scene()
        r.enable_segmentation_rendering()
        try:
            return r.render().copy()
        finally:
            r.disable_segmentation_rendering()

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


def mujoco_state_layout(model: Any) -> tuple[tuple[str, ...], np.ndarray]:
    """(state names, hinge mask over qpos) of a MuJoCo model's state ``[qpos, qvel]``, named after its joints: a hinge
    or slide joint ``j`` gives ``j`` in qpos and ``j_dot`` in qvel; a ball joint ``j_qw .. j_qz`` and ``j_wx .. j_wz``;
    a free joint ``j_x, j_y, j_z, j_qw .. j_qz`` and ``j_vx .. j_vz, j_wx .. j_wz``; an unnamed joint is ``joint<i>``.
    Where joints do not cover qpos/qvel (never in a valid model) the rest is ``qpos<i>`` / ``qvel<i>``."""
    qpos = [f"qpos{i}" for i in range(model.nq)]
    qvel = [f"qvel{i}" for i in range(model.nv)]
    hinges = np.zeros(model.nq, dtype=bool)
    for j in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        kind, pa, va = int(model.jnt_type[j]), int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            pos = [f"{name}_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
            vel = [f"{name}_{c}" for c in ("vx", "vy", "vz", "wx", "wy", "wz")]
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            pos = [f"{name}_{c}" for c in ("qw", "qx", "qy", "qz")]
            vel = [f"{name}_{c}" for c in ("wx", "wy", "wz")]
        else:
            pos, vel = [name], [f"{name}_dot"]
            hinges[pa] = kind == mujoco.mjtJoint.mjJNT_HINGE
        qpos[pa:pa + len(pos)] = pos
        qvel[va:va + len(vel)] = vel
    return tuple(qpos + qvel), hinges


#: The fields of a free camera's placement (``--camera "{distance = 2.2, lookat = [0, 0, 0.6]}"``), as in MuJoCo's
#: ``mjvCamera`` and gymnasium's ``default_camera_config``, and how many numbers each takes.
FREE_CAMERA_FIELDS = {"distance": 1, "azimuth": 1, "elevation": 1, "lookat": 3}


def free_camera_spec(camera: str | int | None) -> dict[str, Any] | None:
    """The placement of a free camera when ``camera`` is a TOML inline table of FREE_CAMERA_FIELDS (``{distance =
    2.2, lookat = [0, 0, 0.6], elevation = -5, azimuth = 90}``; a field left out keeps the model's default free
    view), else None (a camera name or id). A bad table raises a one-line ValueError."""
    text = "" if camera is None else str(camera).strip()
    if not text.startswith("{"):
        return None
    form = ("a free camera is a table of " + ", ".join(FREE_CAMERA_FIELDS)
            + ', e.g. "{distance = 2.2, lookat = [0, 0, 0.6], elevation = 0}"')
    table = inline_table(text, "--camera", form)
    spec: dict[str, Any] = {}
    for key, value in table.items():
        n = FREE_CAMERA_FIELDS.get(key)
        values = value if isinstance(value, list) else [value]
        if n is None or len(values) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                     and np.isfinite(v) for v in values):
            raise ValueError(f"--camera {text!r}: bad field {key} = {value!r}: {form}")
        spec[key] = tuple(float(v) for v in values) if n > 1 else float(values[0])
    if spec.get("distance", 1.0) <= 0:
        raise ValueError(f"--camera {text!r}: distance must be positive")
    return spec


def free_camera(model: Any, spec: dict[str, Any]) -> Any:
    """A free ``mujoco.MjvCamera`` of ``model`` (its default free view) placed as ``spec`` says."""
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    place_camera(cam, spec)
    return cam


def place_camera(cam: Any, spec: dict[str, Any]) -> None:
    """Set the fields ``spec`` gives on an mjvCamera (gymnasium's and dm_control's included)."""
    for key, value in spec.items():
        if key == "lookat":
            cam.lookat[:] = value
        else:
            setattr(cam, key, value)


def camera_id(model: Any, camera: str | int, free: bool = False) -> int:
    """The id of ``camera`` (a name, or an id as an int or a string of digits) in ``model``; ``free`` allows -1 (the
    free camera). An unknown one raises a one-line ValueError naming the model's cameras."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or str(i) for i in range(model.ncam)]
    listed = ", ".join(f"{i} ({n})" for i, n in enumerate(names)) or "none"
    lowest = -1 if free else 0
    text = str(camera).strip()
    if text.lstrip("-").isdigit():
        i = int(text)
        if not lowest <= i < model.ncam:
            raise ValueError(f"camera id {i} is out of range (cameras: {listed}" + ("; -1 = the free camera" if free else "") + ")")
        return i
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, text)
    if i < 0:
        raise ValueError(f"no camera named {text!r} (cameras: {listed})")
    return int(i)


def body_names(model: Any) -> list[str]:
    """The names of a MuJoCo model's bodies (``body<i>`` for an unnamed one), by id (0 = the world body)."""
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or f"body{i}" for i in range(model.nbody)]


def system_geoms(model: Any, bodies: Sequence[str] | None = None) -> np.ndarray:
    """bool over the model's geoms: True at the geoms of ``bodies`` (names; exactly those bodies, not their
    children), by default of every body but the world body (the moving system: the floor, walls and anything else
    fixed in the worldbody are left out). An unknown name raises a one-line ValueError naming the bodies."""
    body_of = np.asarray(model.geom_bodyid, dtype=np.int64)
    # the backdrop and distractors of `collect --appearance` (world geoms named appearance_*) are never the system
    shown = np.array([not (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("appearance_")
                      for g in range(model.ngeom)], dtype=bool)
    if bodies is None:
        return (body_of != 0) & shown
    names = body_names(model)
    unknown = [b for b in bodies if b not in names]
    if unknown:
        raise ValueError(f"no body named {', '.join(map(repr, unknown))} (bodies: {', '.join(names)})")
    return np.isin(body_of, [names.index(b) for b in bodies]) & shown


def segmentation_mask(seg: np.ndarray, geoms: np.ndarray) -> np.ndarray:
    """bool (H, W) from a segmentation render (H, W, 2) of (object id, object type): True where a pixel shows one
    of the ``geoms`` (bool over the model's geoms)."""
    seg = np.asarray(seg)
    ids, types = seg[..., 0], seg[..., 1]
    is_geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0) & (ids < len(geoms))
    return is_geom & np.asarray(geoms, dtype=bool)[np.where(is_geom, ids, 0)]


def decode_segmentation(rgb: np.ndarray, scene: Any) -> np.ndarray:
    """(H, W, 2) int32 of (object id, object type) from a frame rendered with ``mjRND_SEGMENT`` and
    ``mjRND_IDCOLOR`` (uint8 (H, W, 3), top row first) of ``scene`` (an ``mjvScene``), as
    ``mujoco.Renderer.render`` decodes it; (-1, -1) for the background."""
    rgb = np.asarray(rgb, dtype=np.uint32)
    segid = rgb[..., 0] + rgb[..., 1] * (1 << 8) + rgb[..., 2] * (1 << 16)
    table = np.full((scene.ngeom + 1, 2), -1, dtype=np.int32)
    for g in scene.geoms[:scene.ngeom]:
        if g.segid != -1:
            table[g.segid + 1] = (g.objid, g.objtype)
    return table[np.where(segid <= scene.ngeom, segid, 0)]
