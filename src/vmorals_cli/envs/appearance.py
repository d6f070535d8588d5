"""Shifted renders: the camera pose, the light, the background, the body colours and distractor objects, changed
per trajectory from a generator seeded by the trajectory's own seed (``collect --appearance`` / ``--randomize``).

A spec is a TOML inline table of KINDS, e.g. ``{camera_jitter = 0.05, light = 0.5, background = "texture"}``; a
value is a number (the kind's own unit), or ``"small"`` / ``"large"`` (SIZES), or for ``background`` a level
(BACKGROUNDS). ``parse(text, flag)`` checks it (a one-line UsageError naming the key and its allowed range; NaN,
unknown keys with a "did you mean", wrong types refused) and returns the resolved spec; ``canonical(spec)`` is the
text the dataset's identity keeps.

Modes: ``shift`` (``--appearance``, a test-time shift) draws every kind at exactly its given size, in a random
direction (a camera offset of that length, a hue turned by that much either way, ...); ``randomize``
(``--randomize``, training-time randomisation) draws each kind's size uniformly in [0, given size] (for
``background``: uniformly one of the levels up to the given one, ``none`` included; for ``distractors``: 0 to the
given count), so the data cover the clean renders up to the shift.

``apply(env, spec, mode, seed)`` sets the env's MuJoCo model (and free camera) for one trajectory, before its reset
(the reset's ``mj_forward`` places what moved); every draw starts from the env's original values, kept the first
time (draws never accumulate across trajectories). The states, actions and labels do not change: nothing here
touches the physics (distractors and the backdrop collide with nothing, ``contype = conaffinity = 0``), only what is
drawn. The generator is ``numpy.random.default_rng(SeedSequence([seed, STREAM]))`` of the trajectory's seed
(``collect.trajectory_seed(seed, i)``), so the data do not depend on the worker count.

The backdrop and the distractors are geoms of the world body, never in the segmentation masks of the system
(``base.system_geoms`` leaves out the ``appearance_*`` geoms). The built-in MJCF envs (pendulum, cartpole, acrobot,
acrobot-balance and a ControlEnv plugin) get them from ``build_model`` / ``add_elements`` when their model is built: a
backdrop (a thin box: a renderer bakes a plane's size when it is made), three distractor geoms, a directional light
and the textures, all hidden (geom group 4, zero light) until a spec shows them, so the clean frames are the same
bytes as without them. An env without a backdrop shows its ``floor`` geom as the background (the Humanoid, most
dm_control tasks: a flat colour, or its own texture tinted for checker, gradient and texture); distractors there are
a one-line error, as the camera kinds are for a gym env's own free view. ``render_plate`` renders the view with the
system hidden (collect's background plates).
"""

from __future__ import annotations

import colorsys
import difflib
import math
import re
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ..config import inline_table

__all__ = ["KINDS", "SIZES", "BACKGROUNDS", "MODES", "parse", "canonical", "apply", "add_elements",
           "prepare_model", "build_model", "photo_texture", "appearance_rng", "record", "render_plate", "STREAM"]

#: The generator stream of the appearance draws (apart from the initial state's, which uses the seed itself).
STREAM = 0xA99EA2
#: Modes: which option a spec came from.
MODES = ("shift", "randomize")
#: Background levels, from the clean render up: a flat colour, a checker, a gradient, the photo-like noise texture.
BACKGROUNDS = ("none", "colour", "checker", "gradient", "texture")
#: Distractor geoms an env with the elements has (appearance_distractor_0..).
MAX_DISTRACTORS = 3


@dataclass(frozen=True)
class Kind:
    """One kind of shift: its range (numbers), what "small" and "large" mean, and its unit (for the messages)."""

    low: float
    high: float
    small: Any
    large: Any
    unit: str
    integer: bool = False


