"""The ``collect`` stage: roll out a controller in an environment from seeded initial states and store, per
trajectory, the rendered frames, true states, actions, success label and seed (``data/traj_NNNNN.npz``).

Trajectory ``i`` starts from a state drawn with the seed ``trajectory_seed(cfg.seed, i)``, so the dataset does
not depend on the number of workers or on the order they finish in. Files are written atomically one trajectory at
a time: an interrupted collect keeps what it finished, and re-running the same command resumes (a corrupt file
already there is reported and collected again). The parameters of the dataset being built are kept in
``data/.collect.json`` from the start, so a different collect into the same project is refused instead of mixed.

The controller is built as ``factory(env, **cfg.controller_options)`` (``factory(env)`` without options); the
options are part of the dataset's identity, as the controller's name is. ``--controller sb3:PATH`` is a
stable-baselines3 policy (controllers/sb3.py, read without unpickling); the sha256 of the files it reads is part of
the identity too (``controller_files``), and the record lists them as ``sources``, so a changed policy marks the data
and every later stage stale. The rollouts run through an executor (``executors.make_executor(workers, backend,
address)``; ``--backend ray``: Ray actors, which return each trajectory file's bytes for this process to write,
docs/scale.md; the backend is not part of the identity); the data stage record names the state columns
(``state_names``) and marks the angles among them (``angles``).

Environments by id (``gym:<id>``, ``dmc:<domain>-<task>``, envs.ids) go through the same loop. ``--init
module:fn`` draws the initial state as ``fn(numpy.random.default_rng(seed_i), env)`` (after the env's own seeded
reset) instead of the env's own distribution. Early termination (an env whose ``step`` says ``terminated``): the
trajectory keeps its ``steps + 1`` frames; from the state the terminating step produced on, the last frame and state
are repeated, no action is applied (the action rows are 0) and the controller is not called; the file records
``terminated_at``, the index of that state. The label is ``--success`` (success.py) when given, else the env's own
``is_success(final state)``. For a predicate of the final state, the record's figure ``success_held`` is the share of
successes that stay in the goal (success.held_fraction), with a one-line note when it is low.

Segmentation masks (``--segmentation``, on by default): with each frame, the env's ``render_segmentation()`` (MuJoCo's
segmentation rendering of the same view) gives the exact mask of the system: the pixels showing a geom of the bodies
``--mask-bodies`` names, by default of every body but the world body (so the floor, sky, walls and anything else
fixed in the worldbody are left out). It is stored as the ``segmentation`` array of the trajectory file (the frames
are the same with or without it), and the data record's ``segmentation`` entry says it was recorded for every
trajectory; ``mask --method auto`` then uses it. An env without ``render_segmentation`` records none.

Shifted renders (``--appearance TABLE``, a test-time shift; ``--randomize TABLE``, randomised training data): each
trajectory's camera, light, background, body colours and distractors are drawn from its own seed before its reset
(envs/appearance.py); the states are those of the clean renders. The table is part of the identity and the data
record's ``appearance`` entry.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import platform
import shutil
import time
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any, List

import numpy as np

from . import callbacks as _callbacks
from . import registry
from .callbacks import Callbacks
from .data import (Trajectory, has_plate, has_segmentation, load_label, load_states, load_terminated_at, load_trajectory,
                   save_trajectory, trajectory_bytes)
from .config import check_finite, check_range, option, parse_value
from .controllers import sb3
from .envs import appearance
from .errors import DataError, PluginError, UsageError, VmoralsError
from .executors import address_option, backend_option, check_backend, make_executor
from .fileio import atomic_write_bytes, atomic_write_json, file_hash, kill_point, read_json
from .project import Project
from .success import check_spec, held_fraction, held_warning, make_predicate, rules_text, state_predicate, trajectory_view

__all__ = [
    "CollectConfig", "run", "trajectory_seed", "rollout", "make_env", "make_controller", "env_scope",
    "parse_controller_options", "segmentation_geoms", "check_env_size", "shift_of",
]

#: What makes a dataset: a collect that differs in one of these is another dataset (refused without --force).
IDENTITY_KEYS = ("env", "controller", "controller_options", "controller_files", "steps", "size", "seed", "camera",
                 "init", "success", "mask_bodies", "code_files", "appearance", "randomize")
#: Identity keys that are left out of a dataset's description when unset (None: the env's own default; a record made
#: before the key existed reads None too).
OPTIONAL_KEYS = ("camera", "init", "success", "mask_bodies", "appearance", "randomize")
#: The largest |value| an --init state may hold (MuJoCo treats 1e10 as "huge" and resets the simulation).
MAX_STATE = 1e6
#: The smallest frame size: the built-in systems are 1-2 px wide below it and the masks come out empty.
MIN_SIZE = 8


@dataclass
class CollectConfig:
    env: str = option("pendulum", "Environment name (entry point in `vmorals.envs`, see `vmorals envs`), an env by "
                      "id (gym:InvertedDoublePendulum-v5, dmc:cartpole-balance) or package.module:Class.", "--env",
                      "-e")
    controller: str | None = option(None, "Controller name for that env (see `vmorals controllers`) or "
                                    "package.module:attr.", "--controller", "-c", show_default="the env's default")
    controller_options: dict[str, Any] = option(
        MISSING, "An option of the controller factory, called as factory(env, **options) (repeatable; the value is "
        "read as TOML: 0.5, [1, 0.8], false), e.g. cutoff=0.5. Part of the dataset's identity. See `vmorals "
        "controllers`.", "--controller-option", default_factory=dict, typed=List[str], metavar="KEY=VALUE",
        parse=lambda pairs: parse_controller_options(pairs))
    n: int = option(200, "Number of trajectories.", "-n", "--n")
    steps: int | None = option(None, "Control steps per trajectory (frames = steps + 1).", "--steps",
                               show_default="the env's default")
    size: int = option(64, "Frame size in pixels (square).", "--size")
    workers: int = option(1, "Worker processes (each builds its env and renderer once); with --backend ray, Ray "
                          "actors (one CPU each).", "--workers", "-w")
    backend: str = backend_option()
    address: str | None = address_option()
    seed: int = option(0, "Base seed of the initial states: trajectory i's is drawn from a seed derived from "
                       "(seed, i).", "--seed")
    camera: str | None = option(None, "Camera of the env's MuJoCo model to render from, by name or id (-1: the free "
                                "camera of a gym: env), or a free camera placed by a TOML table, e.g. \"{distance = "
                                "2.2, lookat = [0, 0, 0.6], elevation = 0, azimuth = 90}\".", "--camera",
                                show_default="the env's default")
    init: str | None = option(None, "Initial states from package.module:fn, called as fn(rng, env) -> state (qpos "
                              "then qvel), rng seeded per trajectory.", "--init", show_default="the env's own reset")
    success: str | None = option(None, "Success predicate: alive (never terminated), upright:<joint>[:<tol>] (the "
                                 "hinge's final angle within tol, default 0.2 rad, of 0) or package.module:fn "
                                 "(fn(final_state), or fn(trajectory) with a parameter named trajectory; returns a "
                                 "bool). Required for gym:/dmc: envs.", "--success",
                                 show_default="the env's own is_success")
    appearance: str | dict[str, Any] | None = option(None, "Shifted renders (a test-time shift): a TOML table of camera_jitter, "
                                    "camera_rotate, light, background, body, distractors, each drawn per trajectory at "
                                    "exactly its size (a number, or small / large), e.g. \"{camera_jitter = 0.05, light "
                                    "= 0.5, background = 'texture'}\"; docs/environments.md. Part of the dataset's "
                                    "identity.", "--appearance", metavar="TABLE", show_default="clean renders",
                                    parse=str)
    randomize: str | dict[str, Any] | None = option(None, "Randomised renders for training data: the same table as --appearance, each "
                                   "size drawn per trajectory from 0 up to the one given.", "--randomize",
                                   metavar="TABLE", show_default="clean renders", parse=str)
    segmentation: bool = option(True, "Record the exact mask of the system with every frame (MuJoCo segmentation "
                                "rendering, a second render per frame); `mask` uses it by default.",
                                "--segmentation/--no-segmentation")
    plate: bool = option(True, "Record a background plate with every trajectory: its first view with the system "
                         "hidden (the empty scene a fixed camera sees); `mask --method background` uses it.",
                         "--plate/--no-plate")
    mask_bodies: str | None = option(None, "Bodies of the env's MuJoCo model whose geoms make the segmentation masks, "
                                     "comma-separated names (exactly these bodies, not their children).",
                                     "--mask-bodies", show_default="every body but the world body")
    force: bool = option(False, "Replace an existing dataset made with other parameters (otherwise refused).",
                         "--force")
    controller_files: dict[str, str] = option(
        MISSING, "The files the controller reads (an sb3: policy, its sidecar, an obs_norm file) -> sha256, filled in "
        "by resolved(): part of the dataset's identity.", default_factory=dict, cli=False)
    code_files: dict[str, str] = option(
        MISSING, "The source files of the user's --init, --success and module:attr controller -> sha256, filled in "
        "by resolved(): part of the dataset's identity (an edited function makes another dataset).",
        default_factory=dict, cli=False)

    def check(self) -> None:
        """Raise a one-line UsageError (PluginError for an env that does not load) for a bad value; changes
        nothing."""
        check_finite(self)
        if self.n <= 0:
            raise UsageError(f"-n must be positive, got {self.n}")
        if self.steps is not None and self.steps <= 0:
            raise UsageError(f"--steps must be positive, got {self.steps}")
        if self.size <= 0:
            raise UsageError(f"--size must be positive, got {self.size}")
        check_range(self, "size", MIN_SIZE, 1024, f"below {MIN_SIZE} px the masks of the system are mostly empty")
        check_range(self, "n", 1, 1_000_000)
        check_range(self, "steps", 1, 100_000)
        check_backend(self)
        check_range(self, "seed", 0, None)
        if not isinstance(self.controller_options, dict) or not all(isinstance(k, str) for k in self.controller_options):
            raise UsageError(f"controller_options must be a table of named options, got {self.controller_options!r}")
        for name in ("camera", "init", "success", "mask_bodies"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value.strip()):
                raise UsageError(f"--{name} must be a non-empty string, got {value!r}")
        if self.mask_bodies is not None:
            if not self.segmentation:
                raise UsageError("--mask-bodies chooses the bodies of the segmentation masks: leave it out with "
                                 "--no-segmentation")
            if not all(b.strip() for b in self.mask_bodies.split(",")):
                raise UsageError(f"--mask-bodies {self.mask_bodies!r} must be comma-separated body names, e.g. cart,pole")
        check_init_success(self.env, self.init, self.success)
        if self.appearance is not None and self.randomize is not None:
            raise UsageError("--appearance (one shift of the given sizes) and --randomize (sizes drawn up to them) are "
                             "two uses of one table: give one of them")
        shift_of(self)
        self._check_camera_and_policy()
        check_env_size(self.env, self.size)
        if self.resolved().controller is None:
            names = ", ".join(sorted(registry.controller_names(env_scope(self.env)))) or "none registered"
            raise UsageError(f"environment {self.env!r} has no default controller: pass --controller ({names}, or "
                             "sb3:POLICY.zip or package.module:attr)")

    def _check_camera_and_policy(self) -> None:
        """A free camera's table (finite numbers, known fields) and an ``sb3:`` policy file (there, a
        stable-baselines3 zip within the bounds), checked here so that `vmorals run --dry-run` sees them too."""
        from .envs.base import free_camera_spec

        try:
            free_camera_spec(self.camera)
        except ValueError as exc:
            raise UsageError(str(exc).splitlines()[0]) from exc
        if (self.controller or "").startswith(sb3.SCHEME):
            path = self.controller[len(sb3.SCHEME):]
            if not path.strip():
                raise UsageError(f"--controller {self.controller!r} names no policy: give sb3:PATH.zip (the .zip "
                                 "stable-baselines3 saved) or sb3:@NAME (a shipped policy, `vmorals controllers`)")
            options = self.controller_options
            sb3.read_spec(sb3.policy_path(path), algo=str(options.get("algo") or ""), net_arch=options.get("net_arch"))

    def resolved(self) -> CollectConfig:
        """A copy with the env's defaults filled in: its default controller and default steps (the controller
        stays None for an env without one: `check` refuses it)."""
        cls = registry.load(registry.ENV_GROUP, self.env)
        controller = self.controller or getattr(cls, "default_controller", "") or None
        steps = self.steps if self.steps is not None else int(getattr(cls, "default_steps", 100))
        files = {str(p): file_hash(p) for p in controller_sources(controller, self.controller_options)}
        bodies = None if self.mask_bodies is None else ",".join(b.strip() for b in self.mask_bodies.split(","))
        shifts = {k: appearance.canonical(appearance.parse(getattr(self, k), "--" + k))
                  for k in ("appearance", "randomize")}
        code = {str(p): file_hash(p) for p in
                dict.fromkeys(filter(None, map(registry.spec_source, (self.init, self.success, controller))))}
        return dataclasses.replace(self, controller=controller, steps=steps, controller_files=files, mask_bodies=bodies,
                                   code_files=code, **shifts)


def shift_of(cfg: CollectConfig) -> tuple[dict[str, Any], str] | None:
    """(spec, mode) of ``--appearance`` (mode shift) or ``--randomize`` (mode randomize), None for clean renders; a
    bad table is a one-line UsageError (envs/appearance.py)."""
    for name, mode in (("appearance", "shift"), ("randomize", "randomize")):
        spec = appearance.parse(getattr(cfg, name), "--" + name)
        if spec:
            return spec, mode
    return None


def check_init_success(env: str, init: str | None, success: str | None, need_success: bool = True) -> None:
    """One-line UsageErrors for ``--init`` / ``--success`` specs (collect's and policy train's): the success spec's
    form, the init's ``package.module:fn`` form, and an env by id without ``--success`` (when one is needed)."""
    check_spec(success)
    if init is not None and not all(init.partition(":")[::2]):
        raise UsageError(f"--init {init!r} must look like package.module:fn")
    if need_success and registry.is_env_id(env) and success is None:
        raise UsageError(f"environment {env!r} has no built-in success: pass --success ({rules_text()}; "
                         "docs/environments.md)")


def check_env_size(env: str, size: int) -> None:
    """A one-line UsageError when ``size`` is below the env class's own ``min_size`` (with its ``min_size_why``);
    an env without one takes collect's MIN_SIZE."""
    cls = registry.load(registry.ENV_GROUP, env)
    low = int(getattr(cls, "min_size", MIN_SIZE))
    if size < low:
        why = getattr(cls, "min_size_why", "") or f"the smallest frame size of environment {env!r}"
        raise UsageError(f"--size must be at least {low} for environment {env!r}, got {size} ({why})")


def trajectory_seed(seed: int, index: int) -> int:
    """The seed of trajectory ``index``'s initial state: independent of worker count and order."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


def make_env(name: str, size: int, camera: str | None = None) -> Any:
    """``cls(render_mode="rgb_array", size=size)`` (and ``camera=`` when one is given), checked for the contract."""
    cls = registry.load(registry.ENV_GROUP, name)
    try:
        env = cls(render_mode="rgb_array", size=size, **({"camera": camera} if camera is not None else {}))
    except VmoralsError:
        raise
    except Exception as exc:
        raise PluginError(f"environment {name!r} failed to build: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
    for attr in ("get_state", "set_state", "sample_initial_state", "is_success", "render"):
        if not callable(getattr(env, attr, None)):
            raise PluginError(f"environment {name!r} has no {attr}(): see docs/environments.md for the env contract")
    return env


def env_scope(env_name: str) -> str:
    """The name controllers are registered under for this env: its own, or for a ``module:Class`` spec the
    registered env it derives from (a subclass of PendulumEnv gets the pendulum controllers)."""
    if ":" not in env_name or registry.is_env_id(env_name):
        return env_name
    cls = registry.load(registry.ENV_GROUP, env_name)
    best, best_depth = env_name, -1
    for name, entry in registry.entries(registry.ENV_GROUP).items():
        try:
            base = registry.load_spec(entry.value, "environment")
        except PluginError:
            continue
        if isinstance(base, type) and isinstance(cls, type) and issubclass(cls, base) and len(base.__mro__) > best_depth:
            best, best_depth = name, len(base.__mro__)
    return best


def parse_controller_options(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (``--controller-option``) -> options; a value is read as TOML (``0.5``, ``[1, 0.8]``,
    ``false``, ``"x"``), else kept as the string."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, eq, raw = pair.partition("=")
        key = key.strip()
        if not eq or not key.isidentifier():
            raise UsageError(f"--controller-option {pair!r} must look like KEY=VALUE (e.g. cutoff=0.5)")
        options[key] = parse_value(raw)
    return options


def _check_options(name: str, factory: Any, options: dict[str, Any]) -> None:
    """Options the factory's signature does not take -> one line naming them and the ones it does take."""
    accepted, more = registry.option_names(factory)
    unknown = [k for k in options if k not in accepted]
    if unknown and not more:
        listed = ", ".join(accepted) or "none"
        raise PluginError(f"controller {name!r} has no option {', '.join(map(repr, unknown))} (its options: {listed})")