#: The kinds a spec may hold (its keys).
KINDS: dict[str, Kind] = {
    "camera_jitter": Kind(0.0, 0.2, 0.02, 0.05, "the camera moved by this fraction of its distance to the scene "
                          "centre (at fovy 45 about 1.2x that share of the frame width)"),
    "camera_rotate": Kind(0.0, 0.3, 0.02, 0.05, "rad, the camera turned about a random axis through itself"),
    "light": Kind(0.0, 1.0, 0.2, 0.6, "light intensity factor 1 +- s, colour tint up to s/2 per channel, a "
                  "directional light of diffuse 0.4 s within 60 s degrees of the view axis"),
    "background": Kind(0, len(BACKGROUNDS) - 1, "colour", "texture", "one of " + ", ".join(BACKGROUNDS)),
    "body": Kind(0.0, 1.0, 0.1, 0.3, "the system's colours: hue turned by s/2 of the colour circle, brightness "
                 "scaled by 1 -+ s/3"),
    "distractors": Kind(0, MAX_DISTRACTORS, 1, MAX_DISTRACTORS, "fixed objects behind the system, touching nothing",
                        integer=True),
}
#: What ``"small"`` and ``"large"`` mean per kind.
SIZES = {k: {"small": v.small, "large": v.large} for k, v in KINDS.items()}

_FORM = 'a TOML table of ' + ", ".join(KINDS) + ', e.g. "{camera_jitter = 0.05, light = 0.5, background = \\"texture\\"}"'


def _usage(msg: str) -> Exception:
    from ..errors import UsageError

    return UsageError(msg)


def parse(text: str | dict[str, Any] | None, flag: str = "--appearance") -> dict[str, Any] | None:
    """The resolved spec of a TOML table, as text or as a table (None for None): {kind: number, or a BACKGROUNDS name}, kinds at 0 / none
    left out. A bad table raises a one-line UsageError naming the key and what it takes."""
    if text is None:
        return None
    if isinstance(text, dict):  # a preset's table (`--set collect.appearance={light = 0.5}`)
        table = text
    else:
        raw = str(text).strip()
        if not raw.startswith("{"):
            raise _usage(f"{flag} {raw!r} must be {_FORM}")
        try:
            table = inline_table(raw, flag, _FORM)
        except ValueError as exc:
            raise _usage(str(exc)) from exc
    spec: dict[str, Any] = {}
    for key, value in table.items():
        kind = KINDS.get(key)
        if kind is None:
            close = difflib.get_close_matches(key, list(KINDS), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise _usage(f"{flag}: unknown key {key!r}{hint}; the keys: {', '.join(KINDS)}")
        v = _value(flag, key, kind, value)
        if v not in (0, "none"):
            spec[key] = v
    return spec


def _value(flag: str, key: str, kind: Kind, value: Any) -> Any:
    if isinstance(value, str) and value in ("small", "large"):
        value = getattr(kind, value)
    if key == "background":
        if value not in BACKGROUNDS:
            raise _usage(f"{flag}: background = {value!r} must be one of {', '.join(BACKGROUNDS)}, small "
                         f"({kind.small}) or large ({kind.large})")
        return value
    allowed = f"allowed: {kind.low:g} to {kind.high:g}, or \"small\" ({kind.small}) or \"large\" ({kind.large}); {kind.unit}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _usage(f"{flag}: {key} = {value!r} must be a number ({allowed})")
    if not math.isfinite(value):
        raise _usage(f"{flag}: {key} must be a finite number, got {value} ({allowed})")
    if kind.integer and not float(value).is_integer():
        raise _usage(f"{flag}: {key} = {value!r} must be a whole number ({allowed})")
    if not kind.low <= value <= kind.high:
        raise _usage(f"{flag}: {key} = {value:g} is out of range ({allowed})")
    return int(value) if kind.integer else float(value)


def canonical(spec: dict[str, Any] | None) -> str | None:
    """The spec as the identity keeps it: a TOML table with the keys in KINDS order (None for no shift)."""
    if not spec:
        return None
    parts = []
    for key in KINDS:
        if key in spec:
            v = spec[key]
            parts.append(f'{key} = "{v}"' if isinstance(v, str) else f"{key} = {v!r}")
    return "{" + ", ".join(parts) + "}"


def record(spec: dict[str, Any], mode: str) -> dict[str, Any]:
    """What the data record keeps of a shift: its mode, its table, the sizes and how each trajectory is seeded."""
    return {"mode": mode, "table": canonical(spec), "sizes": dict(spec),
            "seeding": f"numpy SeedSequence([trajectory_seed(seed, i), {STREAM:#x}]) per trajectory i"}


def appearance_rng(seed: int) -> np.random.Generator:
    """The generator of one trajectory's appearance draws, from its seed (collect.trajectory_seed)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAM]))


# --------------------------------------------------------------------------- the model's elements
#: Names of the elements ``add_elements`` declares.
BACKDROP = "appearance_backdrop"
LIGHT = "appearance_light"
DISTRACTOR = "appearance_distractor_{}"
PHOTOS = 3  # photo-like textures (one drawn per trajectory)
_PHOTO_SIZE = 128
#: The geom group that hides an element (the renderers draw groups 0-2).
HIDDEN_GROUP = 4

_ASSETS = (
    '<texture name="appearance_checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.35 0.35 0.35" width="64" '
    'height="64"/>'
    '<texture name="appearance_gradient" type="2d" builtin="gradient" rgb1="1 1 1" rgb2="0.15 0.15 0.15" width="64" '
    'height="64"/>'
    + "".join(f'<texture name="appearance_photo_{k}" type="2d" builtin="flat" rgb1="0.5 0.5 0.5" '
              f'width="{_PHOTO_SIZE}" height="{_PHOTO_SIZE}"/>' for k in range(PHOTOS))
    + '<material name="appearance_flat" rgba="1 1 1 1" emission="0.4" specular="0" reflectance="0"/>'
    '<material name="appearance_checker" texture="appearance_checker" texrepeat="6 6" rgba="1 1 1 1" emission="0.4" '
    'specular="0" reflectance="0"/>'
    '<material name="appearance_gradient" texture="appearance_gradient" texrepeat="1 1" rgba="1 1 1 1" '
    'emission="0.4" specular="0" reflectance="0"/>'
    + "".join(f'<material name="appearance_photo_{k}" texture="appearance_photo_{k}" texrepeat="1 1" rgba="1 1 1 1" '
              'emission="0.4" specular="0" reflectance="0"/>' for k in range(PHOTOS))
    + '<material name="appearance_distractor" rgba="1 1 1 1" emission="0.5" specular="0" reflectance="0"/>'
)
_BODIES = (
    f'<light name="{LIGHT}" type="directional" pos="0 0 5" dir="0 0 -1" diffuse="0 0 0" specular="0 0 0" '
    'ambient="0 0 0" castshadow="false"/>'
    f'<geom name="{BACKDROP}" type="box" size="0.01 0.01 0.01" pos="0 0 0" group="{HIDDEN_GROUP}" contype="0" '
    'conaffinity="0" material="appearance_flat"/>'
    + "".join(f'<geom name="{DISTRACTOR.format(k)}" type="{t}" size="0.01 0.01 0.01" pos="0 0 0" '
              f'group="{HIDDEN_GROUP}" contype="0" conaffinity="0" material="appearance_distractor"/>'
              for k, t in enumerate(("box", "sphere", "cylinder")))
)


def add_elements(xml: str) -> str:
    """The MJCF with the hidden appearance elements added (textures and materials in <asset>, the light, backdrop
    and distractors at the end of <worldbody>)."""
    if "<asset>" in xml:
        xml = xml.replace("</asset>", _ASSETS + "</asset>", 1)
    else:
        xml = re.sub(r"(<worldbody)", "<asset>" + _ASSETS + r"</asset>\1", xml, count=1)
    i = xml.rfind("</worldbody>")
    return xml[:i] + _BODIES + xml[i:]


def photo_texture(seed: int, size: int = _PHOTO_SIZE) -> np.ndarray:
    """A photo-like texture, uint8 (size, size, 3): 1/f noise (octaves of smoothed random colour, each half the
    scale and 0.6 the weight of the one before) with a few soft colour regions and a fine grain, seeded."""
    import cv2

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), STREAM, 1]))
    img = np.zeros((size, size, 3), np.float32)
    weight = 1.0
    for k in range(1, 7):
        cells = 2 ** k + 1
        noise = rng.random((cells, cells, 3), dtype=np.float32)
        img += weight * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
        weight *= 0.6
    img -= img.min(axis=(0, 1))
    img /= np.maximum(img.max(axis=(0, 1)), 1e-6)
    base = rng.random(3, dtype=np.float32) * 0.6 + 0.2  # a dominant hue, as a scene has
    img = 0.55 * img + 0.45 * base
    img += rng.normal(0.0, 0.03, img.shape).astype(np.float32)  # grain
    return (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)


def build_model(xml: str) -> Any:
    """The MjModel of ``xml`` with the hidden appearance elements (``add_elements``), its photo textures filled in
    and its statistics (centre, extent: the default free camera's view) those of the model without them."""
    plain = mujoco.MjModel.from_xml_string(xml)
    model = mujoco.MjModel.from_xml_string(add_elements(xml))
    for f in ("center", "extent", "meaninertia", "meanmass", "meansize"):
        value = getattr(plain.stat, f)
        if isinstance(value, np.ndarray):
            getattr(model.stat, f)[...] = value
        else:
            setattr(model.stat, f, value)
    for k in [BACKDROP] + [DISTRACTOR.format(i) for i in range(MAX_DISTRACTORS)]:  # placed at run time: mj_kinematics
        model.geom_sameframe[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, k)] = 0  # reads their geom_pos/quat
    prepare_model(model)
    return model


def prepare_model(model: Any) -> None:
    """Fill the photo textures ``add_elements`` declared (before any renderer uploads the model's textures)."""
    for k in range(PHOTOS):
        t = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, f"appearance_photo_{k}")
        if t < 0:
            return
        w, h, c = int(model.tex_width[t]), int(model.tex_height[t]), int(model.tex_nchannel[t])
        img = photo_texture(k, w)[:h, :w, :c]
        adr = int(model.tex_adr[t])
        model.tex_data[adr:adr + w * h * c] = img.reshape(-1)