def controller_sources(name: str | None, options: dict[str, Any]) -> list[Path]:
    """The files a controller reads (for ``sb3:PATH``: the policy zip, its sidecar, an obs_norm file); [] for a
    registered or module:attr controller. A missing policy file is a one-line DataError."""
    if not (name or "").startswith(sb3.SCHEME):
        return []
    files = sb3.source_files(name[len(sb3.SCHEME):], options)
    for p in files:
        if not p.is_file():
            raise DataError(f"{'policy' if p == files[0] else 'controller'} file {p} not found (from --controller "
                            f"{name}): give the path of the .zip stable-baselines3 saved, or train one with "
                            "`vmorals policy train`")
    return files


def make_controller(name: str, env_name: str, env: Any, options: dict[str, Any] | None = None) -> Any:
    """``factory(env, **options)`` (``factory(env)`` without options), checked for ``act``; ``sb3:PATH`` is a
    stable-baselines3 policy read without unpickling (controllers/sb3.py)."""
    if name.startswith(sb3.SCHEME):
        factory = sb3.factory(name[len(sb3.SCHEME):])
    else:
        factory = registry.load(registry.CONTROLLER_GROUP, name, env=env_scope(env_name))
    if options:
        _check_options(name, factory, options)
    try:
        ctrl = factory(env, **options) if options else factory(env)
    except VmoralsError:
        raise
    except (Exception, SystemExit) as exc:
        raise PluginError(f"controller {name!r} failed to build: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
    if not callable(getattr(ctrl, "act", None)):
        raise PluginError(f"controller {name!r} has no act(obs, frame) method")
    return ctrl


def load_init(spec: str) -> Any:
    """The ``--init`` function (imported: the user named it); a failure is one line."""
    fn = registry.load_spec(spec, "init")
    if not callable(fn):
        raise PluginError(f"init {spec!r} is not callable")
    return fn


def initial_state(env: Any, init: Any, spec: str, seed: int) -> np.ndarray:
    """``init(numpy.random.default_rng(seed), env)`` as a state of ``env`` (one-line PluginError otherwise)."""
    n = len(env.get_state())
    names = ", ".join(getattr(env, "state_names", ()))
    try:
        raw = np.asarray(init(np.random.default_rng(seed), env))
        if raw.dtype.kind not in "biuf":  # complex, strings, objects: never cast (a complex part would be dropped)
            raise PluginError(f"init {spec!r} returned {raw.dtype} values, expected {n} real numbers ({names})")
        state = raw.astype(np.float64).reshape(-1)
    except VmoralsError:
        raise
    except (Exception, SystemExit) as exc:  # sys.exit() in the user's code is its failure too
        raise PluginError(f"init {spec!r} failed: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
    finite = bool(np.all(np.isfinite(state)))
    if state.shape != (n,) or not finite:
        raise PluginError(f"init {spec!r} returned {state.size} values{'' if finite else ' (not all finite)'}"
                          f", expected {n} finite numbers ({names})")
    if np.any(np.abs(state) > MAX_STATE):
        raise PluginError(f"init {spec!r} returned a state with |value| up to {np.abs(state).max():.3g}, beyond "
                          f"{MAX_STATE:g} (MuJoCo resets such a state): return the state in the env's units ({names})")
    return state


def rollout(env: Any, ctrl: Any, name: str, steps: int, seed: int, index: int, *, success: Any = None,
            init: Any = None, init_spec: str = "", segment: np.ndarray | None = None,
            shift: tuple[dict[str, Any], str] | None = None, plate: bool = False) -> Trajectory:
    """One trajectory: frames/states at t = 0..steps, the action applied after each (the last row is zero).

    ``init`` (the --init function) draws the initial state; ``success`` (a success.Predicate) labels it, else the
    env's ``is_success(final state)``. After a step that says ``terminated`` the last frame and state repeat and no
    action is applied (module docstring). ``segment`` (bool over the model's geoms, ``segmentation_geoms``): record
    each frame's segmentation mask of those geoms too. ``shift`` ((spec, mode), ``shift_of``): this trajectory's
    appearance draw, seeded by ``seed``, set before the reset (envs/appearance.py); ``plate``: record the first
    view with the system hidden (``appearance.render_plate``)."""
    with _on_trajectory(index):
        return _rollout(env, ctrl, name, steps, seed, index, success=success, init=init, init_spec=init_spec,
                        segment=segment, shift=shift, plate=plate)


@contextlib.contextmanager
def _on_trajectory(index: int):
    """A user function's one-line PluginError names the trajectory it failed on."""
    try:
        yield
    except PluginError as exc:
        if f"trajectory {index}" in str(exc):
            raise
        raise PluginError(f"trajectory {index}: {exc}") from (exc.__cause__ or exc)


def _rollout(env: Any, ctrl: Any, name: str, steps: int, seed: int, index: int, *, success: Any = None,
             init: Any = None, init_spec: str = "", segment: np.ndarray | None = None,
             shift: tuple[dict[str, Any], str] | None = None, plate: bool = False) -> Trajectory:
    if shift is not None:
        appearance.apply(env, shift[0], shift[1], seed)
    obs, _ = env.reset(seed=seed)
    if init is not None:
        obs, _ = env.reset(seed=seed, options={"state": initial_state(env, init, init_spec or "init", seed)})
    if hasattr(ctrl, "reset"):
        ctrl.reset(np.array(obs))
    uses_frames = bool(getattr(ctrl, "uses_frames", False))
    space = env.action_space
    lo, hi = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    m = int(np.prod(space.shape))
    frames = np.empty((steps + 1, env.size, env.size, 3), dtype=np.uint8)
    states = np.empty((steps + 1, len(env.get_state())), dtype=np.float64)
    actions = np.zeros((steps + 1, m), dtype=np.float64)
    segs = None if segment is None else np.zeros((steps + 1, env.size, env.size), dtype=bool)
    empty = appearance.render_plate(env) if plate else None
    terminated_at: int | None = None
    for t in range(steps + 1):
        if terminated_at is not None and t > terminated_at:  # after termination: the last frame and state again
            frames[t], states[t] = frames[t - 1], states[t - 1]
            if segs is not None:
                segs[t] = segs[t - 1]
            continue
        frame = env.render()
        frames[t] = frame
        if segs is not None:
            segs[t] = _segmentation(env, segment)
        states[t] = env.get_state()
        if t == steps:
            break
        if terminated_at is not None:  # the state the terminating step produced: no action after it
            continue
        try:
            a = ctrl.act(np.array(obs), frame if uses_frames else None)
        except VmoralsError:
            raise
        except (Exception, SystemExit) as exc:
            raise PluginError(f"controller {name!r} failed: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        tol = 1e-6 * np.maximum(1.0, np.abs(hi - lo))
        if a.shape != (m,) or not np.all(np.isfinite(a)) or np.any(a < lo - tol) or np.any(a > hi + tol):
            raise PluginError(
                f"controller {name!r} returned action {np.round(a, 4).tolist()} outside the action space "
                f"[{lo.tolist()}, {hi.tolist()}] (trajectory {index}): it must clip its output"
            )
        actions[t] = a
        out = env.step(a.astype(space.dtype))
        kill_point("rollout")
        obs = out[0]
        if len(out) >= 5 and bool(out[2]):
            terminated_at = t + 1
    if terminated_at is None and getattr(env, "signals_termination", False):
        terminated_at = -1  # an env that can terminate records that it did not
    if success is None:
        label = int(bool(env.is_success(states[-1])))
    else:
        view = trajectory_view(states, actions, frames, terminated_at, tuple(getattr(env, "state_names", ())), seed)
        label = int(success(view))
    return Trajectory(frames, states, actions, label, seed, f"traj_{index:05d}", terminated_at, segs, empty)


def _segmentation(env: Any, geoms: np.ndarray) -> np.ndarray:
    """The segmentation mask of ``geoms`` in the env's current view (a one-line PluginError for a malformed one)."""
    from .envs.base import segmentation_mask

    seg = np.asarray(env.render_segmentation())
    if seg.shape != (env.size, env.size, 2):
        raise PluginError(f"render_segmentation() gave {seg.dtype}{seg.shape}, expected ({env.size}, {env.size}, 2) "
                          "(object id, object type) per pixel")
    return segmentation_mask(seg, geoms)


def segmentation_geoms(cfg: CollectConfig, env: Any) -> np.ndarray | None:
    """bool over the env's geoms that make its segmentation masks (``--mask-bodies``, by default every body but the
    world body), or None when none are recorded: ``--no-segmentation``, or an env without ``render_segmentation``
    or a MuJoCo ``model`` (refused when ``--mask-bodies`` asks for them)."""
    if not cfg.segmentation:
        return None
    from .envs.base import system_geoms

    model = getattr(env, "model", None)
    if not callable(getattr(env, "render_segmentation", None)) or not hasattr(model, "geom_bodyid"):
        if cfg.mask_bodies is not None:
            raise PluginError(f"environment {cfg.env!r} has no segmentation rendering (render_segmentation() and a "
                              "MuJoCo model): leave out --mask-bodies")
        return None
    bodies = None if cfg.mask_bodies is None else cfg.mask_bodies.split(",")
    try:
        geoms = system_geoms(model, bodies)
    except ValueError as exc:
        raise UsageError(f"--mask-bodies: {exc}") from exc
    if not geoms.any():
        which = f"the bodies {cfg.mask_bodies}" if bodies else "no body but the world body"
        raise UsageError(f"{which} of {cfg.env!r} have no geoms: the segmentation masks would be empty; name other "
                         "--mask-bodies or pass --no-segmentation")
    return geoms


# --------------------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}


def _worker_init(cfg_dict: dict[str, Any], root: str, writes: bool = True, staged: bool = False) -> None:
    """Build a worker's env and controller. ``writes``: it writes its trajectory files into the project at
    ``root`` (a local worker; into data.new/ when ``staged``); else it returns their bytes and the driver writes
    them (a Ray actor)."""
    cfg = CollectConfig(**cfg_dict)
    for path, digest in cfg.controller_files.items():  # a Ray node reads its own copy: it must be the same file
        if not Path(path).is_file() or file_hash(path) != digest:
            raise PluginError(f"controller file {path} is not the one collect started with on the worker at "
                              f"{platform.node()}: every node needs the same file at the same path")
    env = make_env(cfg.env, cfg.size, cfg.camera)
    ctrl = make_controller(cfg.controller, cfg.env, env, cfg.controller_options)
    _WORKER.update(cfg=cfg, env=env, ctrl=ctrl, project=Project(root) if writes else None, staged=staged,
                   success=make_predicate(cfg.success, env), init=load_init(cfg.init) if cfg.init else None,
                   segment=segmentation_geoms(cfg, env), shift=shift_of(cfg))


def _worker_close() -> None:
    env = _WORKER.get("env")
    _WORKER.clear()
    if env is not None:
        env.close()


def _collect_one(index: int) -> tuple[int, int, int, int | None, bytes | None]:
    """Roll out trajectory ``index``: (index, label, frames, terminated_at, the file's bytes where the driver writes
    it, else None: written here)."""
    w = _WORKER
    cfg: CollectConfig = w["cfg"]
    traj = rollout(w["env"], w["ctrl"], cfg.controller, cfg.steps, trajectory_seed(cfg.seed, index), index,
                   success=w["success"], init=w["init"], init_spec=cfg.init or "", segment=w["segment"],
                   shift=w["shift"], plate=cfg.plate)
    data = None
    if w["project"] is None:
        data = trajectory_bytes(traj)
    else:
        path = w["project"].traj_path(index)
        save_trajectory(w["project"].staged(path, "data") if w["staged"] else path, traj)
    return index, traj.label, len(traj), traj.terminated_at, data


def _identity(params: dict[str, Any]) -> dict[str, Any]:
    """The IDENTITY_KEYS of a config's (or a record's) parameters, as JSON stores them; no controller options (a
    dataset recorded before they existed) is the empty table."""
    ident = {k: params.get(k) for k in IDENTITY_KEYS}
    ident["controller_options"] = ident["controller_options"] or {}
    ident["controller_files"] = ident["controller_files"] or {}
    ident["code_files"] = ident["code_files"] or {}
    return json.loads(json.dumps(ident))


def _check_dataset(project: Project, cfg: CollectConfig, cb: Callbacks) -> tuple[bool, list[int]]:
    """Refuse to mix datasets. -> (whether the new dataset is built in data.new/ to replace another one there with
    --force, the indices beyond -n to remove once the collect is whole). Nothing is removed here: the previous
    dataset stays whole until the new one is (Project.swap_in), whatever fails or kills the collect before."""
    existing = project.trajectory_indices()
    mine = _identity(dataclasses.asdict(cfg))
    theirs: dict[str, Any] | None = None
    rec = project.record("data")
    marker = project.path("collect_params")
    if marker.exists():
        try:
            theirs = read_json(marker, "collect parameters")
        except DataError:
            theirs = None
        if isinstance(theirs, dict):
            theirs = _identity(theirs)
    elif rec is not None:
        theirs = _identity(rec.get("params") or {}) if rec.get("command") == "collect" else {"import": True}
    elif existing:
        theirs = {"unknown": True}
    differs = bool(existing) and theirs is not None and theirs != mine
    extra = [i for i in existing if i >= cfg.n]
    if (differs or extra) and not cfg.force:
        why = (
            f"holds {len(existing)} trajectories made with other parameters ({_describe(theirs)})"
            if differs
            else f"holds trajectories up to index {extra[-1]}, more than -n {cfg.n}"
        )
        raise UsageError(f"{project.data_dir} {why}: use a new --project, or --force to replace them")
    if differs:  # --force: a new dataset beside the old one (resumed there when it is this one)
        staged_marker = project.staged(marker, "data")
        kept = None
        with contextlib.suppress(DataError):
            kept = read_json(staged_marker, "collect parameters") if staged_marker.is_file() else None
        if not (isinstance(kept, dict) and _identity(kept) == mine):
            shutil.rmtree(project.staging_dir("data"), ignore_errors=True)
        project.staging_dir("data").mkdir(parents=True, exist_ok=True)
        atomic_write_json(staged_marker, mine)
        cb.note(f"--force: the new dataset is built in {project.staging_dir('data').name}/; the {len(existing)} "
                "trajectories of the previous one are replaced only when it is whole")
        return True, []
    atomic_write_json(marker, mine)
    return False, extra


def _describe(d: dict[str, Any] | None) -> str:
    if not d:
        return "unknown"
    if d.get("import"):
        return "vmorals import"
    if d.get("unknown"):
        return "no record"
    def shown(k: str, v: Any) -> str:  # a file's name and the start of its hash, not the whole table
        if k in ("controller_files", "code_files") and isinstance(v, dict):
            return "{" + ", ".join(f"{Path(p).name}: {str(h)[7:15]}" for p, h in v.items()) + "}"
        return str(v)

    return ", ".join(f"{k}={shown(k, v)}" for k, v in d.items()
                     if not (k in ("controller_options", "controller_files", "code_files") and not v)
                     and not (k in OPTIONAL_KEYS and v is None))


def _valid_existing(project: Project, cfg: CollectConfig, cb: Callbacks, staged: bool = False) -> set[int]:
    """Indices already collected whole (in data.new/ when ``staged``); corrupt or mismatched ones are reported (and
    collected again)."""
    done = set()
    for i in project.trajectory_indices(staged=staged):
        if i >= cfg.n:
            continue
        path = project.staged(project.traj_path(i), "data") if staged else project.traj_path(i)
        try:
            traj = load_trajectory(path)
        except DataError as exc:
            cb.note(f"{exc}; collecting it again")
            continue
        if len(traj) != cfg.steps + 1 or traj.frames.shape[1:] != (cfg.size, cfg.size, 3) or traj.seed != trajectory_seed(cfg.seed, i):
            cb.note(f"trajectory file {path} does not match these parameters; collecting it again")
            continue
        done.add(i)
    return done


def run(project: Project, cfg: CollectConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    """Collect ``cfg.n`` trajectories into ``project`` (resuming), record stage ``data``, return the record."""
    with contextlib.ExitStack() as stack:  # closes a Ray executor made before the collect whatever happens
        return _run(project, cfg, _callbacks.of(callbacks), stack)


def _run(project: Project, cfg: CollectConfig, cb: Callbacks, stack: contextlib.ExitStack) -> dict[str, Any]:
    cfg.check()
    cfg = cfg.resolved()
    # build env and controller here first: a broken plugin fails with one line, before any worker starts
    t_probe = time.perf_counter()
    probe = make_env(cfg.env, cfg.size, cfg.camera)
    try:
        ctrl = make_controller(cfg.controller, cfg.env, probe, cfg.controller_options)
        from .envs.base import env_angle_mask

        angles = [bool(a) for a in env_angle_mask(probe)]
        state_names = list(getattr(probe, "state_names", ()))
        segment = segmentation_geoms(cfg, probe)
        if cfg.segmentation and segment is None:
            cb.note(f"environment {cfg.env!r} has no segmentation rendering: no segmentation masks recorded (mask "
                    "uses the colour method)")
        seg_bodies = None if segment is None else _segmented_bodies(probe.model, segment)
        shift = shift_of(cfg)
        if shift is not None:  # a kind this env cannot show stops collect here, in one line
            appearance.apply(probe, shift[0], shift[1], trajectory_seed(cfg.seed, 0))
        first = _probe_plugins(cfg, probe, ctrl, segment)
    finally:
        probe.close()
    t_probe = time.perf_counter() - t_probe if first is not None else 0.0
    # --backend ray connects now: a cluster that does not answer stops collect before anything is written
    remote = stack.enter_context(make_executor(cfg.workers, cfg.backend, cfg.address)) if cfg.backend != "local" else None
    rec = project.start("data", params=dataclasses.asdict(cfg) | {"force": False})
    project.data_dir.mkdir(parents=True, exist_ok=True)
    project.recover_swap("data")
    staged, extra_files = _check_dataset(project, cfg, cb)
    where = (lambda p: project.staged(p, "data")) if staged else (lambda p: p)  # noqa: E731
    done = _valid_existing(project, cfg, cb, staged)
    todo = [i for i in range(cfg.n) if i not in done]
    if done:
        cb.note(f"resuming: {len(done)} of {cfg.n} trajectories already collected")

    labels: dict[int, int] = {}
    terminated: dict[int, int | None] = {}
    frames_new = 0
    t0 = time.perf_counter() - t_probe
    rest = list(todo)
    if first is not None and 0 in todo:  # the probe's trajectory 0 is trajectory 0
        save_trajectory(where(project.traj_path(0)), first)
        rest.remove(0)
        labels[0], terminated[0], frames_new = first.label, first.terminated_at, len(first)
        kill_point("collect")
    if rest:
        with remote or make_executor(min(cfg.workers, len(rest))) as executor, \
                cb.task(f"collect {cfg.env}/{cfg.controller}", len(rest)) as task:
            init_args = (dataclasses.asdict(cfg), str(project.root), executor.shared_files, staged)
            for i, label, t, term, data in executor.map_unordered(_worker_init, init_args, _collect_one, rest,
                                                                  _worker_close):
                if data is not None:  # a worker without this file system: the driver writes its file
                    atomic_write_bytes(where(project.traj_path(i)), data)
                labels[i], terminated[i], frames_new = label, term, frames_new + t
                task.advance()
                kill_point("collect")
    elapsed = time.perf_counter() - t0
    rec.timings["rollout"] = elapsed
    if staged:
        project.swap_in("data")  # the whole new dataset replaces the previous one; the record follows
    for i in extra_files:  # trajectories beyond -n of this same dataset go once the rest is whole
        project.traj_path(i).unlink(missing_ok=True)

    paths = [project.traj_path(i) for i in range(cfg.n)]
    for i in done:
        labels[i] = load_label(paths[i])
        terminated[i] = load_terminated_at(paths[i])
    n_frames = cfg.n * (cfg.steps + 1)
    figures = {
        "trajectories": cfg.n,
        "frames": n_frames,
        "success_fraction": round(float(np.mean([labels[i] for i in range(cfg.n)])), 4),
        "collected": len(todo),
        "resumed": len(done),
        "frames_per_s": round(frames_new / elapsed, 1) if todo and elapsed > 0 else None,
    }
    if any(v is not None for v in terminated.values()):  # an env that can terminate early
        figures["terminated_early"] = sum(1 for v in terminated.values() if v is not None and v >= 0)
    held = _success_held(cfg, paths, labels)
    if held is not None:
        figures["success_held"] = held
        warning = held_warning(held, cfg.steps)
        if warning:
            cb.note(warning)
    extra = {"state_names": state_names, "angles": angles}
    if segment is not None:
        lacking = [i for i in sorted(done) if not has_segmentation(paths[i])]  # the new ones have them
        if not lacking:  # mask --method auto uses them
            extra["segmentation"] = {"bodies": seg_bodies, "geoms": int(segment.sum())}
        else:
            cb.note(f"{len(lacking)} of {cfg.n} trajectories were collected without segmentation masks (e.g. "
                    f"{paths[lacking[0]].name}): none recorded for the dataset, mask uses the colour method; collect "
                    "into a new --project to record them")
    if shift is not None:
        extra["appearance"] = appearance.record(*shift)
    if cfg.plate and all(has_plate(p) for p in paths):  # mask --method background uses them
        extra["plates"] = True
    if cfg.controller_files or cfg.code_files:  # a changed policy file or function makes this dataset (and all
        # after it) stale
        extra["sources"] = {project.relpath(p): h for p, h in {**cfg.controller_files, **cfg.code_files}.items()}
    return rec.finish(outputs=paths, figures=figures, command="collect", extra=extra)


def _success_held(cfg: CollectConfig, paths: list[Path], labels: dict[int, int]) -> float | None:
    """The share of the successes that meet a final-state predicate on each of their last states too
    (success.held_fraction); None for a predicate of the whole trajectory or without a success."""
    succ = [i for i in range(cfg.n) if labels[i]]
    if not succ:
        return None
    env = make_env(cfg.env, cfg.size, cfg.camera)
    try:
        held_of = state_predicate(make_predicate(cfg.success, env), env)
        if held_of is None:
            return None
        return held_fraction([load_states(paths[i]) for i in succ], [1] * len(succ), held_of, cfg.steps)
    finally:
        env.close()


def _segmented_bodies(model: Any, geoms: np.ndarray) -> list[str]:
    from .envs.base import body_names

    names = body_names(model)
    return [names[b] for b in sorted(set(np.asarray(model.geom_bodyid)[geoms].tolist()))]


def _probe_plugins(cfg: CollectConfig, env: Any, ctrl: Any, segment: np.ndarray | None = None) -> Trajectory | None:
    """Import --success / --init (a failure is one line, before anything is written). When either is code of the
    user's (module:fn), roll out trajectory 0 here, so that an init or predicate that fails or returns a non-bool
    stops collect before the dataset is touched; that trajectory is returned (and saved as trajectory 0)."""
    predicate = make_predicate(cfg.success, env)
    init = load_init(cfg.init) if cfg.init else None
    user_code = init is not None or (predicate is not None and predicate.user_code)
    if not user_code:
        return None
    return rollout(env, ctrl, cfg.controller, cfg.steps, trajectory_seed(cfg.seed, 0), 0, success=predicate,
                   init=init, init_spec=cfg.init or "", segment=segment, shift=shift_of(cfg), plate=cfg.plate)