# --------------------------------------------------------------------------- apply
_MODEL_FIELDS = ("cam_pos", "cam_pos0", "cam_quat", "cam_mat0", "light_pos", "light_dir", "light_diffuse",
                 "light_ambient", "light_specular", "light_active", "geom_rgba", "geom_pos", "geom_quat", "geom_size",
                 "geom_group", "geom_matid", "mat_rgba")
_FREE_FIELDS = ("lookat", "distance", "azimuth", "elevation")


def _gid(model: Any, kind: Any, name: str) -> int:
    return int(mujoco.mj_name2id(model, kind, name))


class _Shifter:
    """The env's original appearance (kept once) and how to set one draw on it."""

    def __init__(self, env: Any):
        self.env = env
        m = self.model = env.model
        self.orig = {f: np.array(getattr(m, f)) for f in _MODEL_FIELDS}
        self.headlight = {f: np.array(getattr(m.vis.headlight, f)) for f in ("ambient", "diffuse", "specular")}
        self.free = self._free_camera()
        self.free_orig = None if self.free is None else {f: np.array(getattr(self.free, f)) for f in _FREE_FIELDS}
        self.cam = self._fixed_camera()
        self.backdrop = _gid(m, mujoco.mjtObj.mjOBJ_GEOM, BACKDROP)
        self.light = _gid(m, mujoco.mjtObj.mjOBJ_LIGHT, LIGHT)
        self.floor = _gid(m, mujoco.mjtObj.mjOBJ_GEOM, "floor") if self.backdrop < 0 else -1
        self.distractors = [g for g in (_gid(m, mujoco.mjtObj.mjOBJ_GEOM, DISTRACTOR.format(k))
                                        for k in range(MAX_DISTRACTORS)) if g >= 0]
        self.materials = {n: _gid(m, mujoco.mjtObj.mjOBJ_MATERIAL, n) for n in
                          ["appearance_flat", "appearance_checker", "appearance_gradient", "appearance_distractor"]
                          + [f"appearance_photo_{k}" for k in range(PHOTOS)]}
        self.view = self._view()
        # the system's colours: its visible geoms' materials (those no world geom shares) or their own rgba
        body = np.asarray(m.geom_bodyid) != 0
        shown = (np.asarray(m.geom_group) < 3) & (np.asarray(m.geom_rgba)[:, 3] > 0)
        matid = np.asarray(m.geom_matid)
        world_mats = set(matid[~body].tolist())
        sys_geoms = np.flatnonzero(body & (shown | (matid >= 0)) & (np.asarray(m.geom_group) < 3))
        self.body_mats = sorted({int(matid[g]) for g in sys_geoms if matid[g] >= 0 and matid[g] not in world_mats})
        self.body_geoms = [int(g) for g in sys_geoms if matid[g] < 0 or matid[g] in world_mats]

    # ---------------------------------------------------------------- cameras
    def _free_camera(self) -> Any:
        env = self.env
        cam = getattr(env, "camera", None)
        if isinstance(cam, mujoco.MjvCamera):  # a ControlEnv's --camera table
            return cam
        if callable(getattr(env, "_cam", None)) and getattr(env, "camera", 0) == -1:  # a DmcEnv's free camera
            return env._cam()._render_camera
        return None

    def _fixed_camera(self) -> int:
        if self.free is not None:
            return -1
        cam = getattr(self.env, "camera", None)
        if cam is None:
            return -1 if self.model.ncam == 0 or hasattr(self.env, "env") else 0  # a gym env: its own free view
        if isinstance(cam, (int, np.integer)) or str(cam).strip().lstrip("-").isdigit():
            return int(cam)
        return _gid(self.model, mujoco.mjtObj.mjOBJ_CAMERA, str(cam))

    def _view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(position, forward, right, up, fovy) of the original camera in the world (None when unknown)."""
        m = self.model
        if self.cam >= 0 and int(m.cam_bodyid[self.cam]) == 0:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, self.orig["cam_quat"][self.cam])
            rot = rot.reshape(3, 3)
            return self.orig["cam_pos"][self.cam].copy(), -rot[:, 2], rot[:, 0], rot[:, 1], float(m.cam_fovy[self.cam])
        if self.free is not None:
            f = self.free_orig
            az, el = math.radians(float(f["azimuth"])), math.radians(float(f["elevation"]))
            fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            right = np.cross(fwd, [0.0, 0.0, 1.0])
            right /= max(np.linalg.norm(right), 1e-9)
            up = np.cross(right, fwd)
            pos = np.asarray(f["lookat"], dtype=np.float64) - fwd * float(f["distance"])
            return pos, fwd, right, up, float(m.vis.global_.fovy)
        return None

    # ---------------------------------------------------------------- one draw
    def restore(self) -> None:
        m = self.model
        for f, v in self.orig.items():
            getattr(m, f)[...] = v
        for f, v in self.headlight.items():
            getattr(m.vis.headlight, f)[...] = v
        if self.free is not None:
            for f, v in self.free_orig.items():
                if f == "lookat":
                    self.free.lookat[:] = v
                else:
                    setattr(self.free, f, float(v))

    def draw(self, spec: dict[str, Any], mode: str, rng: np.random.Generator) -> dict[str, Any]:
        """Set one draw of ``spec``; returns what was drawn (sizes per kind)."""
        drawn: dict[str, Any] = {}
        for key in KINDS:  # a fixed order: the same spec consumes the generator the same way
            if key not in spec:
                continue
            size = spec[key]
            if key == "background":
                top = BACKGROUNDS.index(size)
                level = BACKGROUNDS[int(rng.integers(0, top + 1))] if mode == "randomize" else size
                self._background(level, rng)
                drawn[key] = level
            elif key == "distractors":
                count = int(rng.integers(0, size + 1)) if mode == "randomize" else int(size)
                self._distractors(count, rng)
                drawn[key] = count
            else:
                s = float(rng.uniform(0.0, size)) if mode == "randomize" else float(size)
                getattr(self, "_" + key)(s, rng)
                drawn[key] = round(s, 6)
        return drawn

    def _camera_jitter(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        if self.free is not None:
            if int(self.free.type) == int(mujoco.mjtCamera.mjCAMERA_TRACKING):  # lookat follows the body
                self.free.distance = float(self.free_orig["distance"]) * (1.0 + s * rng.choice([-1.0, 1.0]))
            else:
                self.free.lookat[:] = self.free_orig["lookat"] + s * float(self.free_orig["distance"]) * _unit(rng)
            return
        c = self._need_camera("camera_jitter")
        dist = float(np.linalg.norm(np.asarray(m.stat.center) - self.orig["cam_pos"][c])) or 1.0
        offset = s * dist * _unit(rng)
        m.cam_pos[c] = self.orig["cam_pos"][c] + offset
        m.cam_pos0[c] = self.orig["cam_pos0"][c] + offset

    def _camera_rotate(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        if self.free is not None:
            phi = rng.uniform(0.0, 2 * math.pi)
            self.free.azimuth = float(self.free_orig["azimuth"]) + math.degrees(s * math.cos(phi))
            self.free.elevation = float(self.free_orig["elevation"]) + math.degrees(s * math.sin(phi))
            return
        c = self._need_camera("camera_rotate")
        q = np.zeros(4)
        mujoco.mju_axisAngle2Quat(q, _unit(rng), s)
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, self.orig["cam_quat"][c], q)  # turned about its own axes
        m.cam_quat[c] = out
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, q)
        m.cam_mat0[c] = (self.orig["cam_mat0"][c].reshape(3, 3) @ rot.reshape(3, 3)).reshape(-1)

    def _need_camera(self, key: str) -> int:
        if self.cam < 0:
            raise _usage(f"--appearance {key}: this env renders from its own free view, which cannot be moved here: "
                         "name a camera of its model (--camera NAME) or a free camera table")
        return self.cam

    def _light(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        factor = max(0.1, 1.0 + s * float(rng.choice([-1.0, 1.0])))
        tint = 1.0 + 0.5 * s * _unit(rng)
        for f in ("ambient", "diffuse"):
            getattr(m.vis.headlight, f)[...] = np.clip(self.headlight[f] * factor * tint, 0.0, 1.0)
        others = np.arange(m.nlight) != self.light
        for f in ("light_ambient", "light_diffuse"):
            getattr(m, f)[others] = np.clip(self.orig[f][others] * factor * tint, 0.0, 1.0)
        view = self.view
        fwd = view[1] if view is not None else np.array([0.0, 0.0, -1.0])
        perp = _unit(rng)
        perp -= perp.dot(fwd) * fwd
        perp /= max(np.linalg.norm(perp), 1e-9)
        direction = fwd + math.tan(min(s, 1.0) * math.pi / 3) * perp
        direction /= np.linalg.norm(direction)
        if self.light >= 0:
            m.light_dir[self.light] = direction
            m.light_diffuse[self.light] = np.clip(0.4 * s * tint, 0.0, 1.0)
        else:  # no light of ours: turn the model's directional lights toward the drawn direction
            for li in np.flatnonzero(others & (np.asarray(m.light_type) == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL))):
                m.light_dir[li] = direction

    def _body(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        turn = 0.5 * s * float(rng.choice([-1.0, 1.0]))
        bright = 1.0 - s / 3 * float(rng.choice([-1.0, 1.0]))
        for arr, rows in ((m.mat_rgba, self.body_mats), (m.geom_rgba, self.body_geoms)):
            for r in rows:
                h, sat, v = colorsys.rgb_to_hsv(*[float(x) for x in arr[r, :3]])
                arr[r, :3] = colorsys.hsv_to_rgb((h + turn) % 1.0, sat, min(1.0, v * bright))

    def _background(self, level: str, rng: np.random.Generator) -> None:
        if level == "none":
            return
        m = self.model
        colour = np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.9)))
        if self.backdrop < 0:
            self._floor_background(level, colour, rng)
            return
        if self.view is None:
            raise _usage("--appearance background: the backdrop is placed behind the system as the camera sees it, "
                         "and this env's camera is its own free view: name a camera (--camera NAME)")
        pos, fwd, right, up, fovy = self.view
        depth = float((np.asarray(m.stat.center) - pos).dot(fwd)) + max(0.5, float(m.stat.extent))
        half = depth * math.tan(math.radians(fovy) / 2) * 1.6  # beyond the view, with room for the jitter
        g = self.backdrop
        shift = (rng.uniform(-0.3, 0.3) * right + rng.uniform(-0.3, 0.3) * up) * half if level != "colour" else 0.0
        m.geom_pos[g] = pos + depth * fwd + shift
        m.geom_quat[g] = _frame_quat(right, up, -fwd)  # the plane's normal toward the camera
        m.geom_size[g] = [half * 1.5, half * 1.5, 0.01]
        m.geom_group[g] = 0
        if level == "texture":
            mat = self.materials[f"appearance_photo_{int(rng.integers(PHOTOS))}"]
            rgba = np.append(np.clip(1.0 + 0.25 * _unit(rng), 0.0, 1.0), 1.0)  # a mild tint of the photo
        else:
            mat = self.materials["appearance_" + ("flat" if level == "colour" else level)]
            rgba = np.append(colour, 1.0)
        m.geom_matid[g] = mat
        m.mat_rgba[mat] = rgba

    def _floor_background(self, level: str, colour: np.ndarray, rng: np.random.Generator) -> None:
        """An env without a backdrop (the Humanoid): its floor geom shown, a flat colour (``colour``) or its own
        material tinted (checker, gradient and texture: the model's own floor texture)."""
        m, g = self.model, self.floor
        if g < 0:
            raise _usage("--appearance background: this env has no backdrop or floor geom to show (the built-in "
                         "envs have them)")
        m.geom_rgba[g] = np.append(colour, 1.0)
        if level == "colour":
            m.geom_matid[g] = -1
        elif m.geom_matid[g] >= 0:
            m.mat_rgba[m.geom_matid[g]] = np.append(np.clip(colour + 0.3, 0.0, 1.0), 1.0)

    def _distractors(self, count: int, rng: np.random.Generator) -> None:
        if count == 0:
            return
        m = self.model
        if len(self.distractors) < count or self.view is None:
            raise _usage(f"--appearance distractors = {count}: this env has {len(self.distractors)} distractor geoms "
                         "(pendulum, cartpole, acrobot and acrobot-balance have 3, seen from a model camera)")
        pos, fwd, right, up, fovy = self.view
        depth = float((np.asarray(m.stat.center) - pos).dot(fwd)) + 0.5 * max(0.5, float(m.stat.extent))
        half = depth * math.tan(math.radians(fovy) / 2)
        for g in self.distractors[:count]:
            m.geom_pos[g] = pos + depth * fwd + half * (rng.uniform(-0.8, 0.8) * right + rng.uniform(-0.8, 0.8) * up)
            size = half * rng.uniform(0.05, 0.12)
            m.geom_size[g] = [size, size, size]
            m.geom_matid[g] = -1
            hsv = (rng.uniform(), rng.uniform(0.4, 1.0), rng.uniform(0.5, 1.0))
            m.geom_rgba[g] = np.append(colorsys.hsv_to_rgb(*hsv), 1.0)
            m.geom_group[g] = 0


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / max(np.linalg.norm(v), 1e-12)


def _frame_quat(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).reshape(-1))
    return q


def render_plate(env: Any) -> np.ndarray | None:
    """The env's current view with the system hidden (every geom of a body but the world body moved to the hidden
    group for one render): the background plate of ``mask --method background``; None for an env without a MuJoCo
    ``model`` or RGB frames of its own."""
    model = getattr(env, "model", None)
    if not hasattr(model, "geom_group") or not callable(getattr(env, "render", None)):
        return None
    groups = np.array(model.geom_group)
    try:
        model.geom_group[np.asarray(model.geom_bodyid) != 0] = HIDDEN_GROUP
        plate = np.asarray(env.render(), dtype=np.uint8).copy()
    finally:
        model.geom_group[:] = groups
    return plate if plate.ndim == 3 and plate.shape[2] == 3 else None


def apply(env: Any, spec: dict[str, Any] | None, mode: str, seed: int) -> dict[str, Any]:
    """Set the appearance of trajectory ``seed``'s draw of ``spec`` on ``env`` (an env with a MuJoCo ``model``),
    from its original values; None or {} restores them. Returns what was drawn."""
    shifter = env.__dict__.get("_appearance")
    if shifter is None:
        if not spec:
            return {}
        if not hasattr(getattr(env, "model", None), "geom_rgba"):
            raise _usage("--appearance needs an env with a MuJoCo model (env.model)")
        shifter = env.__dict__["_appearance"] = _Shifter(env)
    shifter.restore()
    if not spec:
        return {}
    return shifter.draw(spec, mode, appearance_rng(seed))
